"""Following a reference frame's points through image sets that come with gaps (the gateway's: each image is all
a client sends), with the ``klt`` backend's building blocks (:class:`~services.tracker.klt.KltTracker`)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.tracker import align
from services.tracker.klt import KltTracker
from services.tracker.queries import gray
from services.tracker.search import due

RECOVER_RADIUS_PX = 32  # how far from where a model puts a lost point it is searched for (a first estimate's error)
RECOVER_NCC = 0.75  # the NCC a warped reference patch must reach there ...
RECOVER_MARGIN = 0.1  # ... and by how much it must beat its best look-alike in the window
MATCH_SMOOTH_PX = 0.7  # Gaussian sigma both images are smoothed with before warped patches are matched


@dataclass(frozen=True)
class Reference:
    """A reference frame prepared for :meth:`Relocator.relocate`."""

    gray: np.ndarray  # (H, W) uint8
    smooth: np.ndarray  # (H, W) uint8, ``gray`` as :func:`match_warped` takes it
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
            g,
            for_matching(g),
            queries,
            align.patches(g, queries, self.tracker.config.patch),
            self.tracker.neighbour_graph(queries),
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

    def recover(
        self, ref: Reference, seen: Sighting, guess: np.ndarray, warps: np.ndarray, which: np.ndarray
    ) -> Sighting:
        """Search once more, in the image ``seen`` was found in, for the points ``which`` (N,) bool among those
        it lost, where a model now puts them (``guess`` (N, 2)) and as it predicts the image around each moved
        (``warps`` (N, 2, 2)): each point's reference patch, so warped, is matched within ``RECOVER_RADIUS_PX``
        of its guess (:func:`match_warped`), then checked and refined as every found point is. A second look
        after a large motion: the first search started far from where the points went, LK moves a patch unwarped
        (a turned face no longer looks like it), and a point's neighbours, lost with it, could not tell how it
        turned."""
        lost = np.flatnonzero(which & ~seen.visible)
        if len(lost) == 0:
            return seen
        c = self.tracker.config
        uv = np.stack([ref.queries, seen.uv]).astype(np.float32)
        vis = np.stack([np.ones(len(ref.queries), bool), seen.visible])
        pos, ok = match_warped(
            ref.smooth, ref.queries[lost], for_matching(seen.gray), guess[lost], warps[lost], c.search_patch
        )
        idx = lost[ok]
        uv[1, idx], vis[1, idx] = pos[ok], True
        recent = seen.recent.copy()
        self.tracker.verify(seen.gray, 1, idx, uv, vis, 0, ref.patches, ref.neighbours, recent, warps[idx])
        return Sighting(seen.gray, uv[1], vis[1], np.where(vis[1], 0, seen.missed), seen.count, recent)


def for_matching(gray: np.ndarray) -> np.ndarray:
    """A grey image (H, W) uint8 smoothed as :func:`match_warped` takes it: a texture finer than the warp's
    resampling (dots a pixel or two across) matches its own warped copy poorly otherwise (at 320x240, the
    arm's patches at the true joint value reach the NCC asked in about a quarter of the keypoints unsmoothed,
    in over half smoothed; ``tests/unit/api/test_images.py`` tells the difference)."""
    return cv2.GaussianBlur(gray, (0, 0), MATCH_SMOOTH_PX)


def match_warped(
    reference: np.ndarray,
    queries: np.ndarray,
    image: np.ndarray,
    guess: np.ndarray,
    warps: np.ndarray,
    patch: int,
    radius: int = RECOVER_RADIUS_PX,
) -> tuple[np.ndarray, np.ndarray]:
    """Where each of the ``reference`` image's points ``queries`` (L, 2) is in ``image`` (both as
    :func:`for_matching` gives them): its ``patch``-wide
    patch, warped by ``warps`` (L, 2, 2), matched (NCC) at every pixel within ``radius`` of its
    ``guess`` (L, 2). Returns the best positions (L, 2) and whether each is a match (L,): NCC at least
    ``RECOVER_NCC`` and ``RECOVER_MARGIN`` above the best elsewhere in the window, farther than a patch's
    half-width from it (a repeating texture has look-alikes within reach)."""
    r, half = radius, patch // 2
    pos = np.asarray(guess, np.float32).reshape(-1, 2).copy()
    ok = np.zeros(len(pos), bool)
    templates, usable = warped_patches(reference, queries, warps, patch)
    H, W = image.shape
    for i in np.flatnonzero(usable & np.isfinite(pos).all(1)):
        gx, gy = np.rint(pos[i]).astype(int)
        x0, y0 = max(gx - r - half, 0), max(gy - r - half, 0)
        x1, y1 = min(gx + r + half + 1, W), min(gy + r + half + 1, H)
        if x1 - x0 < patch + 2 or y1 - y0 < patch + 2:
            continue
        score = cv2.matchTemplate(image[y0:y1, x0:x1], templates[i], cv2.TM_CCOEFF_NORMED)
        _, best, _, (bx, by) = cv2.minMaxLoc(score)
        score[max(by - half, 0) : by + half + 1, max(bx - half, 0) : bx + half + 1] = -1.0
        ok[i] = best >= RECOVER_NCC and best - cv2.minMaxLoc(score)[1] >= RECOVER_MARGIN
        pos[i] = (x0 + bx + half, y0 + by + half)
    return pos, ok


def warped_patches(
    reference: np.ndarray, queries: np.ndarray, warps: np.ndarray, patch: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``patch``-wide patches (L, patch, patch) uint8 of the ``reference`` image around ``queries`` (L, 2),
    as they look after the local image motions ``warps`` (L, 2, 2) (sampled at ``q + inv(A) u`` for offsets
    ``u``), and which are usable (L,): the warp invertible and the patch textured."""
    L, half = len(queries), patch // 2
    usable = np.abs(np.linalg.det(warps)) > 1e-3
    A_inv = np.linalg.inv(np.where(usable[:, None, None], warps, np.eye(2)))
    u = np.stack(np.meshgrid(np.arange(patch) - half, np.arange(patch) - half), -1).reshape(-1, 2)  # (P*P, 2) x, y
    at = (np.asarray(queries, np.float64)[:, None] + np.einsum("lij,pj->lpi", A_inv, u)).astype(np.float32)
    flat = cv2.remap(reference, at[..., 0], at[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    templates = flat.reshape(L, patch, patch)
    return templates, usable & (templates.reshape(L, -1).std(1) >= 1.0)
