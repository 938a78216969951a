"""Following a reference frame's points through image sets that come with gaps (the gateway's: each image is all
a client sends), with the ``klt`` backend's building blocks (:class:`~services.tracker.klt.KltTracker`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.tracker import align
from services.tracker.klt import KltTracker
from services.tracker.queries import gray
from services.tracker.search import due


@dataclass(frozen=True)
class Reference:
    """A reference frame prepared for :meth:`Relocator.relocate`."""

    gray: np.ndarray  # (H, W) uint8
    queries: np.ndarray  # (N, 2) float32 pixels
    patches: np.ndarray  # (N, P, P) float32, around the queries
    neighbours: np.ndarray  # (N, K) nearest other queries


@dataclass(frozen=True)
class Sighting:
    """Where :meth:`Relocator.relocate` found a reference's points in one image: the start of the next."""

    gray: np.ndarray  # (H, W) uint8, the image
    uv: np.ndarray  # (N, 2) float32 pixels
    visible: np.ndarray  # (N,) bool
    missed: np.ndarray  # (N,) int, the images in a row (this one included) each point was not found in
    count: int  # images relocated in since the first (0)
    recent: np.ndarray  # (N, P, P) float32, each point's patch when its reference check last passed


@dataclass(frozen=True)
class Relocator:
    """Finds a :class:`Reference`'s points in new images with ``tracker``'s settings and checks."""

    tracker: KltTracker

    def reference(self, image: np.ndarray, queries: np.ndarray) -> Reference:
        """Prepare the reference frame ``image`` (H, W, 3) uint8 and its points ``queries`` (N, 2) for
        :meth:`relocate`: what depends on them alone is computed once, not per new image."""
        g = gray(image)
        queries = np.asarray(queries, np.float32).reshape(-1, 2)
        return Reference(
            g, queries, align.patches(g, queries, self.tracker.config.patch), self.tracker.neighbour_graph(queries)
        )

    def relocate(self, ref: Reference, image: np.ndarray, guess: np.ndarray, last: Sighting | None = None) -> Sighting:
        """Find the reference points in a new ``image`` (H, W, 3) uint8 RGB, or (H, W) grey. Points seen in the
        ``last`` image of the same camera are followed from there (a small motion, checked by their patches
        alone: the backward LK would double the cost, and the reference check below catches what it would); the
        others are searched for from the reference frame, starting at ``guess`` (N, 2) (where a model predicts
        them), with the forward-backward and patch checks (a point missed in more than ``search_all`` images in a
        row, in every ``search_every``-th image only, as in :meth:`KltTracker.track`). Then all found points are checked
        against (and refined on) the reference patch warped by their neighbours' motion, with the second chance
        against their recent look, as in :meth:`KltTracker.track`."""
        g = image if image.ndim == 2 else gray(image)
        n = len(ref.queries)
        frames = [ref.gray, g] if last is None else [ref.gray, g, last.gray]
        uv = np.full((2, n, 2), np.nan, np.float32)
        vis = np.zeros((2, n), bool)
        uv[0], vis[0] = ref.queries, True
        count = 0 if last is None else last.count + 1
        missed = np.zeros(n, int) if last is None else last.missed
        recent = ref.patches.copy() if last is None else last.recent.copy()
        if last is not None:
            live = np.flatnonzero(last.visible)
            idx, pts = self.tracker.step(frames, 2, 1, live, last.uv[live], back=False)
            uv[1, idx], vis[1, idx] = pts, True
        lost = np.flatnonzero(~vis[1] & due(missed + 1, count, self.tracker.config))
        init = np.asarray(guess, np.float32).reshape(-1, 2)[lost]
        idx, pts = self.tracker.step(frames, 0, 1, lost, ref.queries[lost], init=init)
        uv[1, idx], vis[1, idx] = pts, True
        self.tracker.verify(g, 1, np.flatnonzero(vis[1]), uv, vis, 0, ref.patches, ref.neighbours, recent)
        return Sighting(g, uv[1], vis[1], np.where(vis[1], 0, missed + 1), count, recent)
