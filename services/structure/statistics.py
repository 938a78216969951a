"""Pairwise rigidity statistics (OBIK, Sec. III and VII of the paper).

For every pair of tracks (i, j), over the frames where both are visible (at least ``min_frames`` of them), the
distances d_ijk give the robust deviation ``s_ij = 1.4826 * MAD(d_ij)``; with the noise deviation ``s0_ij``
expected for a rigid pair, ``F_ij = s_ij^2 / s0_ij^2`` and ``q_ij = CDF_F(F_ij; n_ij - 1, n_noise - 1)``, the
probability that the pair's distance varies by more than noise: spread over [0, 1] for rigid pairs, near 1 for
pairs on different bodies.

The statistics stream over tiles of pairs (contiguous runs of the upper triangle, ``TILE_VALUES`` distances
each, about a last-level cache: a tile's distances, sort and MAD mostly stay in it), each tile going from
positions to q at once: the only (N, N) arrays are q and which pairs were measured; nothing else grows with
N^2 or N^2 T. Distances by a numba kernel, the median from row sorts (numpy's SIMD sort beats selection here)
and the MAD read off the sorted row by bisection (no second sort), tiles in two threads (the kernels and the
sorts release the GIL; the kernels are serial, so no threading layer is involved).
Screening: with per-track noise given (each track's largest deviation in any direction, so that a pair's noise
deviation is at most ``sqrt(sigma_i^2 + sigma_j^2)``), each pair's deviation is first computed on every
``stride``-th frame; a pair whose screened deviation exceeds ``screen`` times that bound is certainly not rigid
(F >= screen^2: its q is 1 to six digits or more) and keeps the screened value; only the others pay for the exact
statistics.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from scipy import special

from shared.masked import MAD_TO_SIGMA

TILE_VALUES = 1 << 22  # distances per tile of pairs (16 MB: 20971 pairs at 200 frames)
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


@numba.njit(cache=True, nogil=True)
def _pair_counts(seen: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
    """Frames (K,) int32 in which both tracks of pairs (ii[k], jj[k]) are seen, from ``seen`` (N, T) bool."""
    n = np.zeros(len(ii), np.int32)
    for k in range(len(ii)):
        a, b = seen[ii[k]], seen[jj[k]]
        c = 0
        for t in range(len(a)):
            c += a[t] & b[t]
        n[k] = c
    return n


def _deviations(
    xyz: np.ndarray,
    seen: np.ndarray,
    screened: np.ndarray | None,
    sigma: np.ndarray | None,
    ii: np.ndarray,
    jj: np.ndarray,
    min_frames: int,
    screen: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Deviations (K,) float32 (NaN where a pair shares fewer than ``min_frames`` frames) and shared frame
    counts (K,) int32 of pairs (ii[k], jj[k]); pairs cleared by screening keep their screened deviation."""
    dev = np.full(len(ii), np.nan, np.float32)
    n = np.empty(len(ii), np.int32)
    exact = np.ones(len(ii), bool)
    if screened is not None and sigma is not None:
        d, ns = _pair_distances(screened, ii, jj)
        quick = _robust_rows(d, ns)
        far = (ns >= min(min_frames, SCREEN_MIN_FRAMES)) & (quick > screen * np.sqrt(sigma[ii] ** 2 + sigma[jj] ** 2))
        dev[far] = quick[far]
        n[far] = _pair_counts(seen, ii[far], jj[far])
        exact[far] = False
    sel = np.flatnonzero(exact)
    d, ne = _pair_distances(xyz, ii[sel], jj[sel])
    dev[sel] = np.where(ne >= min_frames, _robust_rows(d, ne), np.nan)
    n[sel] = ne
    return dev, n


def _tile_pairs(N: int, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j > i) number ``start`` to ``stop`` of the upper triangle of (N, N), row by row."""
    k = np.arange(start, stop, dtype=np.int64)
    rows = np.arange(N, dtype=np.int64)
    first = rows * (2 * N - rows - 1) // 2  # the number of the first pair (i, i + 1) of each row
    ii = np.searchsorted(first, k, side="right") - 1
    return ii, k - first[ii] + ii + 1


@dataclass(frozen=True)
class Rigidity:
    q: np.ndarray  # (N, N) float32 dissimilarity in [0, 1]: 1 where a pair is unmeasured, 0 on the diagonal
    measured: np.ndarray  # (N, N) bool: pairs seen together in at least min_frames frames (False on the diagonal)


def rigidity(
    points: np.ndarray,
    visible: np.ndarray,
    s0: Callable[[np.ndarray, np.ndarray], np.ndarray],
    n_noise: int,
    sigma: np.ndarray | None = None,
    min_frames: int = 10,
    screen: float = SCREEN,
    stride: int = 8,
) -> Rigidity:
    """The dissimilarity of every pair of tracks ``points`` (T, N, 3) with ``visible`` (T, N), from its robust
    deviation and shared frames (:func:`dissimilarity`); ``s0`` gives the rigid pairs' expected deviation (K,)
    of pairs (i, j). With per-track noise ``sigma`` (N,) metres (the largest in any direction), clearly
    non-rigid pairs are screened (see the module docstring) and pairs saturated at the largest possible s0 get
    q = 1 without it; without ``sigma`` every pair is exact. Tiles of ``TILE_VALUES // T`` pairs, in two threads:
    beyond q and ``measured``, memory does not grow with N^2 T."""
    T, N = visible.shape
    pts = np.asarray(points, np.float32)
    seen = np.asarray(visible, bool) & np.isfinite(pts).all(-1)
    xyz = np.ascontiguousarray(np.where(seen[..., None], pts, np.nan).transpose(2, 1, 0))  # (3, N, T)
    seen_nt = np.ascontiguousarray(seen.T)
    screened = np.ascontiguousarray(xyz[:, :, ::stride]) if sigma is not None and stride > 1 else None
    sig = None if sigma is None else np.asarray(sigma, np.float32)
    q = np.ones((N, N), np.float32)
    measured = np.zeros((N, N), bool)
    pairs, step = N * (N - 1) // 2, max(1, TILE_VALUES // max(T, 1))

    def run(start: int) -> None:
        ii, jj = _tile_pairs(N, start, min(pairs, start + step))
        dev, n = _deviations(xyz, seen_nt, screened, sig, ii, jj, max(min_frames, 2), screen)
        qk = dissimilarity(dev, n, ii, jj, s0, n_noise, sigma, T).astype(np.float32)
        q[ii, jj] = q[jj, ii] = qk
        measured[ii, jj] = measured[jj, ii] = n >= min_frames

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(run, range(0, pairs, step)))
    np.fill_diagonal(q, 0.0)
    return Rigidity(q, measured)


@numba.njit(cache=True, nogil=True)
def _unsaturated(s: np.ndarray, n: np.ndarray, bound: np.ndarray, saturation: np.ndarray) -> np.ndarray:
    """Which pairs (K,) of finite ``s`` may have an F below ``saturation[n - 1]`` (indexed by the numerator's
    degrees of freedom) with any noise deviation up to ``sqrt(bound)``."""
    out = np.zeros(len(s), np.bool_)
    for k in range(len(s)):
        v = s[k]
        out[k] = v == v and v * v < saturation[n[k] - 1] * bound[k]
    return out


@functools.lru_cache(maxsize=8)
def _saturation(frames: int, dfd: int) -> np.ndarray:
    """The F value (frames,) beyond which q exceeds ``Q_SATURATED``, by the numerator's degrees of freedom."""
    with np.errstate(invalid="ignore"):
        table = np.nan_to_num(special.fdtri(np.arange(max(frames, 1)), dfd, Q_SATURATED), nan=np.inf)
    table.flags.writeable = False
    return table


def dissimilarity(
    s: np.ndarray,
    n: np.ndarray,
    ii: np.ndarray,
    jj: np.ndarray,
    s0: Callable[[np.ndarray, np.ndarray], np.ndarray],
    n_noise: int,
    sigma_max: np.ndarray | None = None,
    frames: int | None = None,
) -> np.ndarray:
    """q (K,) float64 in [0, 1] of pairs (ii[k], jj[k]) with deviations ``s`` (K,) float32 (NaN: unmeasured)
    and shared frame counts ``n`` (K,) (at most ``frames``): ``CDF_F(s^2 / s0^2; n - 1, n_noise - 1)``, 1 where
    a pair is unmeasured or q exceeds ``Q_SATURATED``. ``s0`` is the rigid pairs' expected deviation, a function
    of the pairs' indices (i, j) -> (K,) evaluated only where needed: with ``sigma_max`` (N,), the largest
    per-track deviation, pairs saturated even at the largest possible s0 get q = 1 without it."""
    dfd = max(n_noise - 1, 1)
    saturation = _saturation(int(n.max(initial=0)) if frames is None else frames, dfd)
    if sigma_max is None:
        bound = np.full(len(s), np.inf)
    else:
        var = np.square(np.asarray(sigma_max, np.float64))
        bound = var[ii] + var[jj]
    s = np.asarray(s, np.float32)
    k = np.flatnonzero(_unsaturated(s, n, bound, saturation))
    F = np.square(s[k].astype(np.float64)) / np.maximum(np.square(s0(ii[k], jj[k])), 1e-18)
    dfn = n[k] - 1
    qk = np.ones(len(F))
    below = np.flatnonzero(saturation[dfn] > F)
    qk[below] = special.fdtr(dfn[below], dfd, F[below])
    q = np.ones(len(s))
    q[k] = qk
    return q
