"""Rigid-body poses: Kabsch-Umeyama (SVD with the determinant correction, no scale), batched, and a robust
per-frame pose of each body against its reference keypoints.

A body's pose in frame k is ``(R_k, t_k)`` with ``p_k = R_k x + t_k`` for its keypoints' reference coordinates
x (their world positions in the reference frame), so the pose is the identity there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAD_TO_SIGMA = 1.4826


def kabsch(X: np.ndarray, Y: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched weighted Kabsch: ``R`` (..., 3, 3), ``t`` (..., 3) minimising sum w |R x + t - y|^2 for
    ``X``, ``Y`` (..., n, 3) and weights ``w`` (..., n) (zero weight = missing point)."""
    X = np.asarray(X, np.float64)
    Y = np.asarray(Y, np.float64)
    w = np.ones(X.shape[:-1]) if w is None else np.asarray(w, np.float64)
    ws = np.maximum(w.sum(-1, keepdims=True), 1e-12)
    wX = w[..., None] * X
    cx = wX.sum(-2) / ws
    cy = (w[..., None] * Y).sum(-2) / ws
    H = np.swapaxes(wX, -1, -2) @ Y - ws[..., None] * cx[..., :, None] * cy[..., None, :]
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros_like(H)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cy - (R @ cx[..., None])[..., 0]
    return R, t


@dataclass(frozen=True)
class BodyPoses:
    """``R``: (T, 3, 3), ``t``: (T, 3); ``valid``: (T,) frames with a pose; ``residual``: (T,) RMS metres of the
    inlier fit; ``inliers``: (T, n) which keypoints the fit kept."""

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    residual: np.ndarray
    inliers: np.ndarray


def non_collinear(X: np.ndarray, w: np.ndarray, min_spread: float = 0.005) -> np.ndarray:
    """(...,) True where the weighted points (..., n, 3) span a plane: the second principal spread exceeds
    ``min_spread`` metres."""
    ws = np.maximum(w.sum(-1, keepdims=True), 1e-12)
    c = (w[..., None] * X).sum(-2) / ws
    Xc = X - c[..., None, :]
    C = np.swapaxes(w[..., None] * Xc, -1, -2) @ Xc / ws[..., None]
    ev = np.linalg.eigvalsh(C)
    return np.sqrt(np.maximum(ev[..., 1], 0)) > min_spread


def row_median(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median (T,) of each row's ``valid`` entries of ``values`` (T, n); NaN for a row with none."""
    count = valid.sum(1)
    v = np.sort(np.where(valid, values, np.inf), axis=1)
    rows = np.arange(len(v))
    lo, hi = np.maximum(count - 1, 0) // 2, np.maximum(count, 1) // 2
    med = 0.5 * (v[rows, lo] + v[rows, np.minimum(hi, v.shape[1] - 1)])
    return np.where(count > 0, med, np.nan)


def robust_poses(X: np.ndarray, Y: np.ndarray, visible: np.ndarray, noise: float, iterations: int = 3) -> BodyPoses:
    """Poses of one body in every frame. ``X``: (n, 3) reference coordinates; ``Y``: (T, n, 3) observations;
    ``visible``: (T, n). Outliers (mismatched or drifting keypoints) are dropped by refitting on the points within
    ``max(3 * noise, 3 * robust residual scale)``. A frame needs >= 3 non-collinear inliers."""
    T, n = visible.shape
    w = visible.astype(np.float64)
    Yf = np.where(visible[..., None], Y, 0.0)
    Xb = np.broadcast_to(X, (T, n, 3))
    R, t = kabsch(Xb, Yf, w)
    for _ in range(iterations):
        r = np.linalg.norm(X @ np.swapaxes(R, 1, 2) + t[:, None] - Yf, axis=-1)
        scale = MAD_TO_SIGMA * row_median(r, visible)
        cut = np.maximum(3 * np.nan_to_num(scale, nan=noise), 3 * noise)
        w = (visible & (r <= cut[:, None])).astype(np.float64)
        R, t = kabsch(Xb, Yf, w)
    r = np.linalg.norm(X @ np.swapaxes(R, 1, 2) + t[:, None] - Yf, axis=-1)
    inl = w > 0
    count = inl.sum(1)
    valid = (count >= 3) & non_collinear(Xb, w)
    residual = np.sqrt((np.where(inl, r, 0.0) ** 2).sum(1) / np.maximum(count, 1))
    R[~valid] = np.nan
    t[~valid] = np.nan
    return BodyPoses(R, t, valid, residual, inl)


def body_coordinates(Y: np.ndarray, visible: np.ndarray, poses: BodyPoses) -> np.ndarray:
    """Reference coordinates (n, 3) of a body's keypoints: the median over frames of ``R_k^T (y_k - t_k)``,
    which also places keypoints that were hidden in the reference frame (the median shrugs off the frames in
    which a keypoint was an outlier)."""
    ok = visible & poses.valid[:, None]
    Rt = np.swapaxes(np.nan_to_num(poses.R), 1, 2)
    x = (np.nan_to_num(Y) - np.nan_to_num(poses.t)[:, None]) @ np.swapaxes(Rt, 1, 2)
    x = np.where(ok[..., None], x, np.nan)
    with np.errstate(all="ignore"):
        return np.nanmedian(x, axis=0)
