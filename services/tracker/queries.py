"""Query selection in the reference frame: corners spread over the image by a grid with one corner per cell
(non-maximum suppression), with part of the budget reserved for regions that move during the sequence (where the
mechanism is) so that small moving links get tracks even when a textured floor fills most of the view.

- Moving regions are the pixels whose content changes within a few frames of the reference, not counting frames
  in which something nearer covers them (with depth): a floor the arm is about to sweep over is not moving.
- Their corners are found on their own, under their own cap (a floor's tens of thousands of strong corners would
  otherwise leave a faintly textured or thin link none): ORB's and the tracker's own measure's (Shi-Tomasi), as
  ORB's FAST test finds none on a link a few pixels across and its pyramid finds more on a link seen small;
  nearer a silhouette than the still scene's (the caller's ``moving_mask``: a link's texture leads its patch).
- Corners nearer than ``MIN_DISTANCE`` to a stronger one are dropped before the budget is spent, and the still
  scene's share that it has no corners for goes to the moving regions (else it was lost: the gantry's views
  got 290-400 queries of 600).
- The still scene's corners are ORB's strongest.
- Corners on a texture of streaks or on one straight edge (a checker's border) are left out, moving or still
  (:func:`_two_dimensional`): such tracks slide along them unseen. On the zoo's SCARA and gantry, 70-100% of the
  moving tracks so placed ended over 2 px from the truth (median 4-50 px), against 6-20% of the others.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from services.tracker.interface import TrackerError

ORB_PATCH = 31
MOTION_STD = 6.0  # grey levels of temporal standard deviation that count as motion
MOTION_SHARE = 0.6
MOTION_LAG, SHORT_LAG = 40, 8  # frames around the reference in which motion is looked for, with depth and without
OCCLUSION_ABS, OCCLUSION_REL = 0.05, 0.02  # metres, and share of the depth: a surface this much nearer covers a pixel
MIN_DISTANCE = 3.0  # px between two queries
EDGE = ORB_PATCH // 2 + 1  # px from the border: a query nearer has no ORB descriptor
MAX_CORNERS, CORNER_QUALITY, CORNER_BLOCK = 20000, 0.001, 5  # moving regions' corners: how many, how weak, window
APERTURE_WINDOW = 15  # px: the window (about a tracker's patch) over which a corner must be a corner ...
MIN_CORNERNESS = 0.05  # ... its gradients' smaller eigenvalue at least this share of the larger one


def orb() -> cv2.ORB:
    return cv2.ORB_create(nfeatures=20000, fastThreshold=7, edgeThreshold=ORB_PATCH, patchSize=ORB_PATCH)  # type: ignore[attr-defined]


def gray(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)


def motion_mask(frames: np.ndarray, ref_frame: int = 0, depth: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: pixels of the reference frame that change within ``MOTION_LAG`` frames of it, or only
    ``SHORT_LAG`` without ``depth`` (what is moving there, not what something moves onto later). With ``depth``
    (T, H, W) metres, a frame in which something nearer covers a pixel does not count for it (a floor the arm
    passes over is not moving), so the longer look is safe, and finds the links that start moving slowly (the
    tree's turret, 2 queries of 600 in two views within 8 frames, 38-48 within 40)."""
    lag = SHORT_LAG if depth is None else MOTION_LAG
    ref = gray(frames[ref_frame]).astype(np.float32)
    d0 = None if depth is None else np.nan_to_num(depth[ref_frame].astype(np.float32), nan=np.inf)
    cover = None if d0 is None else d0 - (OCCLUSION_ABS + OCCLUSION_REL * np.where(np.isfinite(d0), d0, 0))
    change = np.zeros_like(ref)
    for i in range(max(0, ref_frame - lag), min(len(frames), ref_frame + lag + 1)):
        c = np.abs(gray(frames[i]).astype(np.float32) - ref)
        if depth is not None:  # where the reference's depth is unknown, or a frame's, that frame does not count
            c[np.nan_to_num(depth[i].astype(np.float32), nan=-np.inf) < cover] = 0
        np.maximum(change, c, out=change)
    return cv2.GaussianBlur(change, (0, 0), 3) > MOTION_STD


def _grid_nms(pts: np.ndarray, response: np.ndarray, n: int, shape: tuple[int, int]) -> np.ndarray:
    """Indices of at most ``n`` points spread evenly over where ``pts`` are: the strongest of each cell of the
    coarsest grid that has ``n`` cells occupied (found by bisection of the cell size), thinned evenly in cell
    order where it has more. Not the ``n`` strongest: a faintly textured link beside a strongly textured one
    keeps its share of its area (the tree's turret, 2 queries of 600 in one view that way)."""
    if len(pts) <= n:
        return np.argsort(-response)

    def winners(cell: float) -> np.ndarray:
        key = (pts[:, 1] // cell).astype(np.int64) * 100000 + (pts[:, 0] // cell).astype(np.int64)
        order = np.lexsort((-response, key))
        first = np.ones(len(order), bool)
        first[1:] = key[order][1:] != key[order][:-1]
        return order[first]  # in cell order

    lo, hi = 1.0, float(max(shape))  # cells of lo px hold every point apart; one of hi px holds them all
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if len(winners(mid)) >= n else (lo, mid)
    keep = winners(lo)
    return keep[np.linspace(0, len(keep) - 1, min(n, len(keep))).astype(int)]


def select_queries(
    frames: np.ndarray,
    n: int,
    ref_frame: int = 0,
    mask: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    moving_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Query pixels (M, 2) float32 (M <= n) and their ORB descriptors (M, 32) uint8 in ``frames[ref_frame]``.
    ``mask`` (H, W) bool limits where queries may lie (valid depth, say), ``moving_mask`` where they may lie in
    the moving regions (default ``mask``); ``depth`` (T, H, W) metres, where known, tells what moves from what is
    covered (:func:`motion_mask`)."""
    ref = gray(frames[ref_frame])
    allowed = np.ones(ref.shape, bool) if mask is None else mask.astype(bool)
    allowed_moving = allowed if moving_mask is None else moving_mask.astype(bool)
    moving_px = motion_mask(frames, ref_frame, depth=depth) if len(frames) > 1 else np.zeros(ref.shape, bool)
    # moving regions first, each searched on its own: the still scene's corners, often many more and stronger,
    # never crowd out a link's under the cap
    found = [_moving_corners(ref, allowed_moving & moving_px), _still_corners(ref, allowed & ~moving_px)]
    if sum(len(p) for p, _ in found) < 3:
        raise TrackerError("featureless reference image: fewer than 3 keypoints found")
    pts = np.concatenate([p for p, _ in found]).astype(np.float32)
    resp = np.concatenate([r for _, r in found]).astype(np.float32)
    moving = np.arange(len(pts)) < len(found[0][0])
    keep = _min_distance(pts, resp, np.flatnonzero(_two_dimensional(ref, pts)), MIN_DISTANCE)
    pts, resp, moving = pts[keep], resp[keep], moving[keep]
    # the moving regions get their share, and whatever of the still scene's share it has no corners for
    n_still = min(int((~moving).sum()), n - min(round(MOTION_SHARE * n), int(moving.sum())))
    chosen = []
    for part, budget in ((moving, n - n_still), (~moving, n_still)):
        idx = np.flatnonzero(part)
        if budget and len(idx):
            chosen.append(idx[_grid_nms(pts[idx], resp[idx], budget, ref.shape)])
    keep = np.concatenate(chosen) if chosen else np.zeros(0, int)
    return pts[keep], describe(ref, pts[keep])


def _moving_corners(ref: np.ndarray, region: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners (M, 2) and their strengths (M,) in ``region`` of grey image ``ref``: ORB's and those of the
    tracker's own measure (Shi-Tomasi: the smaller eigenvalue of the gradients' structure tensor), which finds
    the few corners of a thin or faintly textured link that ORB's FAST test misses, where ORB's pyramid finds
    more on a link seen small. All are ranked by that one measure; off the border ORB's descriptor needs."""
    inner = np.zeros_like(region)
    inner[EDGE:-EDGE, EDGE:-EDGE] = region[EDGE:-EDGE, EDGE:-EDGE]
    if not inner.any():
        return np.zeros((0, 2)), np.zeros(0)
    found = cv2.goodFeaturesToTrack(
        ref, MAX_CORNERS, CORNER_QUALITY, MIN_DISTANCE, mask=inner.astype(np.uint8) * 255, blockSize=CORNER_BLOCK
    )
    pts = np.concatenate([np.zeros((0, 2)) if found is None else found.reshape(-1, 2), _still_corners(ref, inner)[0]])
    strength = cv2.cornerMinEigenVal(ref, CORNER_BLOCK)
    return pts, strength[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)]


def _still_corners(ref: np.ndarray, region: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ORB's corners (M, 2) and responses (M,) in ``region`` of grey image ``ref``: the still scene's strongest."""
    kps = orb().detect(ref, region.astype(np.uint8) * 255) if region.any() else ()
    return np.array([k.pt for k in kps]).reshape(-1, 2), np.array([k.response for k in kps])


def _two_dimensional(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N,) whether the texture around each of ``pts`` (N, 2) varies in two directions over ``APERTURE_WINDOW``:
    on a texture of streaks (a rail's grain, a painted line) a tracker's patch slides along them when an
    occluder's edge passes by, and the track stays on the surface, so neither its look nor its depth tell."""
    eig = cv2.cornerEigenValsAndVecs(img, APERTURE_WINDOW, 3)
    u = np.clip(np.rint(pts[:, 0]).astype(int), 0, img.shape[1] - 1)
    v = np.clip(np.rint(pts[:, 1]).astype(int), 0, img.shape[0] - 1)
    l1, l2 = np.abs(eig[v, u, 0]), np.abs(eig[v, u, 1])
    return np.minimum(l1, l2) >= MIN_CORNERNESS * np.maximum(np.maximum(l1, l2), 1e-12)


def _min_distance(pts: np.ndarray, response: np.ndarray, idx: np.ndarray, radius: float) -> np.ndarray:
    """``idx`` without the points closer than ``radius`` to a stronger one (ORB finds corners at several scales)."""
    order = idx[np.argsort(-response[idx], kind="stable")]
    tree = cKDTree(pts[order])
    drop = np.zeros(len(order), bool)
    for a, b in sorted(tree.query_pairs(radius)):
        if not drop[a]:
            drop[b] = True
    return order[~drop]


def describe(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """ORB descriptors (N, 32) uint8 of grey image ``img`` at ``pts`` (N, 2), oriented by ORB's intensity
    centroid; zero rows where a point is too near the border to describe."""
    r = ORB_PATCH // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float32)
    disc = (xx**2 + yy**2) <= r * r
    f = img.astype(np.float32)
    kps = []
    for i, (x, y) in enumerate(np.asarray(pts, np.float32)):
        p = cv2.getRectSubPix(f, (2 * r + 1, 2 * r + 1), (float(x), float(y)))
        angle = np.degrees(np.arctan2((p * yy * disc).sum(), (p * xx * disc).sum())) % 360
        kps.append(cv2.KeyPoint(float(x), float(y), ORB_PATCH, float(angle), 0, 0, i))
    kps_out, desc = orb().compute(img, kps)
    out = np.zeros((len(kps), 32), np.uint8)
    if desc is not None and kps_out:
        out[[k.class_id for k in kps_out]] = desc
    return out
