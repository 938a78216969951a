"""Pairwise rigidity statistics (OBIK, Sec. III and VII of the paper).

For every pair of tracks (i, j), over the frames where both are visible (at least ``min_frames`` of them), the
distances d_ijk give the robust deviation ``s_ij = 1.4826 * MAD(d_ij)``; with the noise deviation ``s0_ij``
expected for a rigid pair, ``F_ij = s_ij^2 / s0_ij^2`` and ``q_ij = CDF_F(F_ij; n_ij - 1, n_noise - 1)``, the
probability that the pair's distance varies by more than noise: spread over [0, 1] for rigid pairs, near 1 for
pairs on different bodies.

The statistics stream over blocks of rows (never the (N, N, T) tensor; memory O(N^2 + block * N * T)), with
distances by a numba kernel, median and MAD from row sorts (numpy's SIMD sort beats selection here), blocks in
two threads (the kernel and the sorts release the GIL; the kernel is serial, so no threading layer is involved).
Screening: with per-track noise given (each track's largest deviation in any direction, so that a pair's noise
deviation is at most ``sqrt(sigma_i^2 + sigma_j^2)``), each pair's deviation is first computed on every
``stride``-th frame; a pair whose screened deviation exceeds ``screen`` times that bound is certainly not rigid
(F >= screen^2: its q is 1 to six digits or more) and keeps the screened value; only the others pay for the exact
statistics.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from scipy import special

MAD_TO_SIGMA = 1.4826
BLOCK_PAIRS = 100_000  # pairs per block: at 200 frames their distances take 80 MB
SCREEN = 3.0  # a screened deviation this many times the noise bound clears a pair
SCREEN_MIN_FRAMES = 8  # a screened deviation needs this many shared frames
Q_SATURATED_F = 100.0  # beyond it q > 1 - 1e-5 for the degrees of freedom used (>= 9): q is set to 1


def _robust_rows(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """1.4826 * MAD of each row of ``d`` (R, T) whose first ``n`` (R,) sorted values are the valid ones
    (invalid entries are +inf). Sorts ``d`` in place."""
    d.sort(axis=-1)
    rows = np.arange(len(d))
    lo, hi = np.maximum(n - 1, 0) // 2, n // 2
    med = 0.5 * (d[rows, lo] + d[rows, hi])
    np.subtract(d, med[:, None], out=d)
    np.abs(d, out=d)  # inf stays inf, so it sorts last again
    d.sort(axis=-1)
    return MAD_TO_SIGMA * 0.5 * (d[rows, lo] + d[rows, hi])


@numba.njit(cache=True, nogil=True)
def _pair_distances(
    pts: np.ndarray, vis: np.ndarray, ii: np.ndarray, jj: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances (K, ceil(T / stride)) float32 of pairs (ii[k], jj[k]) on every ``stride``-th frame, +inf where
    either is not visible; the number of those frames both are visible in (K,), and of all frames (K,)."""
    T = vis.shape[1]
    tt = (T + stride - 1) // stride
    d = np.empty((len(ii), tt), np.float32)
    n = np.zeros(len(ii), np.int32)
    n_all = np.zeros(len(ii), np.int32)
    for k in range(len(ii)):
        i, j = ii[k], jj[k]
        c = 0
        for t in range(T):
            c += vis[i, t] & vis[j, t]
        n_all[k] = c
        c = 0
        for u in range(tt):
            t = u * stride
            if vis[i, t] and vis[j, t]:
                dx = pts[i, t, 0] - pts[j, t, 0]
                dy = pts[i, t, 1] - pts[j, t, 1]
                dz = pts[i, t, 2] - pts[j, t, 2]
                d[k, u] = np.sqrt(dx * dx + dy * dy + dz * dz)
                c += 1
            else:
                d[k, u] = np.inf
        n[k] = c
    return d, n, n_all


def _block(
    pts: np.ndarray, vis: np.ndarray, sigma: np.ndarray | None, rows: range, min_frames: int, screen: float, stride: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i, j > i) of rows ``rows``: their indices, deviations and shared frame counts."""
    N = vis.shape[0]
    ii = np.concatenate([np.full(N - i - 1, i, np.int64) for i in rows])
    jj = np.concatenate([np.arange(i + 1, N, dtype=np.int64) for i in rows])
    dev = np.full(len(ii), np.nan, np.float32)
    exact = np.ones(len(ii), bool)
    counts = None
    if sigma is not None and stride > 1:
        d, ns, counts = _pair_distances(pts, vis, ii, jj, stride)
        can = ns >= min(min_frames, SCREEN_MIN_FRAMES)
        quick = _robust_rows(d[can], ns[can])
        s0 = np.sqrt(sigma[ii[can]] ** 2 + sigma[jj[can]] ** 2)
        clear = np.flatnonzero(can)[quick > screen * s0]
        dev[clear] = quick[quick > screen * s0]
        exact[clear] = False
    d, n, _ = _pair_distances(pts, vis, ii[exact], jj[exact], 1)
    ok = n >= min_frames
    sel = np.flatnonzero(exact)
    dev[sel[ok]] = _robust_rows(d[ok], n[ok])
    if counts is None:
        counts = np.zeros(len(ii), np.int32)
        counts[sel] = n
    return ii, jj, dev, counts


def pairwise_deviation(
    points: np.ndarray,
    visible: np.ndarray,
    sigma: np.ndarray | None = None,
    min_frames: int = 10,
    screen: float = SCREEN,
    stride: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust deviations ``s`` (N, N) float32 metres (NaN where a pair shares fewer than ``min_frames``
    frames, and on the diagonal) and shared frame counts ``n`` (N, N) int32 of tracks ``points`` (T, N, 3)
    with ``visible`` (T, N). With per-track noise ``sigma`` (N,) metres (the largest in any direction), clearly
    non-rigid pairs are screened (see the module docstring); without it every pair is exact."""
    N = visible.shape[1]
    pts = np.ascontiguousarray(np.transpose(points, (1, 0, 2)), dtype=np.float32)
    vis = np.ascontiguousarray(visible.T) & np.isfinite(pts).all(-1)
    sig = None if sigma is None else np.asarray(sigma, np.float32)
    s = np.full((N, N), np.nan, np.float32)
    cnt = np.zeros((N, N), np.int32)
    blocks, start = [], 0
    while start < N:
        b = max(1, BLOCK_PAIRS // max(1, N - start))
        blocks.append(range(start, min(N, start + b)))
        start += b

    def run(rows: range) -> None:
        ii, jj, dev, n = _block(pts, vis, sig, rows, max(min_frames, 2), screen, stride)
        s[ii, jj] = s[jj, ii] = dev
        cnt[ii, jj] = cnt[jj, ii] = n

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(run, blocks))
    return s, cnt


def _f_cdf(x: np.ndarray, dfn: np.ndarray, dfd: int, parts: int = 2) -> np.ndarray:
    """The F distribution's CDF at ``x`` with ``(dfn, dfd)`` degrees of freedom, in ``parts`` threads (the ufunc
    releases the GIL)."""
    out = np.empty(len(x))
    cuts = np.linspace(0, len(x), parts + 1).astype(int)

    def run(k: int) -> None:
        a, b = cuts[k], cuts[k + 1]
        special.fdtr(dfn[a:b], dfd, x[a:b], out=out[a:b])

    with ThreadPoolExecutor(max_workers=parts) as pool:
        list(pool.map(run, range(parts)))
    return out


def dissimilarity(
    s: np.ndarray,
    n: np.ndarray,
    s0: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray],
    n_noise: int,
    sigma_max: np.ndarray | None = None,
) -> np.ndarray:
    """q (N, N) float32 in [0, 1]: ``CDF_F(s^2 / s0^2; n - 1, n_noise - 1)``, 1 where a pair is unmeasured, 0 on
    the diagonal. ``s0`` is the rigid pairs' expected deviation: an (N, N) array, or a function of the pairs'
    indices (i, j) -> (K,) evaluated only where needed: with ``sigma_max`` (N,), the largest per-track deviation,
    pairs whose F is beyond saturation even at the largest possible s0 get q = 1 without it."""
    iu, ju = np.triu_indices(len(s), 1)
    si = s[iu, ju].astype(np.float64)
    need = np.isfinite(si)
    if sigma_max is not None:
        bound = np.square(sigma_max[iu]) + np.square(sigma_max[ju])
        need &= np.square(si) < Q_SATURATED_F * bound
    ii, jj = iu[need], ju[need]
    s0k = s0(ii, jj) if callable(s0) else s0[ii, jj]
    F = np.square(si[need]) / np.maximum(np.square(s0k), 1e-18)
    qk = np.ones(len(F))
    finite = np.isfinite(F) & (F < Q_SATURATED_F)
    qk[finite] = _f_cdf(F[finite], n[ii, jj][finite] - 1, max(n_noise - 1, 1))
    q = np.ones(s.shape, np.float32)
    q[ii, jj] = q[jj, ii] = qk
    np.fill_diagonal(q, 0.0)
    return q
