"""Reductions of arrays with a validity mask (an entry is missing where the mask is False, whatever its value),
by sorting, with no warning for a row that has no valid entry (as ``np.nanmedian`` gives)."""

from __future__ import annotations

import numpy as np

MAD_TO_SIGMA = 1.4826  # a Gaussian sample's median absolute deviation times this is its standard deviation


def row_median(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median (T,) of each row's ``valid`` entries of ``values`` (T, n); NaN for a row with none."""
    count = valid.sum(1)
    v = np.sort(np.where(valid, values, np.inf), axis=1)
    rows = np.arange(len(v))
    lo, hi = np.maximum(count - 1, 0) // 2, np.maximum(count, 1) // 2
    med = 0.5 * (v[rows, lo] + v[rows, np.minimum(hi, v.shape[1] - 1)])
    return np.where(count > 0, med, np.nan)


def frame_median(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over frames (n, 3) of points ``x`` (T, n, 3) where ``valid`` (T, n); NaN for a point never valid."""
    T, n = valid.shape
    rows = np.ascontiguousarray(np.moveaxis(x, 0, -1)).reshape(n * 3, T)
    return row_median(rows, np.repeat(valid.T, 3, axis=0)).reshape(n, 3)
