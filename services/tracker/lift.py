"""Lifting 2D tracks to 3D world points with depth and calibration (the paper's Sec. V).

Depth is read where the 2x2 cell around the sub-pixel position is valid and smooth: a plane fitted (least squares,
refitted without outliers) to the pixels of the window around the cell that lie on the cell's surface (within
``plane_band_abs + plane_band_rel * d`` of its bilinear depth), evaluated at the position. A sensor's per-pixel
depth noise then averages over the window's pixels instead of the cell's four (a sixth of it for 36 pixels of
independent noise, less where the sensor's noise is correlated). The observation is rejected
- at a depth discontinuity: the depth range over a ``edge_window`` window exceeds
  ``edge_abs + edge_rel * d`` (silhouette points, whose depth jumps to the background), or the window holds
  invalid depth;
- outside the paper's ``d_min <= d <= d_max``;
- when the 3D point jumps: farther than ``jump_abs + jump_per_frame * gap`` from the track's last accepted point
  (walking away from the reference frame), as when a track is taken over by an occluder in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from shared.geometry import pixel_to_world
from shared.masked import MAD_TO_SIGMA
from shared.rig import Camera
from shared.tracks import Tracks3D


@dataclass(frozen=True)
class LiftConfig:
    d_min: float = 0.2
    d_max: float = 6.0
    edge_window: int = 5
    edge_abs: float = 0.05  # silhouettes jump by decimetres; the sensor noise alone spans a few centimetres
    edge_rel: float = 0.02
    jump_abs: float = 0.05
    jump_per_frame: float = 0.04
    query_margin: int = 9  # px: the window around a query that must lie on one surface (about the tracker patch) ...
    thin_margin: int = 3  # ... or this one, on a surface too thin for that window anywhere (a rod, a finger)
    plane_band_abs: float = 0.005  # metres: window pixels this near the cell's depth (plus plane_band_rel of it) ...
    plane_band_rel: float = 0.01  # ... are on its surface and fit its plane


def smooth_depth_mask(depth: np.ndarray, config: LiftConfig) -> np.ndarray:
    """(H, W) bool: valid depth inside [d_min, d_max] with no discontinuity in the window around it."""
    valid = np.isfinite(depth) & (depth >= config.d_min) & (depth <= config.d_max)
    box = np.ones((config.edge_window, config.edge_window), np.uint8)
    hi = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), box)
    lo = cv2.erode(np.where(valid, depth, 1e6).astype(np.float32), box)
    return valid & ((hi - lo) <= config.edge_abs + config.edge_rel * np.nan_to_num(depth))


def query_mask(depth: np.ndarray, config: LiftConfig) -> np.ndarray:
    """(H, W) bool: where a query point may be selected: the smooth depth mask, shrunk by ``query_margin`` so that
    the patch around a query lies on one surface. A patch that straddles a silhouette holds the background,
    which moves differently: such tracks drift or are cut soon (``bench.tracker`` measures the margin's effect).
    A surface too thin to hold that window anywhere (a rod, a finger, a hook seen from afar) would get no query
    at all: where no pixel the wide margin allows lies within a window at about the same depth (a depth
    discontinuity's step apart), the ``thin_margin`` is enough."""
    smooth = smooth_depth_mask(depth, config).astype(np.uint8)
    wide = _erode(smooth, config.query_margin).astype(bool)
    thin = _erode(smooth, config.thin_margin).astype(bool)
    d = np.nan_to_num(depth.astype(np.float32), nan=0.0)
    box = np.ones((2 * config.query_margin + 1,) * 2, np.uint8)
    hi = cv2.dilate(np.where(wide, d, -1e6).astype(np.float32), box)
    lo = cv2.erode(np.where(wide, d, 1e6).astype(np.float32), box)
    step = config.edge_abs + config.edge_rel * d
    return wide | (thin & ((d < lo - step) | (d > hi + step)))


def moving_query_mask(depth: np.ndarray, config: LiftConfig) -> np.ndarray:
    """(H, W) bool: where a query on a moving link may be selected: the smooth depth mask shrunk by the
    ``thin_margin`` alone. A link's own texture moves with it, so a patch reaching a little past its silhouette
    is still led by the link; the wide margin left a small link (the zoo's SCARA tool, the gantry's hook, 581
    pixels in one view) with 66 pixels to hold queries. On the zoo's gantry, SCARA and tree the moving links'
    tracks are as accurate this way (per-link median error within 0.15 mm of the wide margin's) and 1.2-2x as many."""
    return _erode(smooth_depth_mask(depth, config).astype(np.uint8), config.thin_margin).astype(bool)


def _erode(mask: np.ndarray, size: int) -> np.ndarray:
    box = np.ones((size, size), np.uint8)
    return cv2.erode(mask, box, borderType=cv2.BORDER_CONSTANT, borderValue=0)


def sample_depth(depth: np.ndarray, uv: np.ndarray, config: LiftConfig) -> np.ndarray:
    """Depth (N,) metres at sub-pixel ``uv`` (N, 2), from the plane of the surface around it (module docstring);
    NaN where a pixel of the 2x2 cell is not in :func:`smooth_depth_mask`, which is evaluated in the windows
    around the cells alone, not over the image. One numba loop over the points (a third of the vectorised
    numpy's time for a gateway camera's 200 points, the same depths, and the GIL released for the cameras'
    threads)."""
    c = config
    return _sample_depth(
        np.ascontiguousarray(depth, np.float32),
        np.ascontiguousarray(uv, np.float64).reshape(-1, 2),
        c.edge_window // 2,
        (c.d_min, c.d_max, c.edge_abs, c.edge_rel, c.plane_band_abs, c.plane_band_rel),
    )


PLANE_MIN_PIXELS = 6
PLANE_MIN_CUT = 0.001  # metres: pixels this near the plane always stay on it (the 1 mm depth quantisation)
PLANE_MIN_DET = 1e-6  # the normal equations' determinant (pixel units) below which the pixels span no plane


@numba.njit(cache=True, nogil=True)
def _sample_depth(
    depth: np.ndarray, uv: np.ndarray, r: int, c: tuple[float, float, float, float, float, float]
) -> np.ndarray:
    """:func:`sample_depth`, one point after another: the ``(2r + 2)``-wide window around each point's cell
    (``r``: half the edge window), checked at the cell's corners, then the plane of its surface
    (:func:`_plane_depth`). ``c``: the config's depth range, edge and plane band thresholds."""
    d_min, d_max, edge_abs, edge_rel = np.float32(c[0]), np.float32(c[1]), np.float32(c[2]), np.float32(c[3])
    band_abs, band_rel = c[4], c[5]  # the checks in float32, as the depth is; the plane in float64
    h, w = depth.shape
    e, S = 2 * r + 1, 2 * r + 2
    out = np.full(len(uv), np.nan, np.float32)
    win = np.empty((S, S), np.float32)
    valid = np.empty((S, S), np.bool_)
    for k in range(len(uv)):
        u, v = uv[k, 0], uv[k, 1]
        if not (np.isfinite(u) and np.isfinite(v) and u >= 0 and v >= 0 and u < w - 1 and v < h - 1):
            continue
        u0, v0 = int(np.floor(u)), int(np.floor(v))
        fu, fv = u - u0, v - v0
        for i in range(S):  # clipping repeats an edge pixel already in the window
            row = min(max(v0 - r + i, 0), h - 1)
            for j in range(S):
                x = depth[row, min(max(u0 - r + j, 0), w - 1)]
                win[i, j] = x
                valid[i, j] = np.isfinite(x) and d_min <= x <= d_max
        ok = True
        for dy in range(2):
            for dx in range(2):
                hi, lo = np.float32(0.0), np.float32(1e6)  # an invalid pixel counts as 0 and as 1e6
                for i in range(dy, dy + e):
                    for j in range(dx, dx + e):
                        if valid[i, j]:
                            hi, lo = max(hi, win[i, j]), min(lo, win[i, j])
                corner = win[r + dy, r + dx]
                ok = ok and valid[r + dy, r + dx] and hi - lo <= edge_abs + edge_rel * corner
        if not ok:
            continue
        d = (
            win[r, r] * (1 - fu) * (1 - fv)
            + win[r, r + 1] * fu * (1 - fv)
            + win[r + 1, r] * (1 - fu) * fv
            + win[r + 1, r + 1] * fu * fv
        )
        out[k] = _plane_depth(win, valid, r, fu, fv, d, band_abs + band_rel * d)
    return out


@numba.njit(cache=True, nogil=True)
def _plane_depth(win: np.ndarray, valid: np.ndarray, r: int, fu: float, fv: float, d: float, band: float) -> float:
    """Depth at offsets ``fu``, ``fv`` from the window's cell corner: the plane of the pixels of ``win`` (S, S)
    (``valid``, at offsets -r..r+1 in both axes) within ``band`` of the bilinear depth ``d``, fitted by least
    squares, then again without the pixels off it by more than three robust sigmas; ``d`` where fewer than
    ``PLANE_MIN_PIXELS`` pixels are on it, or they lie on one line."""
    S = win.shape[0]
    n = S * S
    A, z, wt, res = np.empty((n, 3)), np.empty(n), np.empty(n), np.empty(n)
    for i in range(S):
        for j in range(S):
            m = i * S + j
            A[m, 0], A[m, 1], A[m, 2] = 1.0, j - r - fu, i - r - fv
            z[m] = win[i, j] if valid[i, j] else 0.0
            wt[m] = 1.0 if valid[i, j] and abs(z[m] - d) <= band else 0.0
    coef: np.ndarray = np.zeros(3)
    enough = False
    for _ in range(2):
        AtA = np.zeros((3, 3))
        Atz = np.zeros(3)
        for m in range(n):
            for a in range(3):
                Atz[a] += A[m, a] * wt[m] * z[m]
                for b in range(3):
                    AtA[a, b] += A[m, a] * wt[m] * A[m, b]
        # pixels on one line (a rod a pixel wide before a near surface) span no plane: the bilinear depth then
        enough = wt.sum() >= PLANE_MIN_PIXELS and np.linalg.det(AtA) > PLANE_MIN_DET
        if not enough:
            AtA = np.eye(3)
        coef = np.linalg.solve(AtA, Atz)
        on = 0
        for m in range(n):
            res[m] = abs(z[m] - (A[m, 0] * coef[0] + A[m, 1] * coef[1] + A[m, 2] * coef[2]))
            on += wt[m] > 0
        mad = 0.0  # for a window without pixels on the plane
        if on:
            kept = np.sort(res[wt > 0])
            mad = 0.5 * (kept[(on - 1) // 2] + kept[on // 2])
        cut = max(3 * MAD_TO_SIGMA * mad, PLANE_MIN_CUT)
        for m in range(n):
            if res[m] > cut:
                wt[m] = 0.0
    return coef[0] if enough else d


def reject_jumps(points: np.ndarray, visible: np.ndarray, ref_frame: int, config: LiftConfig) -> np.ndarray:
    """Visibility (T, N) with observations that jump away from the track's last accepted point removed."""
    vis = visible.copy()
    T = len(points)
    for order in (range(ref_frame, T), range(ref_frame, -1, -1)):
        last = np.full(points.shape[1:], np.nan, np.float32)
        last_k = np.full(points.shape[1], -1)
        for k in order:
            have = last_k >= 0
            dist = np.linalg.norm(points[k] - last, axis=1)
            limit = config.jump_abs + config.jump_per_frame * np.abs(k - last_k)
            bad = vis[k] & have & ~(dist <= limit)
            vis[k, bad] = False
            take = vis[k]
            last[take], last_k[take] = points[k, take], k
    return vis


def lift_camera(
    camera: Camera,
    uv: np.ndarray,
    visible: np.ndarray,
    depth: np.ndarray,
    descriptors: np.ndarray,
    config: LiftConfig,
    ref_frame: int = 0,
) -> Tracks3D:
    """3D tracks of one camera. ``uv``: (T, N, 2) px; ``visible``: (T, N); ``depth``: (T, H, W) metres (NaN
    invalid); ``descriptors``: (N, 32)."""
    if depth.shape[0] != uv.shape[0]:
        raise ValueError(f"depth has {depth.shape[0]} frames, tracks have {uv.shape[0]}")
    if depth.shape[1:] != (camera.height, camera.width):
        raise ValueError(
            f"camera {camera.id}: depth is {depth.shape[2]}x{depth.shape[1]}, expected {camera.width}x{camera.height}"
        )
    T, N = visible.shape
    points = np.full((T, N, 3), np.nan, np.float32)
    vis = visible.copy()
    for k in range(T):
        idx = np.flatnonzero(visible[k])
        d = sample_depth(depth[k], uv[k, idx], config)
        ok = np.isfinite(d)
        points[k, idx[ok]] = pixel_to_world(camera.K, camera.T_world_cam, uv[k, idx[ok]], d[ok])
        vis[k, idx[~ok]] = False
    vis = reject_jumps(points, vis, ref_frame, config)
    return Tracks3D.create(points, vis, np.zeros(N, np.int16), uv, descriptors, (camera.id,))
