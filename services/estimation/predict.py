"""Where a learned model puts its keypoints in a camera at given joint values: their pixels (:func:`guess`) and
the image motion around each from the model's reference frame (:func:`predicted_warps`), the starting points and
patch warps of every search for them.

Pixels are OpenCV's (x right, y down); joint values in radians or metres relative to the model's reference frame.
"""

from __future__ import annotations

import warnings

import numpy as np

from services.structure.model_codec import Model
from shared.geometry import pixel_to_world, world_to_pixel
from shared.rig import Camera

WARP_STEP_PX = 2.0  # half the pixel step of the numerical image-motion Jacobians
NORMAL_WINDOW_PX = 4  # a keypoint's surface is fitted to the reference depth this far (pixels) around it ...
NORMAL_DEPTH_M = 0.02  # ... where it lies within this of the depth's median there
NORMAL_PIXELS = 12  # the fewest depth pixels that fix a surface
GRAZING_COS = 0.25  # a surface seen more edge-on than this (cosine to the line of sight) is taken to face the camera


def keypoint_poses(model: Model, sel: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The poses of the bodies of the model's keypoints ``sel`` at joint values ``q`` (..., J): rotations
    (..., len(sel), 3, 3) and translations (..., len(sel), 3), from the model's reference frame."""
    k = model.kinematics
    poses = k.poses(q)
    bodies, at = np.unique(k.body[sel], return_inverse=True)
    R = np.stack([poses[b][0] for b in bodies], -3)[..., at, :, :]
    t = np.stack([poses[b][1] for b in bodies], -2)[..., at, :]
    return R, t


def keypoint_points(model: Model, sel: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Where the model puts its keypoints ``sel`` at joint values ``q`` (..., J): world points (..., len(sel), 3)."""
    R, t = keypoint_poses(model, sel, q)
    return np.einsum("...nij,nj->...ni", R, model.kinematics.X[sel]) + t


def guess(model: Model, camera: Camera, sel: np.ndarray, q0: np.ndarray | None) -> np.ndarray:
    """Where the model puts its keypoints ``sel`` in ``camera`` at joint values ``q0`` (..., J): pixels
    (..., len(sel), 2), the reference pixels where they are not in front of the camera, or without ``q0``."""
    uv = model.uv[sel].astype(np.float64)
    if q0 is None:
        return uv
    proj, _ = world_to_pixel(camera.K, camera.T_world_cam, keypoint_points(model, sel, q0))
    return np.where(np.isfinite(proj), proj, uv)


def surface_normals(camera: Camera, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """World unit normals (L, 3) of the surface the reference ``depth`` (H, W) metres (NaN invalid) shows at the
    pixels ``uv`` (L, 2) of ``camera``: the plane fitted to the depth within ``NORMAL_WINDOW_PX`` of each pixel,
    over the pixels within ``NORMAL_DEPTH_M`` of its median depth there (not the surface behind an edge); facing
    the camera, NaN where under ``NORMAL_PIXELS`` pixels fix one."""
    H, W = depth.shape
    r = NORMAL_WINDOW_PX
    grid = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)
    px = np.rint(np.asarray(uv, np.float64)).astype(int)[:, None] + grid  # (L, P, 2)
    inside = (px[..., 0] >= 0) & (px[..., 0] < W) & (px[..., 1] >= 0) & (px[..., 1] < H)
    d = np.where(inside, depth[np.clip(px[..., 1], 0, H - 1), np.clip(px[..., 0], 0, W - 1)], np.nan)
    with warnings.catch_warnings():  # a window without depth has no median
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(d, axis=1, keepdims=True)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (np.abs(d - med) <= NORMAL_DEPTH_M)
    P = pixel_to_world(camera.K, camera.T_world_cam, px.reshape(-1, 2).astype(np.float64), np.nan_to_num(d).ravel())
    P = P.reshape(*px.shape[:2], 3)
    w = ok[..., None].astype(np.float64)
    n_ok = ok.sum(1)
    centre = (w * P).sum(1) / np.maximum(n_ok, 1)[:, None]
    D = np.where(ok[..., None], P - centre[:, None], 0.0)
    _, vectors = np.linalg.eigh(np.einsum("lpi,lpj->lij", D, D))
    n = vectors[:, :, 0]  # the direction of least spread
    towards = camera.T_world_cam[:3, 3] - centre
    n = np.where((np.einsum("li,li->l", n, towards) < 0)[:, None], -n, n)
    return np.where((n_ok >= NORMAL_PIXELS)[:, None], n, np.nan)


def predicted_warps(
    model: Model, camera: Camera, sel: np.ndarray, q: np.ndarray, normals: np.ndarray | None = None
) -> np.ndarray:
    """(..., len(sel), 2, 2) image-motion Jacobians from the model's reference frame to joint values ``q`` (..., J) around its
    keypoints ``sel`` in ``camera``: the reference image near each keypoint taken as a plane through the keypoint,
    moved with its body (at the reference frame every body is where the model's points are). The plane is the
    keypoint's surface, of world normal ``normals`` (len(sel), 3) (:func:`surface_normals` of the reference
    depth), where known and seen less edge-on than ``GRAZING_COS``; else one facing the camera at the keypoint's
    depth. A link that turned far since the reference frame shows its surface foreshortened as that surface
    turned, not as a plane facing the camera would: on the UR5's wrists at 30-50 degrees from the reference, the
    warped reference patches match about three times as many keypoints at the true joint values."""
    R, t = keypoint_poses(model, sel, q)
    uv = model.uv[sel].astype(np.float64)
    X = model.kinematics.X[sel]
    R_wc, centre = camera.T_world_cam[:3, :3], camera.T_world_cam[:3, 3]
    axis = np.broadcast_to(R_wc[:, 2], X.shape)
    n = axis if normals is None else np.where(np.isfinite(normals).all(1, keepdims=True), normals, axis)
    ray = X - centre
    facing = np.abs(np.einsum("li,li->l", n, ray)) >= GRAZING_COS * np.linalg.norm(ray, axis=1)
    n = np.where(facing[:, None], n, axis)
    K_inv = np.linalg.inv(camera.K)
    columns = []
    for step in np.eye(2) * WARP_STEP_PX:
        moved = []
        for s in (1, -1):
            rays = np.concatenate([uv + s * step, np.ones((len(uv), 1))], axis=1) @ K_inv.T @ R_wc.T  # world
            lam = np.einsum("li,li->l", X - centre, n) / np.einsum("li,li->l", rays, n)
            ends = centre + lam[:, None] * rays  # on the keypoint's plane, in the reference frame
            moved.append(world_to_pixel(camera.K, camera.T_world_cam, np.einsum("...nij,nj->...ni", R, ends) + t)[0])
        columns.append((moved[0] - moved[1]) / (2 * WARP_STEP_PX))
    J = np.stack(columns, axis=-1)
    return np.where(np.isfinite(J), J, np.eye(2))
