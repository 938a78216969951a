"""Pairwise rigidity statistics (OBIK, Sec. III and VII of the paper).

For every pair of tracks (i, j), over the frames where both are visible (at least ``min_frames`` of them), the
distances d_ijk give the robust deviation ``s_ij = 1.4826 * MAD(d_ij)``; with the noise deviation ``s0_ij``
expected for a rigid pair, ``F_ij = s_ij^2 / s0_ij^2`` and ``q_ij = CDF_F(F_ij; n_ij - 1, n_noise - 1)``, the
probability that the pair's distance varies by more than noise: spread over [0, 1] for rigid pairs, near 1 for
pairs on different bodies.

The statistics stream over blocks of rows (never the (N, N, T) tensor; memory O(N^2 + block * N * T)), with
distances by a numba kernel, the median from row sorts (numpy's SIMD sort beats selection here) and the MAD read
off the sorted row by bisection (no second sort), blocks in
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

from shared.masked import MAD_TO_SIGMA

BLOCK_PAIRS = 100_000  # pairs per block: at 200 frames their distances take 80 MB
SCREEN = 3.0  # a screened deviation this many times the noise bound clears a pair
SCREEN_MIN_FRAMES = 8  # a screened deviation needs this many shared frames
Q_SATURATED = 1 - 1e-6  # q beyond it is set to 1 (F is then past the F quantile of this order)


def _robust_rows(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """1.4826 * MAD (R,) float32 of each row of ``d`` (R, T) whose ``n`` (R,) valid values are finite and the
    others +inf (NaN where ``n`` is 0). Sorts ``d`` in place (numpy's SIMD sort); the MAD then needs no second
    sort: the absolute deviations from the median, read outwards from it, are two sorted runs, whose middle
    values bisection finds."""
    d.sort(axis=-1)
    return _mad_of_sorted(d, n)


@numba.njit(cache=True, nogil=True, inline="always")
def _kth_deviation(row: np.ndarray, med: float, left: int, right: int, m: int, k: int) -> float:
    """The k-th smallest (0-based) of the runs ``med - row[left], med - row[left - 1], ...`` and ``row[right] -
    med, row[right + 1] - med, ...`` (up to ``row[m - 1]``), both ascending: bisection on how many come from the
    first."""
    na, nb = left + 1, m - right
    lo, hi = max(0, k + 1 - nb), min(k + 1, na)
    while lo < hi:
        i = (lo + hi) // 2
        if med - row[left - i] < row[right + k - i] - med:  # the first run's next beats the second's last
            lo = i + 1
        else:
            hi = i
    a = med - row[left - lo + 1] if lo > 0 else -np.inf
    b = row[right + k - lo] - med if k + 1 - lo > 0 else -np.inf
    return max(a, b)


@numba.njit(cache=True, nogil=True)
def _mad_of_sorted(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    out = np.empty(len(n), np.float32)
    for r in range(len(n)):
        m = n[r]
        if m == 0:
            out[r] = np.nan
            continue
        row = d[r]
        c = (m - 1) // 2
        med = 0.5 * (row[c] + row[m // 2])
        lo = _kth_deviation(row, med, c, c + 1, m, c)
        hi = lo if m % 2 else _kth_deviation(row, med, c, c + 1, m, m // 2)
        out[r] = MAD_TO_SIGMA * 0.5 * (lo + hi)
    return out


@numba.njit(cache=True, nogil=True)
def _pair_distances(xyz: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (K, T) float32 of pairs (ii[k], jj[k]) of tracks ``xyz`` (3, N, T) (NaN where a track is not
    seen), +inf where either is not seen, and the number of frames both are seen in (K,)."""
    x, y, z = xyz[0], xyz[1], xyz[2]
    T = xyz.shape[2]
    d = np.empty((len(ii), T), np.float32)
    n = np.zeros(len(ii), np.int32)
    for k in range(len(ii)):
        i, j = ii[k], jj[k]
        xi, yi, zi, xj, yj, zj, row = x[i], y[i], z[i], x[j], y[j], z[j], d[k]
        c = 0
        for t in range(T):
            dx, dy, dz = xi[t] - xj[t], yi[t] - yj[t], zi[t] - zj[t]
            v = np.sqrt(dx * dx + dy * dy + dz * dz)
            seen = v == v
            row[t] = v if seen else np.inf
            c += seen
        n[k] = c
    return d, n


def _block(
    xyz: np.ndarray,
    screened: np.ndarray | None,
    sigma: np.ndarray | None,
    rows: range,
    min_frames: int,
    screen: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i, j > i) of rows ``rows``: their indices and deviations."""
    N = xyz.shape[1]
    ii = np.concatenate([np.full(N - i - 1, i, np.int64) for i in rows])
    jj = np.concatenate([np.arange(i + 1, N, dtype=np.int64) for i in rows])
    dev = np.full(len(ii), np.nan, np.float32)
    exact = np.ones(len(ii), bool)
    if screened is not None and sigma is not None:
        d, ns = _pair_distances(screened, ii, jj)
        quick = _robust_rows(d, ns)
        far = (ns >= min(min_frames, SCREEN_MIN_FRAMES)) & (quick > screen * np.sqrt(sigma[ii] ** 2 + sigma[jj] ** 2))
        dev[far] = quick[far]
        exact[far] = False
    sel = np.flatnonzero(exact)
    d, n = _pair_distances(xyz, ii[sel], jj[sel])
    dev[sel] = np.where(n >= min_frames, _robust_rows(d, n), np.nan)
    return ii, jj, dev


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
    pts = np.asarray(points, np.float32)
    seen = np.asarray(visible, bool) & np.isfinite(pts).all(-1)
    xyz = np.ascontiguousarray(np.where(seen[..., None], pts, np.nan).transpose(2, 1, 0))  # (3, N, T)
    screened = np.ascontiguousarray(xyz[:, :, ::stride]) if sigma is not None and stride > 1 else None
    sig = None if sigma is None else np.asarray(sigma, np.float32)
    frames = seen.astype(np.float32)
    cnt = np.rint(frames.T @ frames).astype(np.int32)  # exact: counts stay far below 2^24
    np.fill_diagonal(cnt, 0)
    s = np.full((N, N), np.nan, np.float32)
    blocks, start = [], 0
    while start < N:
        b = max(1, BLOCK_PAIRS // max(1, N - start))
        blocks.append(range(start, min(N, start + b)))
        start += b

    def run(rows: range) -> None:
        ii, jj, dev = _block(xyz, screened, sig, rows, max(min_frames, 2), screen)
        s[ii, jj] = s[jj, ii] = dev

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


@numba.njit(cache=True, nogil=True)
def _unsaturated(s: np.ndarray, n: np.ndarray, bound: np.ndarray, saturation: np.ndarray) -> np.ndarray:
    """Pairs (K, 2) i < j with a finite ``s`` whose F may stay below ``saturation[n - 1]`` (indexed by the
    numerator's degrees of freedom) with any noise deviation up to ``sqrt(bound_i + bound_j)``."""
    N = len(s)
    out = np.empty((N * (N - 1) // 2, 2), np.int64)
    k = 0
    for i in range(N):
        for j in range(i + 1, N):
            v = s[i, j]
            if v == v and v * v < saturation[n[i, j] - 1] * (bound[i] + bound[j]):
                out[k, 0], out[k, 1] = i, j
                k += 1
    return out[:k].copy()


def dissimilarity(
    s: np.ndarray,
    n: np.ndarray,
    s0: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray],
    n_noise: int,
    sigma_max: np.ndarray | None = None,
) -> np.ndarray:
    """q (N, N) float32 in [0, 1]: ``CDF_F(s^2 / s0^2; n - 1, n_noise - 1)``, 1 where a pair is unmeasured or q
    exceeds ``Q_SATURATED``, 0 on the diagonal. ``s0`` is the rigid pairs' expected deviation: an (N, N) array,
    or a function of the pairs' indices (i, j) -> (K,) evaluated only where needed: with ``sigma_max`` (N,), the
    largest per-track deviation, pairs saturated even at the largest possible s0 get q = 1 without it."""
    dfd = max(n_noise - 1, 1)
    with np.errstate(invalid="ignore"):
        saturation = np.nan_to_num(special.fdtri(np.arange(max(int(n.max()), 1)), dfd, Q_SATURATED), nan=np.inf)
    bound = np.full(len(s), np.inf) if sigma_max is None else np.square(np.asarray(sigma_max, np.float64))
    pairs = _unsaturated(s, n, bound, saturation)
    ii, jj = pairs[:, 0], pairs[:, 1]
    s0k = s0(ii, jj) if callable(s0) else s0[ii, jj]
    F = np.square(s[ii, jj].astype(np.float64)) / np.maximum(np.square(s0k), 1e-18)
    dfn = n[ii, jj] - 1
    qk = np.ones(len(F))
    below = np.flatnonzero(saturation[dfn] > F)
    qk[below] = _f_cdf(F[below], dfn[below], dfd)
    q = np.ones(s.shape, np.float32)
    q[ii, jj] = q[jj, ii] = qk
    np.fill_diagonal(q, 0.0)
    return q
