"""The ``klt`` backend's search for lost tracks (:mod:`services.tracker.klt`): predicting where a lost track is
from the neighbours that moved like it (:func:`predict`), and, where LK fails, aligning its larger reference patch
there (:class:`LostSearch`).

Lost tracks are re-identified (in each of the first ``search_all`` frames they are missed in, then in every
``search_every``-th): a lost track's position is predicted from its last position moved like its nearest live
neighbours, and LK searches from there, first against the reference frame (a clean view of the point), then, for
tracks lost in the last ``RECENT`` frames, against the frame they were last seen in; the result must pass the same
forward-backward and appearance checks. Where both fail (LK moves the patch unwarped, and a face that turned since
the reference frame no longer looks like it), the affine motion of a wider neighbourhood that moved like the track
places it and warps its larger reference patch, which is aligned there (``search_*``), and failing that, aligned
with its warp refined too (a face turns unevenly, and the neighbours' warp is a rough one); a track of the still
world is also looked for at its reference position. Re-identification matches patches, not ORB descriptors: on
these textures under rotation the descriptors tell the same point from others poorly, and the sub-pixel LK
refinement needs the patches anyway (the reference descriptors are still returned for the model).

Arrays are time-major like the tracker's: ``uv`` (T, N, 2) float32 pixels, ``vis`` (T, N) bool, frame ``ref`` the
reference frame; indices ``idx`` (L,) pick tracks, ``since`` (L,) the frames they were last seen in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.tracker import align
from services.tracker.klt_config import KltConfig
from shared.masked import row_median

COHERENT_PX = 3.0  # a neighbour predicts a lost track's motion if it had moved like the track, within this ...
COHERENT_SHARE = 0.3  # ... plus this share of the track's own motion (rotation spreads a body's motions)
SEARCH_ITERATIONS = 8  # Gauss-Newton steps (of at most a pixel) for a lost track's warped reference patch


def inside(pts: np.ndarray, shape: tuple[int, ...], patch: int) -> np.ndarray:
    """(N,) whether the ``patch``-wide patches around ``pts`` (N, 2) lie inside an image of ``shape``."""
    m = patch / 2 + 1
    return (pts[:, 0] >= m) & (pts[:, 1] >= m) & (pts[:, 0] < shape[1] - m) & (pts[:, 1] < shape[0] - m)


def neighbour_graph(queries: np.ndarray, count: int) -> np.ndarray:
    """(N, K) indices of each of ``queries`` (N, 2)' ``count`` nearest other queries (K = min(count, N - 1))."""
    k = min(count, len(queries) - 1)
    if k <= 0:
        return np.zeros((len(queries), 0), int)
    d = np.linalg.norm(queries[:, None] - queries[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1)[:, :k]


def due(missed: np.ndarray, stamp: int, config: KltConfig) -> np.ndarray:
    """Which lost tracks to search for now, from the frames (this one included) each has been missed in: all
    missed in at most ``search_all``, the others in every ``search_every``-th frame (``stamp``), staggered."""
    return (missed <= config.search_all) | ((np.arange(len(missed)) + stamp) % config.search_every == 0)


def coherent(
    idx: np.ndarray, since: np.ndarray, js: np.ndarray, uv: np.ndarray, vis: np.ndarray, ref: int
) -> np.ndarray:
    """(L, K): which neighbours ``js`` (L, K) of tracks ``idx`` (L,) were seen in the reference frame ``ref`` and
    in frames ``since`` (L,) and had moved like the track between the two, within ``COHERENT_PX`` plus
    ``COHERENT_SHARE`` of the track's own motion."""
    own = uv[since, idx] - uv[ref, idx]  # (L, 2)
    theirs = uv[since[:, None], js] - uv[ref, js]  # (L, K, 2)
    limit = COHERENT_PX + COHERENT_SHARE * np.linalg.norm(own, axis=-1, keepdims=True)
    alike = np.linalg.norm(theirs - own[:, None], axis=-1) <= limit
    return vis[since[:, None], js] & vis[ref, js] & alike


def affine_fits(X: np.ndarray, Y: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares affine maps from points ``X`` (L, K, 2) to ``Y`` (L, K, 2) over the pairs ``ok`` (L, K):
    (L, 3, 2) matrices M with ``Y = [X, 1] M``, and (L,) whether at least 3 pairs fixed one."""
    w = ok[..., None]
    Xh = np.where(w, np.concatenate([X, np.ones(X.shape[:2] + (1,))], axis=-1), 0.0)  # tracks are NaN where unseen
    Yw = np.where(w, Y, 0.0).astype(np.float64)
    M = np.linalg.solve(np.einsum("lki,lkj->lij", Xh, Xh) + 1e-6 * np.eye(3), np.einsum("lki,lkj->lij", Xh, Yw))
    return M, ok.sum(1) >= 3


def predict(
    frames: np.ndarray,
    idx: np.ndarray,
    since: np.ndarray,
    uv: np.ndarray,
    vis: np.ndarray,
    neighbours: np.ndarray,
    ref: int,
) -> np.ndarray:
    """Positions (L, 2) of tracks ``idx`` in ``frames`` (L,), from where they were in frames ``since`` (L,)
    moved by the median motion of their neighbours visible in both (no motion if none are). Only neighbours
    that had moved like the track from the reference frame ``ref`` up to ``since`` count: image neighbours
    on another body (a link passing over the floor) would drag the prediction along, and on a repetitive
    texture the search then finds a copy of the patch there."""
    js = neighbours[idx]  # (L, K)
    if js.shape[1] == 0:
        return uv[since, idx].copy()
    ok = coherent(idx, since, js, uv, vis, ref) & vis[frames[:, None], js]
    moved = np.moveaxis(uv[frames[:, None], js] - uv[since[:, None], js], 2, 1).reshape(-1, js.shape[1])
    shift = row_median(moved, np.repeat(ok, 2, axis=0)).reshape(-1, 2)  # per track and coordinate
    return uv[since, idx] + np.nan_to_num(shift)  # no shift without a usable neighbour


@dataclass(frozen=True)
class LostSearch:
    """What the search for lost tracks needs of the reference frame: each query's ``search_patch``-wide patch
    ``patches`` (N, S, S) float32 and its ``search_neighbours`` nearest other queries ``neighbours`` (N, K)."""

    config: KltConfig
    patches: np.ndarray
    neighbours: np.ndarray

    def inside(self, pts: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        return inside(pts, shape, self.config.patch)

    def find(
        self,
        img: np.ndarray,
        k: int,
        idx: np.ndarray,
        since: np.ndarray,
        still: np.ndarray,
        uv: np.ndarray,
        vis: np.ndarray,
        ref: int,
    ) -> np.ndarray:
        """Last resort for lost tracks ``idx``, last seen in frames ``since``, where LK from the reference frame
        and from the last frame fails. Each track's larger reference patch is aligned (:func:`align.anchor`)
        - where the affine motion of the wider neighbourhood that had moved like it puts it (from ``since`` to
          k), warped as that neighbourhood moved from the reference frame to k: a face turned since the
          reference frame is foreshortened, and LK moves the patch unwarped; failing that, there again with
          the warp refined as well (:func:`align.affine`, a stricter NCC): the neighbourhood's affine motion
          only roughly follows a face that turned unevenly;
        - failing that, for the tracks ``still`` (seen mostly at their reference position), there, unwarped:
          the cameras are stationary, and a point of the world hidden for a while is there again, even where
          its track had been dragged off by the occluder before it was cut. (Not for every track: a moving
          link's point looked for at its reference position finds look-alike texture there.)
        Marks the tracks found, and returns their indices."""
        moved = idx[:0]
        js = self.neighbours[idx]  # (L, K)
        if len(idx) and js.shape[1] >= 3:
            ok = coherent(idx, since, js, uv, vis, ref) & vis[k, js]
            M_move, fit_move = affine_fits(uv[since[:, None], js], uv[k, js], ok)
            M_warp, fit_warp = affine_fits(uv[ref, js], uv[k, js], ok)
            A = np.swapaxes(M_warp[:, :2], 1, 2)  # (L, 2, 2): p' = A p + t
            start = np.einsum("li,lij->lj", uv[since, idx], M_move[:, :2]) + M_move[:, 2]
            usable = fit_move & fit_warp & (np.linalg.det(A) > 0.1) & self.inside(start, img.shape)
            moved = self._align(img, k, idx[usable], start[usable], A[usable], uv, vis)
            again = usable & ~vis[k, idx]
            warped = self._align(img, k, idx[again], start[again], A[again], uv, vis, warp=True)
            moved = np.concatenate([moved, warped])
        rest = idx[still & ~vis[k, idx]]
        eye = np.broadcast_to(np.eye(2), (len(rest), 2, 2))
        return np.concatenate([moved, self._align(img, k, rest, uv[ref, rest], eye, uv, vis)])

    def _align(
        self,
        img: np.ndarray,
        k: int,
        idx: np.ndarray,
        start: np.ndarray,
        A: np.ndarray,
        uv: np.ndarray,
        vis: np.ndarray,
        warp: bool = False,
    ) -> np.ndarray:
        """Align the search patches of lost tracks ``idx``, warped by ``A`` (L, 2, 2), from ``start`` (L, 2) in
        frame k; mark those found (NCC >= ``search_ncc``, moved < ``search_shift``) and return their indices.
        With ``warp``, the warps are refined too (:func:`align.affine`), and a track is found at NCC >=
        ``search_warped_ncc`` where its refined warp's area is within ``search_warped_area`` of ``A``'s."""
        c = self.config
        start, A = start.astype(np.float64), np.ascontiguousarray(A, np.float64)
        patches = self.patches[idx]
        if warp:
            pos, W, score = align.affine(img, start, A, patches, SEARCH_ITERATIONS)
            area = np.abs(np.log(np.abs(np.linalg.det(W)) / np.linalg.det(A)))
            found = (score >= c.search_warped_ncc) & (area < np.log(c.search_warped_area))
        else:
            pos, score = align.anchor(img, start, A, patches, SEARCH_ITERATIONS)
            found = score >= c.search_ncc
        found &= (np.linalg.norm(pos - start, axis=1) < c.search_shift) & self.inside(pos, img.shape)
        idx = idx[found]
        uv[k, idx], vis[k, idx] = pos[found], True
        return idx
