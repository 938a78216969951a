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
import numpy as np

from shared.geometry import pixel_to_world
from shared.masked import MAD_TO_SIGMA, row_median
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


def describe_depth(depth: np.ndarray, config: LiftConfig) -> str:
    """Why a frame's depth (H, W) metres may hold no query: how much of it is valid, within
    ``[d_min, d_max]`` and smooth (:func:`smooth_depth_mask`), and its median."""
    valid = np.isfinite(depth) & (depth > 0)
    inside = valid & (depth >= config.d_min) & (depth <= config.d_max)
    smooth = smooth_depth_mask(depth, config)
    median = f", median {float(np.median(depth[valid])):.2f} m" if valid.any() else ""
    return (
        f"{valid.mean():.0%} of its depth pixels are valid{median}, {inside.mean():.0%} within "
        f"{config.d_min:g}-{config.d_max:g} m, {smooth.mean():.1%} smooth enough to lift (varying at most "
        f"{config.edge_abs:g} m + {config.edge_rel:.0%} of the depth over {config.edge_window}x{config.edge_window} "
        "px; a sensor's noise grows with the distance)"
    )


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
    around the cells alone, not over the image."""
    h, w = depth.shape
    out = np.full(len(uv), np.nan, np.float32)
    finite = np.isfinite(uv).all(1)
    u = np.where(finite, uv[:, 0], -1.0)
    v = np.where(finite, uv[:, 1], -1.0)
    inside = finite & (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
    u0, v0 = np.floor(u[inside]).astype(int), np.floor(v[inside]).astype(int)
    fu, fv = u[inside] - u0, v[inside] - v0
    r = config.edge_window // 2
    span = np.arange(-r, r + 2)  # the windows of both cell rows (columns) together
    rows = np.clip(v0[:, None] + span, 0, h - 1)  # clipping repeats an edge pixel already in the window
    cols = np.clip(u0[:, None] + span, 0, w - 1)
    win = depth[rows[:, :, None], cols[:, None, :]]  # (M, 2r + 2, 2r + 2)
    valid = np.isfinite(win) & (win >= config.d_min) & (win <= config.d_max)
    hi = np.where(valid, win, 0.0)
    lo = np.where(valid, win, 1e6)
    e = config.edge_window
    corners = np.empty((len(u0), 2, 2))
    ok = np.ones(len(u0), bool)
    for dy in (0, 1):
        for dx in (0, 1):
            d = win[:, r + dy, r + dx]
            jump = hi[:, dy : dy + e, dx : dx + e].max((1, 2)) - lo[:, dy : dy + e, dx : dx + e].min((1, 2))
            ok &= valid[:, r + dy, r + dx] & (jump <= config.edge_abs + config.edge_rel * np.nan_to_num(d))
            corners[:, dy, dx] = d
    d = (
        corners[:, 0, 0] * (1 - fu) * (1 - fv)
        + corners[:, 0, 1] * fu * (1 - fv)
        + corners[:, 1, 0] * (1 - fu) * fv
        + corners[:, 1, 1] * fu * fv
    )
    ok &= np.isfinite(d)
    d = np.where(ok, d, np.nan)
    if ok.any():
        d[ok] = _plane_depth(win[ok], valid[ok], span, fu[ok], fv[ok], d[ok], config)
    out[np.flatnonzero(inside)] = d
    return out


PLANE_MIN_PIXELS = 6
PLANE_MIN_CUT = 0.001  # metres: pixels this near the plane always stay on it (the 1 mm depth quantisation)
PLANE_MIN_DET = 1e-6  # the normal equations' determinant (pixel units) below which the pixels span no plane


def _plane_depth(
    win: np.ndarray,
    valid: np.ndarray,
    span: np.ndarray,
    fu: np.ndarray,
    fv: np.ndarray,
    d: np.ndarray,
    config: LiftConfig,
) -> np.ndarray:
    """Depth (M,) at offsets ``fu``, ``fv`` from the windows' cell corner: the plane of the pixels of ``win``
    (M, S, S) (``valid``, at offsets ``span`` (S,) in both axes) within the band around the bilinear depth ``d``
    (M,), fitted by least squares, then again without the pixels off it by more than three robust sigmas; ``d``
    where fewer than ``PLANE_MIN_PIXELS`` pixels are on it, or they lie on one line."""
    x = np.broadcast_to(span[None, None, :] - fu[:, None, None], win.shape).reshape(len(d), -1)
    y = np.broadcast_to(span[None, :, None] - fv[:, None, None], win.shape).reshape(len(d), -1)
    z = np.where(valid, win, 0.0).reshape(len(d), -1).astype(np.float64)
    A = np.stack([np.ones_like(x), x, y], -1)  # (M, S*S, 3): the plane's value at the position is its first term
    band = config.plane_band_abs + config.plane_band_rel * d
    w = (valid.reshape(len(d), -1) & (np.abs(z - d[:, None]) <= band[:, None])).astype(np.float64)
    for _ in range(2):
        AtA = np.einsum("mki,mk,mkj->mij", A, w, A)
        # pixels on one line (a rod a pixel wide before a near surface) span no plane: the bilinear depth then
        enough = (w.sum(1) >= PLANE_MIN_PIXELS) & (np.linalg.det(AtA) > PLANE_MIN_DET)
        AtA[~enough] = np.eye(3)
        coef = np.linalg.solve(AtA, np.einsum("mki,mk,mk->mi", A, w, z)[..., None])[..., 0]
        r = np.abs(z - np.einsum("mki,mi->mk", A, coef))
        mad = np.nan_to_num(row_median(r, w > 0))  # 0 for a window without pixels on the plane
        w = w * (r <= np.maximum(3 * MAD_TO_SIGMA * mad, PLANE_MIN_CUT)[:, None])
    return np.where(enough, coef[:, 0], d)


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
