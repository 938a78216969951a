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

Lost tracks are re-identified: see :mod:`services.tracker.search`. Image sets that come with gaps (the
gateway's) are followed by :class:`services.tracker.relocate.Relocator`.

Backward pass, once the whole sequence is there: every visible segment is extended into the neighbouring
frames where the track is not visible, right to left and then left to right, with the same checks. Finally
hidden frames get a position guess (the nearest visible position moved like the neighbours), visibility False.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.tracker import align
from services.tracker.interface import TrackerError, Tracks2D, check_frames
from services.tracker.klt_config import SPARSE, KltConfig
from services.tracker.queries import describe, gray
from services.tracker.search import LostSearch, due, inside, neighbour_graph, predict

__all__ = ["SPARSE", "KltConfig", "KltTracker"]

RECENT = 5  # frames: lost tracks are also re-identified against the frame they were last seen in, this recently
STILL_PX = 1.0  # a track seen within this of its reference position in most of its frames is of the still world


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
        neighbours = self.neighbour_graph(queries)
        search = LostSearch(
            self.config,
            align.patches(grays[ref_frame], queries, self.config.search_patch),
            self.neighbour_graph(queries, self.config.search_neighbours),
        )
        for order in (range(ref_frame + 1, T), range(ref_frame - 1, -1, -1)):
            self._sweep(grays, ref_frame, list(order), uv, vis, reference, neighbours, reference.copy(), search)
        if self.config.backward:
            self._fill_gaps(grays, ref_frame, uv, vis, reference, neighbours, reference.copy())
        self._guess_hidden(uv, vis, neighbours, ref_frame)
        return Tracks2D(uv=uv, visible=vis, descriptors=describe(grays[ref_frame], queries))

    # -- building blocks --------------------------------------------------------------------------------
    def _inside(self, pts: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        return inside(pts, shape, self.config.patch)

    def neighbour_graph(self, queries: np.ndarray, count: int | None = None) -> np.ndarray:
        return neighbour_graph(queries, count or self.config.neighbours)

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

    def step(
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
        search: LostSearch,
    ) -> None:
        """Track from ``ref`` along ``order``, re-identifying lost tracks."""
        last_seen = np.where(vis[ref], ref, -1)
        at_ref = np.zeros(vis.shape[1], int)  # frames each track was seen in within STILL_PX of its reference position
        seen = np.zeros(vis.shape[1], int)  # frames each track was seen in
        prev = ref
        for k in order:
            live = np.flatnonzero(vis[prev])
            idx, pts = self.step(grays, prev, k, live, uv[prev, live])
            if len(idx):
                uv[k, idx], vis[k, idx] = pts, True
                self.verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
            lost = np.flatnonzero(~vis[k] & (last_seen >= 0) & due(np.abs(k - last_seen), k, self.config))
            if len(lost):
                pred = predict(np.full(len(lost), k), lost, last_seen[lost], uv, vis, neighbours, ref)
                # first against the reference frame (a clean view of the point), then against the frame it was
                # last seen in (closer in appearance when the body has turned since the reference frame)
                idx, pts = self.step(grays, ref, k, lost, uv[ref, lost], init=pred)
                uv[k, idx], vis[k, idx] = pts, True
                self.verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
                still = (
                    ~vis[k, lost] & (last_seen[lost] >= k - RECENT)
                    if k > ref
                    else ~vis[k, lost] & (last_seen[lost] <= k + RECENT)
                )
                for src in np.unique(last_seen[lost[still]]):
                    sel = still & (last_seen[lost] == src)
                    idx, pts = self.step(grays, int(src), k, lost[sel], uv[src, lost[sel]], init=pred[sel])
                    uv[k, idx], vis[k, idx] = pts, True
                    self.verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
                rest = lost[~vis[k, lost]]
                idx = search.find(grays[k], k, rest, last_seen[rest], 2 * at_ref[rest] > seen[rest], uv, vis, ref)
                self.verify(grays[k], k, idx, uv, vis, ref, reference, neighbours, recent)
            last_seen[vis[k]] = k
            seen += vis[k]
            at_ref += vis[k] & (np.linalg.norm(uv[k] - uv[ref], axis=1) < STILL_PX)
            prev = k

    def verify(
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
        warps: np.ndarray | None = None,
    ) -> None:
        """Appearance check against the reference frame and drift removal for tracks ``idx`` in frame k. With
        ``recent`` (N, P, P), each track's patch in the last frame its reference check passed (updated here), a
        track that fails the reference check but still looks as it did then (NCC >= ``recent_ncc``) stays. The
        reference patches are warped by the motion of each track's neighbours, or by ``warps`` (len(idx), 2, 2)
        where given (the image motion a model predicts)."""
        if len(idx) == 0:
            return
        A = self._local_affine(k, idx, uv, vis, ref, neighbours) if warps is None else warps
        uv[k, idx], score = self._anchor(img, uv[k, idx], A, reference[idx])
        passed = score >= self.config.reference_ncc_min
        if recent is not None:
            here = align.patches(img, uv[k, idx], self.config.patch)
            failed = np.flatnonzero(~passed)
            recent[idx[passed]] = here[passed]
            passed[failed[align.patch_ncc(recent[idx[failed]], here[failed]) >= self.config.recent_ncc]] = True
        vis[k, idx[~passed]] = False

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
                    idx, pts = self.step(grays, src, dst, idx, uv[src, idx])
                    uv[dst, idx], vis[dst, idx] = pts, True
                    self.verify(grays[dst], dst, idx, uv, vis, ref, reference, neighbours, recent)

    def _guess_hidden(self, uv: np.ndarray, vis: np.ndarray, neighbours: np.ndarray, ref: int) -> None:
        """Position guesses for hidden frames of tracks seen at least once (visibility stays False): from the
        nearest frame the track was seen in (the earlier one on a tie), moved with its neighbours."""
        T = len(vis)
        frames = np.arange(T)[:, None]
        before = np.maximum.accumulate(np.where(vis, frames, -1), axis=0)
        after = np.minimum.accumulate(np.where(vis, frames, T)[::-1], axis=0)[::-1]
        nearest = np.where((before >= 0) & ((after >= T) | (frames - before <= after - frames)), before, after)
        hidden, idx = np.nonzero(~vis & vis.any(0))
        uv[hidden, idx] = predict(hidden, idx, nearest[hidden, idx], uv, vis, neighbours, ref)
