"""Geometry and the conventions every obik module follows. They are written here once.

- **World frame**: the simulator's world (MuJoCo), z up. Lengths in metres, angles in radians, time in seconds.
- **Camera axes**: OpenCV: +x right, +y down, +z forward (optical axis). Pixel (u, v) = (column, row) with the
  centre of the top-left pixel at (0, 0).
- **Transforms**: ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in frame b to frame a, so
  ``T_world_cam @ p_cam = p_world`` and ``T_a_b @ T_b_c = T_a_c``. ``R_a_b`` / ``t_a_b`` are its blocks.
- **Quaternions**: scalar-last ``[x, y, z, w]`` as in scipy. MuJoCo's ``[w, x, y, z]`` is converted at the
  boundary, in the simulator and nowhere else.
- **Arrays** are time-major: ``(T, N, ...)`` for T frames of N points (like CoTracker). Missing observations are
  NaN in float arrays and False in the matching ``visible`` mask.
- **Depth** is the z coordinate in the camera frame (not the ray length), metres in memory, 16-bit millimetres on
  disk with 0 meaning invalid (REP 118).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def intrinsics_from_fovy(fovy: float, width: int, height: int) -> F64:
    """K (3, 3) of a pinhole camera with vertical field of view ``fovy`` (radians), square pixels and the
    principal point at the image centre (the convention of MuJoCo cameras)."""
    if not 0.0 < fovy < np.pi:
        raise ValueError(f"fovy must lie in (0, pi) radians, got {fovy}")
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    f = height / 2.0 / np.tan(fovy / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def check_intrinsics(K: ArrayLike) -> F64:
    """K as a float (3, 3) array; raises ValueError naming the problem when it is not a pinhole matrix."""
    K = np.asarray(K, dtype=float)
    if K.shape == (9,):
        K = K.reshape(3, 3)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3 (or 9 numbers), got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K contains non-finite values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise ValueError("K must be upper triangular with last row [0, 0, 1]")
    return K


def make_transform(R: ArrayLike, t: ArrayLike) -> F64:
    """4x4 ``T`` from rotation ``R`` (..., 3, 3) and translation ``t`` (..., 3)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T_a_b: ArrayLike) -> F64:
    """``T_b_a`` from ``T_a_b`` (..., 4, 4), using the rigid structure (no general inverse)."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(T_a_b: ArrayLike, p_b: ArrayLike) -> F64:
    """Points ``p_b`` (..., 3) in frame b mapped to frame a by ``T_a_b`` (4, 4)."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def project(K: ArrayLike, p_cam: ArrayLike) -> tuple[F64, F64]:
    """Pixels (..., 2) and depths (...,) of camera-frame points ``p_cam`` (..., 3). Points at or behind the
    camera (z <= 0) get NaN pixels."""
    K = np.asarray(K, dtype=float)
    p_cam = np.asarray(p_cam, dtype=float)
    z = p_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p_cam[..., 0] / z
        y = p_cam[..., 1] / z
    uv = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)
    uv[z <= 0] = np.nan
    return uv, z


def unproject(K: ArrayLike, uv: ArrayLike, depth: ArrayLike) -> F64:
    """Camera-frame points (..., 3) of pixels ``uv`` (..., 2) at z-depths ``depth`` (...,) metres."""
    K = np.asarray(K, dtype=float)
    uv = np.asarray(uv, dtype=float)
    depth = np.asarray(depth, dtype=float)
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * depth, y * depth, depth], axis=-1)


def pixel_to_world(K: ArrayLike, T_world_cam: ArrayLike, uv: ArrayLike, depth: ArrayLike) -> F64:
    """World points (..., 3) of pixels ``uv`` (..., 2) with z-depths ``depth`` (...,) metres."""
    return transform_points(T_world_cam, unproject(K, uv, depth))


def world_to_pixel(K: ArrayLike, T_world_cam: ArrayLike, p_world: ArrayLike) -> tuple[F64, F64]:
    """Pixels (..., 2) and z-depths (...,) of world points (..., 3)."""
    return project(K, transform_points(invert_transform(T_world_cam), p_world))


def depth_to_world(K: ArrayLike, T_world_cam: ArrayLike, depth: ArrayLike) -> F64:
    """World points (H, W, 3) of every pixel of a depth image (H, W) metres; invalid depth (0 or NaN) gives
    NaN points."""
    depth = np.asarray(depth, dtype=float)
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    d = np.where(depth > 0, depth, np.nan)
    return pixel_to_world(K, T_world_cam, np.stack([u, v], axis=-1), d)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> F64:
    """``T_world_cam`` of an OpenCV camera at ``eye`` looking at ``target`` with image-up along ``up``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def kabsch(X: np.ndarray, Y: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched weighted Kabsch-Umeyama (SVD with the determinant correction, no scale): ``R`` (..., 3, 3),
    ``t`` (..., 3) minimising sum w |R x + t - y|^2 for ``X``, ``Y`` (..., n, 3) and weights ``w`` (..., n) (zero
    weight = missing point)."""
    X = np.asarray(X, np.float64)
    Y = np.asarray(Y, np.float64)
    w = np.ones(X.shape[:-1]) if w is None else np.asarray(w, np.float64)
    ws = w.sum(-1)
    wX = w[..., None] * X
    return kabsch_from_moments(ws, wX.sum(-2), (w[..., None] * Y).sum(-2), np.swapaxes(wX, -1, -2) @ Y)


def kabsch_from_moments(
    ws: np.ndarray, sx: np.ndarray, sy: np.ndarray, sxy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kabsch` from the weighted sums of 1, x, y and x y^T ((...,), (..., 3), (..., 3), (..., 3, 3))."""
    ws = np.maximum(ws, 1e-12)[..., None]
    cx, cy = sx / ws, sy / ws
    H = sxy - ws[..., None] * cx[..., :, None] * cy[..., None, :]
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros_like(H)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cy - (R @ cx[..., None])[..., 0]
    return R, t


def rotation_angle(R: ArrayLike) -> F64:
    """Rotation angle (...,) in [0, pi] of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def angle_between(a: ArrayLike, b: ArrayLike, *, undirected: bool = False) -> float:
    """Angle (radians) between two 3-vectors; ``undirected`` treats a and -a as the same axis."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    if undirected:
        c = abs(c)
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross products of (..., 3) arrays (numpy's ``cross`` is many times slower on small trailing axes)."""
    return np.stack(
        [
            u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
            u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
            u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0],
        ],
        -1,
    )


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]_x`` (..., 3, 3) of vectors (..., 3): ``[v]_x u = v x u``."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return out - np.swapaxes(out, -1, -2)


def vee(M: np.ndarray) -> np.ndarray:
    """The vector (..., 3) whose skew matrix is the antisymmetric part of ``M`` (..., 3, 3): ``(M - M^T) / 2``."""
    return 0.5 * np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)


def dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot products (...,) of vectors (..., 3)."""
    return np.einsum("...i,...i->...", u, v)


def norm(v: np.ndarray) -> np.ndarray:
    """Lengths (...,) of vectors (..., 3) (a few times faster than ``np.linalg.norm`` on a short last axis)."""
    return np.sqrt(dot(v, v))
