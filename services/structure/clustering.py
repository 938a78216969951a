"""Clustering tracks into rigid bodies from the dissimilarity q (N, N).

**complete** (the original OBIK, the baseline): agglomerative clustering with complete linkage on q, cut where
the linkage exceeds ``threshold``: every pair inside a cluster has q <= threshold.

**quasi-clique** (the paper's robust "almost-complete linkage"): the graph with an edge where q < ``threshold``
(``threshold`` is the rigidity test's confidence: at 0.99 a rigid pair loses its edge 1% of the time); then, on
what remains of the graph, repeatedly:
1. greedy peeling (Charikar): remove the vertices of lowest degree, in rounds of those below (1 + eps) times the
   average degree, and keep the densest subgraph met on the way (highest average degree);
2. trim it to a gamma-quasi-clique: remove, one by one, the member with the fewest connections inside until
   every member is connected to at least ``gamma * (|C| - 1)`` others and, when ``max_missing`` (the paper's s)
   is set, misses at most that many. Pairs never seen together often enough to be tested (tracks visible in
   different frames) are no evidence either way: they count neither as connections nor in ``|C| - 1``;
3. if it has at least ``min_size`` members it is a body; remove it from the graph and go on, else stop.
Tracks in no body stay unassigned (label -1): outliers, mismatched tracks, points seen too rarely.

What the parameters do: ``threshold`` decides which pairs count as rigid; ``gamma`` how many of its co-members'
rigidity tests a track may fail (1 - gamma of them) and still belong, so lower gamma tolerates noisier trackers;
``max_missing`` caps the failures absolutely; ``min_size`` is the smallest body worth a pose (>= 3 points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster import hierarchy


@dataclass(frozen=True)
class Clustering:
    labels: np.ndarray  # (N,) int, -1 = unassigned; bodies numbered by decreasing size
    method: str
    gamma: float | None
    threshold: float
    linkage: np.ndarray | None = None  # complete-linkage matrix (scipy format), for the dendrogram

    @property
    def clusters(self) -> int:
        return int(self.labels.max() + 1) if len(self.labels) else 0

    @property
    def unassigned(self) -> int:
        return int((self.labels < 0).sum())


def _renumber(labels: np.ndarray, min_size: int) -> np.ndarray:
    """Clusters smaller than ``min_size`` become -1; the rest are numbered 0.. by decreasing size."""
    out = np.full(len(labels), -1)
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    order = np.lexsort((ids, -counts))
    for new, k in enumerate(i for i in order if counts[i] >= min_size):
        out[labels == ids[k]] = new
    return out


def condensed(q: np.ndarray) -> np.ndarray:
    """The upper triangle of ``q`` (N, N), row by row, as float64: scipy's condensed form (what
    ``squareform(q.astype(np.float64))`` gives, without a float64 copy of the whole matrix)."""
    N = len(q)
    out = np.empty(N * (N - 1) // 2)
    start = 0
    for i in range(N - 1):
        out[start : start + N - 1 - i] = q[i, i + 1 :]
        start += N - 1 - i
    return out


def complete_linkage(q: np.ndarray, threshold: float, min_size: int = 3) -> Clustering:
    Z = hierarchy.linkage(condensed(q), method="complete")
    labels = hierarchy.fcluster(Z, t=threshold, criterion="distance") - 1
    return Clustering(_renumber(labels, min_size), "complete", None, threshold, Z)


def _square(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[np.ix_(idx, idx)]``, by two takes (a few times faster on large boolean matrices)."""
    return a.take(idx, 0).take(idx, 1)


def _densest_by_peeling(adj: np.ndarray, alive: np.ndarray, eps: float = 0.05) -> np.ndarray:
    """Indices of the densest subgraph found by batched greedy peeling of the alive vertices."""
    members = np.flatnonzero(alive)
    best, best_density = members, -1.0
    sub = _square(adj, members)
    deg = sub.sum(1).astype(np.float64)
    keep = np.ones(len(members), bool)
    while keep.any():
        n = keep.sum()
        density = deg[keep].sum() / (2 * n)
        if density > best_density:
            best, best_density = members[keep], density
        cut = keep & (deg <= (1 + eps) * 2 * density)
        if not cut.any():
            cut = keep & (deg <= deg[keep].min())
        keep &= ~cut
        deg -= sub[:, cut].sum(1)
    return best


def _trim(
    adj: np.ndarray, measured: np.ndarray, members: np.ndarray, gamma: float, max_missing: int | None, min_links: int
) -> np.ndarray:
    """Remove the worst member until every member passes the rigidity test with at least ``gamma`` of the
    co-members it was measured with (and at least ``min_links`` of them), missing at most ``max_missing``."""
    sub = _square(adj, members)
    known = _square(measured, members)
    deg = sub.sum(1).astype(np.int64)
    seen = known.sum(1).astype(np.int64)
    keep = np.ones(len(members), bool)
    while keep.sum() > 1:
        missing = seen - deg
        slack = np.where(keep, deg - gamma * seen, np.inf)
        bad = keep & ((deg < min_links) | (slack < 0))
        if max_missing is not None:
            bad |= keep & (missing > max_missing)
        if not bad.any():
            break
        # the worst first; when many fail, a tenth of them at a time (the classic one-by-one is O(N^2))
        score = np.where(bad, slack - 1e6 * (deg < min_links), np.inf)
        worst = np.argsort(score)[: max(1, int(bad.sum()) // 10)]
        keep[worst] = False
        deg -= sub[:, worst].sum(1)
        seen -= known[:, worst].sum(1)
    return members[keep]


def quasi_cliques(
    q: np.ndarray,
    threshold: float,
    gamma: float,
    min_size: int = 3,
    max_missing: int | None = None,
    measured: np.ndarray | None = None,
) -> Clustering:
    """``measured`` (N, N) bool marks the pairs seen together often enough to be tested; an unmeasured pair is
    no evidence either way and does not count against gamma (default: every pair measured)."""
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    known = np.ones(q.shape, bool) if measured is None else measured.copy()
    np.fill_diagonal(known, False)
    adj = (q < threshold) & known
    alive = np.ones(len(q), bool)
    labels = np.full(len(q), -1)
    body = 0
    while alive.sum() >= min_size:
        core = _trim(adj, known, _densest_by_peeling(adj, alive), gamma, max_missing, min(min_size, 3))
        if len(core) < min_size:
            break
        labels[core] = body
        alive[core] = False
        body += 1
    return Clustering(_renumber(labels, min_size), "quasi-clique", gamma, threshold)


def sorted_order(labels: np.ndarray) -> np.ndarray:
    """Track order that groups bodies (unassigned last): for the dissimilarity matrix sorted by cluster."""
    key = np.where(labels < 0, labels.max() + 1, labels)
    return np.argsort(key, kind="stable")
