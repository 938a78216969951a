"""Rigid-body poses: a robust per-frame pose of each body against its reference keypoints (Kabsch,
:func:`shared.geometry.kabsch`).

A body's pose in frame k is ``(R_k, t_k)`` with ``p_k = R_k x + t_k`` for its keypoints' reference coordinates
x (their world positions in the reference frame), so the pose is the identity there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from shared.geometry import kabsch_from_moments
from shared.masked import MAD_TO_SIGMA, frame_median, row_median

MIN_SPREAD = 0.005  # metres: the second principal spread of a frame's inliers that makes them a plane ...
SPREAD_OF_NOISE = 2.0  # ... or this many times the keypoints' noise, where that is less (a small body)
ASTRAY = 20.0  # a frame whose pose leaves this many times the body's median residual over frames has none


@numba.njit(cache=True, nogil=True)
def _moments(X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per frame the weighted sums of 1, x, y, x y^T and x x^T of keypoints ``X`` (n, 3) observed at ``Y``
    (T, n, 3) with weights ``w`` (T, n), each summed over the keypoints in order."""
    T, n = w.shape
    ws, sx, sy = np.zeros(T), np.zeros((T, 3)), np.zeros((T, 3))
    sxy, sxx = np.zeros((T, 3, 3)), np.zeros((T, 3, 3))
    for t in range(T):
        s1 = sx0 = sx1 = sx2 = sy0 = sy1 = sy2 = 0.0
        a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0  # x y^T
        b00 = b01 = b02 = b10 = b11 = b12 = b20 = b21 = b22 = 0.0  # x x^T
        for i in range(n):
            wi = w[t, i]
            if wi == 0.0:
                continue
            x0, x1, x2 = wi * X[i, 0], wi * X[i, 1], wi * X[i, 2]
            y0, y1, y2 = Y[t, i, 0], Y[t, i, 1], Y[t, i, 2]
            s1 += wi
            sx0, sx1, sx2 = sx0 + x0, sx1 + x1, sx2 + x2
            sy0, sy1, sy2 = sy0 + wi * y0, sy1 + wi * y1, sy2 + wi * y2
            a00, a01, a02 = a00 + x0 * y0, a01 + x0 * y1, a02 + x0 * y2
            a10, a11, a12 = a10 + x1 * y0, a11 + x1 * y1, a12 + x1 * y2
            a20, a21, a22 = a20 + x2 * y0, a21 + x2 * y1, a22 + x2 * y2
            b00, b01, b02 = b00 + x0 * X[i, 0], b01 + x0 * X[i, 1], b02 + x0 * X[i, 2]
            b10, b11, b12 = b10 + x1 * X[i, 0], b11 + x1 * X[i, 1], b12 + x1 * X[i, 2]
            b20, b21, b22 = b20 + x2 * X[i, 0], b21 + x2 * X[i, 1], b22 + x2 * X[i, 2]
        ws[t] = s1
        sx[t, 0], sx[t, 1], sx[t, 2], sy[t, 0], sy[t, 1], sy[t, 2] = sx0, sx1, sx2, sy0, sy1, sy2
        sxy[t, 0, 0], sxy[t, 0, 1], sxy[t, 0, 2] = a00, a01, a02
        sxy[t, 1, 0], sxy[t, 1, 1], sxy[t, 1, 2] = a10, a11, a12
        sxy[t, 2, 0], sxy[t, 2, 1], sxy[t, 2, 2] = a20, a21, a22
        sxx[t, 0, 0], sxx[t, 0, 1], sxx[t, 0, 2] = b00, b01, b02
        sxx[t, 1, 0], sxx[t, 1, 1], sxx[t, 1, 2] = b10, b11, b12
        sxx[t, 2, 0], sxx[t, 2, 1], sxx[t, 2, 2] = b20, b21, b22
    return ws, sx, sy, sxy, sxx


@numba.njit(cache=True, nogil=True)
def residuals(X: np.ndarray, Y: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``|R_k x_i + t_k - y_ki|`` (T, n) of keypoints ``X`` (n, 3) observed at ``Y`` (T, n, 3) under poses ``R``
    (T, 3, 3), ``t`` (T, 3), all finite."""
    T, n = Y.shape[0], Y.shape[1]
    out = np.empty((T, n))
    for k in range(T):
        for i in range(n):
            s = 0.0
            for a in range(3):
                v = R[k, a, 0] * X[i, 0] + R[k, a, 1] * X[i, 1] + R[k, a, 2] * X[i, 2] + t[k, a] - Y[k, i, a]
                s += v * v
            out[k, i] = np.sqrt(s)
    return out


@dataclass(frozen=True)
class BodyPoses:
    """``R``: (T, 3, 3), ``t``: (T, 3); ``valid``: (T,) frames with a pose; ``residual``: (T,) RMS metres of the
    inlier fit; ``inliers``: (T, n) which keypoints the fit kept."""

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    residual: np.ndarray
    inliers: np.ndarray


def robust_poses(X: np.ndarray, Y: np.ndarray, visible: np.ndarray, noise: float, iterations: int = 3) -> BodyPoses:
    """Poses of one body in every frame. ``X``: (n, 3) reference coordinates; ``Y``: (T, n, 3) observations;
    ``visible``: (T, n). Outliers (mismatched or drifting keypoints) are dropped by refitting on the points within
    ``max(3 * noise, 3 * robust residual scale)``. A frame needs >= 3 inliers that span a plane (their second
    principal spread above ``min(MIN_SPREAD, SPREAD_OF_NOISE * noise)``: what the noise can tell from a line), and
    a residual within ``ASTRAY`` times the body's median over frames (or 3 * noise): where most of a body's
    tracks went astray together, the robust scale follows them and keeps them all as inliers (the zoo gantry's
    tool at 1280x960, seed 2: 6 frames of 151 at 85 cm, the others 1-3 mm), and such a pose is no pose.
    ``noise``: the keypoints' per-axis standard deviation, metres."""
    X = np.ascontiguousarray(X, np.float64)
    Yf = np.ascontiguousarray(Y, np.float64)  # what it holds where not visible is weighted 0 and masked out
    w = visible.astype(np.float64)
    moments = _moments(X, Yf, w)
    R, t = kabsch_from_moments(*moments[:4])
    r = residuals(X, Yf, R, t)
    for _ in range(iterations):
        scale = MAD_TO_SIGMA * row_median(r, visible)
        cut = np.maximum(3 * np.nan_to_num(scale, nan=noise), 3 * noise)
        kept = (visible & (r <= cut[:, None])).astype(np.float64)
        if np.array_equal(kept, w):  # the same inliers give the same poses: the fit has converged
            break
        w = kept
        moments = _moments(X, Yf, w)
        R, t = kabsch_from_moments(*moments[:4])
        r = residuals(X, Yf, R, t)
    inl = w > 0
    count = inl.sum(1)
    ws, sx, _, _, sxx = moments
    c = sx / np.maximum(ws, 1e-12)[:, None]
    spread = np.linalg.eigvalsh(sxx / np.maximum(ws, 1e-12)[:, None, None] - c[:, :, None] * c[:, None, :])
    valid = (count >= 3) & (np.sqrt(np.maximum(spread[:, 1], 0)) > min(MIN_SPREAD, SPREAD_OF_NOISE * noise))
    residual = np.sqrt((np.where(inl, r, 0.0) ** 2).sum(1) / np.maximum(count, 1))
    if valid.any():
        valid &= residual <= max(ASTRAY * float(np.median(residual[valid])), 3 * noise)
    R[~valid] = np.nan
    t[~valid] = np.nan
    return BodyPoses(R, t, valid, residual, inl)


def body_coordinates(Y: np.ndarray, visible: np.ndarray, poses: BodyPoses) -> np.ndarray:
    """Reference coordinates (n, 3) of a body's keypoints: the median over frames of ``R_k^T (y_k - t_k)``,
    which also places keypoints that were hidden in the reference frame (the median shrugs off the frames in
    which a keypoint was an outlier)."""
    ok = visible & poses.valid[:, None]
    Rt = np.swapaxes(np.nan_to_num(poses.R), 1, 2)
    clean = Y if np.isfinite(Y).all() else np.nan_to_num(Y)  # np.nan_to_num copies even an array it leaves
    x = (clean - np.nan_to_num(poses.t)[:, None]) @ np.swapaxes(Rt, 1, 2)
    return frame_median(x, ok)
