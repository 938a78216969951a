"""Tracking metrics against ground truth.

TAP-Vid (``query_mode="first"``, queries in the reference frame, evaluated on the frames after it; coordinates
scaled to 256x256 first): <delta^x_avg> over x in {1, 2, 4, 8, 16}, Average Jaccard (AJ) and occlusion accuracy
(OA), all x100. Besides: the median 2D error at full resolution and the share of predicted-visible observations
off by more than 4 px, the median 3D error (mm), and tracks per true body.
"""

from __future__ import annotations

import numpy as np

THRESHOLDS = (1, 2, 4, 8, 16)


def tapvid(
    pred_uv: np.ndarray,
    pred_vis: np.ndarray,
    gt_uv: np.ndarray,
    gt_vis: np.ndarray,
    size: tuple[int, int],
    ref_frame: int = 0,
) -> dict[str, float]:
    """TAP-Vid metrics of one video. ``*_uv``: (T, N, 2) pixels; ``*_vis``: (T, N) bool; ``size``: (W, H)."""
    scale = np.array([256.0 / size[0], 256.0 / size[1]])
    evaluated = np.zeros(gt_vis.shape, bool)
    evaluated[ref_frame + 1 :] = True
    evaluated &= gt_vis[ref_frame][None, :]  # queries must be visible in their query frame
    err = np.linalg.norm((np.nan_to_num(pred_uv, nan=1e6) - gt_uv) * scale, axis=-1)
    err[~np.isfinite(err)] = np.inf
    gt_v = gt_vis & evaluated
    pr_v = pred_vis & evaluated
    oa = float(((pred_vis == gt_vis) & evaluated).sum() / max(evaluated.sum(), 1))
    deltas, jaccards = [], []
    for x in THRESHOLDS:
        within = err < x
        deltas.append((within & gt_v).sum() / max(gt_v.sum(), 1))
        tp = (within & gt_v & pr_v).sum()
        fp = (pr_v & (~gt_v | ~within)).sum()
        jaccards.append(tp / max(gt_v.sum() + fp, 1))
    return {"delta_avg": 100 * float(np.mean(deltas)), "AJ": 100 * float(np.mean(jaccards)), "OA": 100 * oa}


def pixel_errors(pred_uv: np.ndarray, pred_vis: np.ndarray, gt_uv: np.ndarray, gt_vis: np.ndarray) -> dict[str, float]:
    """Full-resolution errors of the predicted-visible observations: median, and the share off by > 4 px (an
    observation predicted visible but hidden in the ground truth counts as off)."""
    err = np.linalg.norm(pred_uv - gt_uv, axis=-1)
    err[~gt_vis] = np.inf
    e = err[pred_vis]
    return {
        "median_px": float(np.median(e[np.isfinite(e)])) if np.isfinite(e).any() else float("nan"),
        "off_4px_share": float((e > 4).mean()) if len(e) else float("nan"),
    }


def errors_3d(
    points: np.ndarray, visible: np.ndarray, gt_points: np.ndarray, gt_visible: np.ndarray
) -> dict[str, float]:
    """3D errors (mm) of the visible lifted observations against the true points (T, N, 3)."""
    err = np.linalg.norm(points - gt_points, axis=-1) * 1000.0
    e = err[visible & gt_visible]
    if not len(e):
        return {"median_mm": float("nan"), "p90_mm": float("nan"), "off_20mm_share": float("nan")}
    return {
        "median_mm": float(np.median(e)),
        "p90_mm": float(np.percentile(e, 90)),
        "off_20mm_share": float((err[visible] > 20).mean()),
    }


def tracks_per_link(link: np.ndarray, visible: np.ndarray, names: list[str], min_share: float = 0.8) -> dict[str, int]:
    """Tracks on each true link that are visible in at least ``min_share`` of the frames."""
    good = visible.mean(0) >= min_share
    return {name: int(((link == i) & good).sum()) for i, name in enumerate(names)}
