"""The default tracker backend ``klt``: pyramidal Lucas-Kanade with checks, no weights needed.

Forward pass, frame by frame away from the reference frame. A live track is followed from the previous frame
and kept only when
- the forward-backward check passes (tracked back, it lands within ``fb_max`` px of where it started), and
- its appearance still matches: the zero-mean NCC of its patch against the patch it had in the previous frame is
  at least ``ncc_min`` (an occluder sliding over a point, or the background showing through at a silhouette,
  changes the patch abruptly and cuts the track).
Then every track is checked against the reference frame: its reference patch, warped by the local affine motion
of its neighbours, is aligned to the frame (Gauss-Newton on the translation, :mod:`align`); a close match (NCC
>= ``anchor_ncc``) re-anchors the track there, which removes the drift that frame-to-frame tracking accumulates,
and a poor one (below ``reference_ncc_min``) cuts it, unless its patch still matches the one it had in the last
frame the reference check passed (NCC >= ``recent_ncc``): a link turning away from the cameras changes its
points' look gradually, beyond what the affine warp of the reference patch follows.

Lost tracks are re-identified (in each of the first ``search_all`` frames they are missed in, then in every
``search_every``-th): a lost track's position is predicted from its last position moved like its nearest live
neighbours, and LK searches from there, first against the reference frame (a clean view of the point), then, for
tracks lost in the last ``RECENT`` frames, against the frame they were last seen in; the result must pass the same
forward-backward and appearance checks. Where both fail (LK moves the patch unwarped, and a face that turned since
the reference frame no longer looks like it), the affine motion of a wider neighbourhood that moved like the track
places it and warps its larger reference patch, which is aligned there (``search_*``), and failing that, aligned
with its warp refined too (a face turns unevenly, and the neighbours' warp is a rough one); a track of the still
world is also looked for at its reference position. (ORB descriptors were measured to separate the same point from
other points poorly on these textures under rotation, so re-identification matches patches, which the sub-pixel LK
refinement needs anyway; the reference descriptors are still returned for the model.)

Backward pass, once the whole sequence is there: every visible segment is extended into the neighbouring
frames where the track is not visible, right to left and then left to right, with the same checks. Finally
hidden frames get a position guess (the nearest visible position moved like the neighbours), visibility False.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.tracker import align
from services.tracker.interface import TrackerError, Tracks2D, check_frames
from services.tracker.queries import describe, gray
from shared.masked import row_median

RECENT = 5  # frames: lost tracks are also re-identified against the frame they were last seen in, this recently
COHERENT_PX = 3.0  # a neighbour predicts a lost track's motion if it had moved like the track, within this ...
COHERENT_SHARE = 0.3  # ... plus this share of the track's own motion (rotation spreads a body's motions)
SEARCH_ITERATIONS = 8  # Gauss-Newton steps (of at most a pixel) for a lost track's warped reference patch
STILL_PX = 1.0  # a track seen within this of its reference position in most of its frames is of the still world


@dataclass(frozen=True)
class KltConfig:
    win: int = 15
    levels: int = 2  # pyramid levels: motions up to about 30 px a frame (a third took still points a tile over)
    fb_max: float = 0.8  # px, forward-backward disagreement
    patch: int = 7  # px, side of the NCC patch (11 tracks the gantry's streaked beam better, the arm worse)
    ncc_min: float = 0.6  # against the patch in the previous frame
    anchor_ncc: float = 0.7  # against the warped reference patch, to re-anchor a track on the reference frame
    anchor_shift: float = 2.0  # px, the most an anchor refinement may move a track
    anchor_iterations: int = 4
    reference_ncc_min: float = 0.45  # below this against the warped reference patch a track is cut, ...
    recent_ncc: float = 0.85  # ... unless its patch matches this closely the one it had when that check last passed
    reid_shift: float = 10.0  # px, the farthest a re-identified track may land from its prediction (not a tile on)
    neighbours: int = 8
    search_neighbours: int = 32  # the wider neighbourhood whose affine motion places and warps a lost track, ...
    search_patch: int = 11  # px, ... the side of its reference patch aligned there (a 7 px one matched elsewhere), ...
    search_ncc: float = 0.75  # ... the NCC that patch must reach, ...
    search_shift: float = 3.0  # px, ... and the most the alignment may move it
    search_warped_ncc: float = 0.85  # ... or, failing that, once its warp is refined too, this NCC, ...
    search_warped_area: float = 1.5  # ... with an area within this factor of the neighbourhood's warp
    backward: bool = True
    # A lost track is searched for in each of the first ``search_all`` frames it is missed in, then in every
    # ``search_every``-th (staggered over the tracks). In a video the gap filling recovers the frames between,
    # and the depth-aided completion what no search finds: searching more often cost CPU time and gained nothing
    # (bench.tracker, 8 and 3 against 2 and 6: OA 95.29 both, off by > 4 px 1.90% against 1.72%).
    search_all: int = 2
    search_every: int = 6


# For images that come with gaps (the gateway's, as clients send them): a point may move far between two, so one
# pyramid level more and a wider search, and a larger patch to tell it from others when it is searched for from
# the reference frame alone. With the video settings, 12 held-out image sets over a whole shoulder sweep (the
# compose test) lost the upper arm in 2 and were 10 deg off in another.
# Each image there is all a client sends, with no gap filling or completion behind it, so lost points are
# searched for more often.
SPARSE = KltConfig(levels=3, patch=11, reid_shift=25.0, search_all=8, search_every=3)


def _ncc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Zero-mean normalised cross-correlation of patch stacks (N, P, P) -> (N,)."""
    a = a - a.mean(axis=(1, 2), keepdims=True)
    b = b - b.mean(axis=(1, 2), keepdims=True)
    num = (a * b).sum(axis=(1, 2))
    den = np.sqrt((a * a).sum(axis=(1, 2)) * (b * b).sum(axis=(1, 2))) + 1e-6
    return num / den


def _due(missed: np.ndarray, stamp: int, config: KltConfig) -> np.ndarray:
    """Which lost tracks to search for now, from the frames (this one included) each has been missed in: all
    missed in at most ``search_all``, the others in every ``search_every``-th frame (``stamp``), staggered."""
    return (missed <= config.search_all) | ((np.arange(len(missed)) + stamp) % config.search_every == 0)


def _coherent(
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


def _affine_fits(X: np.ndarray, Y: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares affine maps from points ``X`` (L, K, 2) to ``Y`` (L, K, 2) over the pairs ``ok`` (L, K):
    (L, 3, 2) matrices M with ``Y = [X, 1] M``, and (L,) whether at least 3 pairs fixed one."""
    w = ok[..., None]
    Xh = np.where(w, np.concatenate([X, np.ones(X.shape[:2] + (1,))], axis=-1), 0.0)  # tracks are NaN where unseen
    Yw = np.where(w, Y, 0.0).astype(np.float64)
    M = np.linalg.solve(np.einsum("lki,lkj->lij", Xh, Xh) + 1e-6 * np.eye(3), np.einsum("lki,lkj->lij", Xh, Yw))
    return M, ok.sum(1) >= 3


@dataclass(frozen=True)
class _Search:
    """What :meth:`KltTracker._search` needs of the reference frame: the larger patches and wider neighbours."""

    patches: np.ndarray  # (N, S, S) float32, ``search_patch`` wide, around the queries
    neighbours: np.ndarray  # (N, K) the ``search_neighbours`` nearest other queries


@dataclass(frozen=True)
class Reference:
    """A reference frame prepared for :meth:`KltTracker.relocate`."""

    gray: np.ndarray  # (H, W) uint8
    queries: np.ndarray  # (N, 2) float32 pixels
    patches: np.ndarray  # (N, P, P) float32, around the queries
    neighbours: np.ndarray  # (N, K) nearest other queries


@dataclass(frozen=True)
class Sighting:
    """Where :meth:`KltTracker.relocate` found a reference's points in one image: the start of the next."""

    gray: np.ndarray  # (H, W) uint8, the image
    uv: np.ndarray  # (N, 2) float32 pixels
    visible: np.ndarray  # (N,) bool
    missed: np.ndarray  # (N,) int, the images in a row (this one included) each point was not found in
    count: int  # images relocated in since the first (0)
    recent: np.ndarray  # (N, P, P) float32, each point's patch when its reference check last passed


class KltTracker:
    """See the module docstring."""

    def __init__(self, config: KltConfig | None = None) -> None:
        self.config = c = config or KltConfig()
        self._lk = {
            "winSize": (c.win, c.win),
            "maxLevel": c.levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        }

    def track(self, frames: np.ndarray, queries: np.ndarray, ref_frame: int = 0) -> Tracks2D:
        frames = check_frames(frames)
        queries = np.asarray(queries, np.float32).reshape(-1, 2)
        T, H, W = frames.shape[:3]
        if not 0 <= ref_frame < T:
            raise TrackerError(f"reference frame {ref_frame} outside the {T} frames")
        if len(queries) == 0:
            raise TrackerError("no query points to track")
        grays = [gray(f) for f in frames]
        n = len(queries)
        uv = np.full((T, n, 2), np.nan, np.float32)
        vis = np.zeros((T, n), bool)
        uv[ref_frame] = queries
        vis[ref_frame] = self._inside(queries, (H, W))
        reference = align.patches(grays[ref_frame], queries, self.config.patch)  # float32 (N, P, P)
        neighbours = self._neighbour_graph(queries)
        search = _Search(
            align.patches(grays[ref_frame], queries, self.config.search_patch),
            self._neighbour_graph(queries, self.config.search_neighbours),
        )
        for order in (range(ref_frame + 1, T), range(ref_frame - 1, -1, -1)):
            self._sweep(grays, ref_frame, list(order), uv, vis, reference, neighbours, reference.copy(), search)
        if self.config.backward:
            self._fill_gaps(grays, ref_frame, uv, vis, reference, neighbours, reference.copy())
        self._guess_hidden(uv, vis, neighbours, ref_frame)
        return Tracks2D(uv=uv, visible=vis, descriptors=describe(grays[ref_frame], queries))

    def reference(self, image: np.ndarray, queries: np.ndarray) -> Reference:
        """Prepare the reference frame ``image`` (H, W, 3) uint8 and its points ``queries`` (N, 2) for
        :meth:`relocate`: what depends on them alone is computed once, not per new image."""
        g = gray(image)
        queries = np.asarray(queries, np.float32).reshape(-1, 2)
        return Reference(g, queries, align.patches(g, queries, self.config.patch), self._neighbour_graph(queries))

    def relocate(self, ref: Reference, image: np.ndarray, guess: np.ndarray, last: Sighting | None = None) -> Sighting:
        """Find the reference points in a new ``image`` (H, W, 3) uint8 RGB, or (H, W) grey. Points seen in the
        ``last`` image of the same camera are followed from there (a small motion, checked by their patches
        alone: the backward LK would double the cost, and the reference check below catches what it would); the
        others are searched for from the reference frame, starting at ``guess`` (N, 2) (where a model predicts
        them), with the forward-backward and patch checks (a point missed in more than ``search_all`` images in a
        row, in every ``search_every``-th image only, as in :meth:`track`). Then all found points are checked
        against (and refined on) the reference patch warped by their neighbours' motion, with the second chance
        against their recent look, as in :meth:`track`."""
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
            idx, pts = self._step(frames, 2, 1, live, last.uv[live], back=False)
            uv[1, idx], vis[1, idx] = pts, True
        lost = np.flatnonzero(~vis[1] & _due(missed + 1, count, self.config))
        init = np.asarray(guess, np.float32).reshape(-1, 2)[lost]
        idx, pts = self._step(frames, 0, 1, lost, ref.queries[lost], init=init)
        uv[1, idx], vis[1, idx] = pts, True
        self._verify(g, 1, np.flatnonzero(vis[1]), uv, vis, 0, ref.patches, ref.neighbours, recent)
        return Sighting(g, uv[1], vis[1], np.where(vis[1], 0, missed + 1), count, recent)

    # -- building blocks --------------------------------------------------------------------------------
    def _inside(self, pts: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        m = self.config.patch / 2 + 1
        return (pts[:, 0] >= m) & (pts[:, 1] >= m) & (pts[:, 0] < shape[1] - m) & (pts[:, 1] < shape[0] - m)

    def _neighbour_graph(self, queries: np.ndarray, count: int | None = None) -> np.ndarray:
        """(N, K) indices of each query's ``count`` (default ``neighbours``) nearest other queries in the
        reference frame."""
        k = min(count or self.config.neighbours, len(queries) - 1)
        if k <= 0:
            return np.zeros((len(queries), 0), int)
        d = np.linalg.norm(queries[:, None] - queries[None], axis=2)
        np.fill_diagonal(d, np.inf)
        return np.argsort(d, axis=1)[:, :k]

    def _follow(
        self, src: np.ndarray, dst: np.ndarray, p0: np.ndarray, init: np.ndarray | None = None, back: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """LK from image ``src`` to ``dst`` with the forward-backward check (unless not ``back``): positions
        (N, 2), ok (N,). Runs on the crop of both images around the points (:meth:`_crop`) where it is small."""
        if len(p0) == 0:
            return p0.copy(), np.zeros(0, bool)
        shape = src.shape
        at = np.zeros(2, np.float32)  # the crop's corner
        box = self._crop(shape, p0 if init is None else np.concatenate([p0, init]))
        if box is not None:
            x0, y0, x1, y1 = box
            src, dst, at = src[y0:y1, x0:x1], dst[y0:y1, x0:x1], np.array([x0, y0], np.float32)
        p0r = (p0 - at).astype(np.float32).reshape(-1, 1, 2)
        if init is None:
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0r, None, **self._lk)  # type: ignore[call-overload]
        else:
            guess = (init - at).astype(np.float32).reshape(-1, 1, 2)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0r, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk)  # type: ignore[call-overload]
        ok = (st1.ravel() == 1) & self._inside(p1.reshape(-1, 2), src.shape)
        if back:
            p0b, st2, _ = cv2.calcOpticalFlowPyrLK(
                dst, src, p1, p0r.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk
            )  # type: ignore[call-overload]
            fb = np.linalg.norm(p0b.reshape(-1, 2) - p0r.reshape(-1, 2), axis=1)
            ok &= (st2.ravel() == 1) & (fb < self.config.fb_max)
        p1 = p1.reshape(-1, 2) + at
        return p1, ok & self._inside(p1, shape)

    def _crop(self, shape: tuple[int, ...], pts: np.ndarray) -> tuple[int, int, int, int] | None:
        """The box (x0, y0, x1, y1) around ``pts`` (N, 2) that LK needs of the images (its window and the
        pyramid's filters at the coarsest level, around the points and as far as LK can take them: about that
        window), when it is less than half the image, else None. Each LK call builds both images' pyramids,
        which costs more than following a few points. Its corner is on the coarsest level's grid, so that the
        crop's pyramid samples the image's."""
        H, W = shape[:2]
        step = 2**self.config.levels
        margin = 2 * (self.config.win // 2 + 4) * step  # the window there, at the start and as far as LK goes
        lo = np.floor((pts.min(0) - margin) / step) * step
        hi = np.ceil(pts.max(0) + margin)
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]), W), min(int(hi[1]), H)
        return (x0, y0, x1, y1) if (x1 - x0) * (y1 - y0) < 0.5 * W * H else None

    def _step(
        self,
        frames: list[np.ndarray],
        a: int,
        b: int,
        idx: np.ndarray,
        p0: np.ndarray,
        init: np.ndarray | None = None,
        back: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Follow tracks ``idx`` from ``p0`` in frame ``a`` to frame ``b`` with both checks (the forward-backward
        one unless not ``back``); the accepted indices and their positions."""
        p1, ok = self._follow(frames[a], frames[b], p0, init, back)
        if init is not None:
            ok &= np.linalg.norm(p1 - init, axis=1) < self.config.reid_shift
        if not ok.any():
            return idx[:0], p1[:0]
        idx, p0, p1 = idx[ok], p0[ok], p1[ok]
        good = align.ncc(frames[a], p0, frames[b], p1, self.config.patch) >= self.config.ncc_min
        return idx[good], p1[good]

    def _local_affine(
        self, k: int, idx: np.ndarray, uv: np.ndarray, vis: np.ndarray, ref: int, neighbours: np.ndarray
    ) -> np.ndarray:
        """(L, 2, 2) image-motion Jacobians from the reference frame to frame k around tracks ``idx``, from the
        neighbours visible in frame k (:func:`align.local_warps`)."""
        js = neighbours[idx]
        x, y = uv[ref, js] - uv[ref, idx][:, None], uv[k, js] - uv[k, idx][:, None]
        return align.local_warps(x, y, vis[k, js]).astype(np.float32)

    def _anchor(
        self, img: np.ndarray, uv: np.ndarray, A: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Align each track's reference patch, warped by its local affine motion ``A``, to the current frame
        (:func:`align.anchor`). Returns refined positions (L, 2), kept only where the aligned patches match
        and the refinement moved the track little, and the NCC of the aligned patches (L,): the appearance check
        against the reference frame."""
        c = self.config
        pos, score = align.anchor(img, uv, A.astype(np.float64), reference, c.anchor_iterations)
        moved = np.linalg.norm(pos - uv, axis=1)
        ok = (score >= c.anchor_ncc) & (moved < c.anchor_shift)
        return np.where(ok[:, None], pos, uv).astype(np.float32), score

    # -- the passes -------------------------------------------------------------------------------------
    def _sweep(
        self,
        grays: list[np.ndarray],
        ref: int,
        order: list[int],
        uv: np.ndarray,
        vis: np.ndarray,
        reference: np.ndarray,
        neighbours: np.ndarray,
        recent: np.ndarray,
        search: _Search,
    ) -> None:
        """Track from ``ref`` along ``order``, re-identifying lost tracks."""
        last_seen = np.where(vis[ref], ref, -1)
        at_ref = np.zeros(vis.shape[1], int)  # frames each track was seen in within STILL_PX of its reference position
        seen = np.zeros(vis.shape[1], int)  # frames each track was seen in
        prev = ref
        for k in order:
            live = np.flatnonzero(vis[prev])
            idx, pts = self._step(grays, prev, k, live, uv[prev, live])
            if len(idx):
                uv[k, idx], vis[k, idx] = pts, True
                self._verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
            lost = np.flatnonzero(~vis[k] & (last_seen >= 0) & _due(np.abs(k - last_seen), k, self.config))
            if len(lost):
                pred = self._predict(np.full(len(lost), k), lost, last_seen[lost], uv, vis, neighbours, ref)
                # first against the reference frame (a clean view of the point), then against the frame it was
                # last seen in (closer in appearance when the body has turned since the reference frame)
                idx, pts = self._step(grays, ref, k, lost, uv[ref, lost], init=pred)
                uv[k, idx], vis[k, idx] = pts, True
                self._verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
                still = (
                    ~vis[k, lost] & (last_seen[lost] >= k - RECENT)
                    if k > ref
                    else ~vis[k, lost] & (last_seen[lost] <= k + RECENT)
                )
                for src in np.unique(last_seen[lost[still]]):
                    sel = still & (last_seen[lost] == src)
                    idx, pts = self._step(grays, int(src), k, lost[sel], uv[src, lost[sel]], init=pred[sel])
                    uv[k, idx], vis[k, idx] = pts, True
                    self._verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
                rest = lost[~vis[k, lost]]
                idx = self._search(
                    grays[k], k, rest, last_seen[rest], 2 * at_ref[rest] > seen[rest], uv, vis, ref, search
                )
                self._verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
            last_seen[vis[k]] = k
            seen += vis[k]
            at_ref += vis[k] & (np.linalg.norm(uv[k] - uv[ref], axis=1) < STILL_PX)
            prev = k

    def _verify(
        self,
        img: np.ndarray,
        k: int,
        idx: np.ndarray,
        uv: np.ndarray,
        vis: np.ndarray,
        ref: int,
        reference: np.ndarray,
        neighbours: np.ndarray,
        recent: np.ndarray | None = None,
    ) -> None:
        """Appearance check against the reference frame and drift removal for tracks ``idx`` in frame k. With
        ``recent`` (N, P, P), each track's patch in the last frame its reference check passed (updated here), a
        track that fails the reference check but still looks as it did then (NCC >= ``recent_ncc``) stays."""
        if len(idx) == 0:
            return
        A = self._local_affine(k, idx, uv, vis, ref, neighbours)
        uv[k, idx], score = self._anchor(img, uv[k, idx], A, reference[idx])
        passed = score >= self.config.reference_ncc_min
        if recent is not None:
            here = align.patches(img, uv[k, idx], self.config.patch)
            failed = np.flatnonzero(~passed)
            recent[idx[passed]] = here[passed]
            passed[failed[_ncc(recent[idx[failed]], here[failed]) >= self.config.recent_ncc]] = True
        vis[k, idx[~passed]] = False

    def _search(
        self,
        img: np.ndarray,
        k: int,
        idx: np.ndarray,
        since: np.ndarray,
        still: np.ndarray,
        uv: np.ndarray,
        vis: np.ndarray,
        ref: int,
        search: _Search,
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
          its track had been dragged off by the occluder before it was cut. (Tried for every track, this found
          points of moving links at their reference positions on look-alike texture; a model learned from
          such tracks had keypoints the gateway found a metre off.)
        Marks the tracks found, and returns their indices."""
        moved = idx[:0]
        js = search.neighbours[idx]  # (L, K)
        if len(idx) and js.shape[1] >= 3:
            ok = _coherent(idx, since, js, uv, vis, ref) & vis[k, js]
            M_move, fit_move = _affine_fits(uv[since[:, None], js], uv[k, js], ok)
            M_warp, fit_warp = _affine_fits(uv[ref, js], uv[k, js], ok)
            A = np.swapaxes(M_warp[:, :2], 1, 2)  # (L, 2, 2): p' = A p + t
            start = np.einsum("li,lij->lj", uv[since, idx], M_move[:, :2]) + M_move[:, 2]
            usable = fit_move & fit_warp & (np.linalg.det(A) > 0.1) & self._inside(start, img.shape)
            moved = self._align_lost(img, k, idx[usable], start[usable], A[usable], uv, vis, search)
            again = usable & ~vis[k, idx]
            warped = self._align_lost(img, k, idx[again], start[again], A[again], uv, vis, search, warp=True)
            moved = np.concatenate([moved, warped])
        rest = idx[still & ~vis[k, idx]]
        eye = np.broadcast_to(np.eye(2), (len(rest), 2, 2))
        return np.concatenate([moved, self._align_lost(img, k, rest, uv[ref, rest], eye, uv, vis, search)])

    def _align_lost(
        self,
        img: np.ndarray,
        k: int,
        idx: np.ndarray,
        start: np.ndarray,
        A: np.ndarray,
        uv: np.ndarray,
        vis: np.ndarray,
        search: _Search,
        warp: bool = False,
    ) -> np.ndarray:
        """Align the search patches of lost tracks ``idx``, warped by ``A`` (L, 2, 2), from ``start`` (L, 2) in
        frame k; mark those found (NCC >= ``search_ncc``, moved < ``search_shift``) and return their indices.
        With ``warp``, the warps are refined too (:func:`align.affine`), and a track is found at NCC >=
        ``search_warped_ncc`` where its refined warp's area is within ``search_warped_area`` of ``A``'s."""
        c = self.config
        start, A = start.astype(np.float64), np.ascontiguousarray(A, np.float64)
        patches = search.patches[idx]
        if warp:
            pos, W, score = align.affine(img, start, A, patches, SEARCH_ITERATIONS)
            area = np.abs(np.log(np.abs(np.linalg.det(W)) / np.linalg.det(A)))
            found = (score >= c.search_warped_ncc) & (area < np.log(c.search_warped_area))
        else:
            pos, score = align.anchor(img, start, A, patches, SEARCH_ITERATIONS)
            found = score >= c.search_ncc
        found &= (np.linalg.norm(pos - start, axis=1) < c.search_shift) & self._inside(pos, img.shape)
        idx = idx[found]
        uv[k, idx], vis[k, idx] = pos[found], True
        return idx

    def _predict(
        self,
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
        ok = _coherent(idx, since, js, uv, vis, ref) & vis[frames[:, None], js]
        moved = np.moveaxis(uv[frames[:, None], js] - uv[since[:, None], js], 2, 1).reshape(-1, js.shape[1])
        shift = row_median(moved, np.repeat(ok, 2, axis=0)).reshape(-1, 2)  # per track and coordinate
        return uv[since, idx] + np.nan_to_num(shift)  # no shift without a usable neighbour

    def _fill_gaps(
        self,
        grays: list[np.ndarray],
        ref: int,
        uv: np.ndarray,
        vis: np.ndarray,
        reference: np.ndarray,
        neighbours: np.ndarray,
        recent: np.ndarray,
    ) -> None:
        """Backward pass: extend visible segments into neighbouring hidden frames, both directions."""
        T = len(grays)
        for step in (-1, 1):
            for src in range(T - 1, 0, -1) if step == -1 else range(T - 1):
                dst = src + step
                idx = np.flatnonzero(vis[src] & ~vis[dst])
                if len(idx):
                    idx, pts = self._step(grays, src, dst, idx, uv[src, idx])
                    uv[dst, idx], vis[dst, idx] = pts, True
                    self._verify(grays[dst], dst, idx, uv, vis, ref, reference, neighbours, recent)

    def _guess_hidden(self, uv: np.ndarray, vis: np.ndarray, neighbours: np.ndarray, ref: int) -> None:
        """Position guesses for hidden frames of tracks seen at least once (visibility stays False): from the
        nearest frame the track was seen in (the earlier one on a tie), moved with its neighbours."""
        T = len(vis)
        frames = np.arange(T)[:, None]
        before = np.maximum.accumulate(np.where(vis, frames, -1), axis=0)
        after = np.minimum.accumulate(np.where(vis, frames, T)[::-1], axis=0)[::-1]
        nearest = np.where((before >= 0) & ((after >= T) | (frames - before <= after - frames)), before, after)
        hidden, idx = np.nonzero(~vis & vis.any(0))
        uv[hidden, idx] = self._predict(hidden, idx, nearest[hidden, idx], uv, vis, neighbours, ref)
