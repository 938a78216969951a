"""Bodies from clusters: each cluster's poses, and clusters split where their keypoints move as two rigid parts.

Clustering decides from pairwise distances, and a pair's distance barely changes where one point lies near the
axis that the other turns about: a link that is thin about its joint's axis (a forearm capsule on a wrist-roll
axis, a centimetre turret on its yaw axis) clusters with the next link or the one before. A pose aggregates
every keypoint of a body over every frame, so it tells what pairwise tests cannot. A cluster is split by
two-motion segmentation: two parts, each posed from its keypoints (Kabsch), every keypoint then given to the
part whose poses it fits better (its median residual over frames), until nothing changes; started once from
the keypoints the whole cluster's poses fit worst (a small part riding on a large one) and once from the two
halves along the cluster's longest extent (two parts of similar size side by side). A split stands when both
parts keep ``min_body`` keypoints and their relative motion is no rigid joint (``rigid``); the parts are then
split in turn. Parts of one link that a split separated are joined again by the learner's rigid-pair merge.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.structure.joints import Body
from services.structure.rigid import body_coordinates, residuals, robust_poses
from shared.masked import row_median
from shared.tracks import Tracks3D

MIN_INLIER_RATE = 0.6  # share of its frames in which a keypoint must fit its body's pose
ITERATIONS = 8  # two-motion reassignment rounds at most
WORST_SHARE = 1 / 3  # the first start: this share of the keypoints, those the whole cluster fits worst
# a keypoint farther from its cluster's median (in the reference frame) than FAR times the median such distance,
# and FAR_FLOOR metres, is not posed with it: one such point steers a least-squares pose by its lever (the
# zoo's arm7, seed 2: a point lifted 1.36 m off its hand turned the hand's poses 40 deg in a tenth of the frames)
FAR, FAR_FLOOR = 6.0, 0.05


@dataclass(frozen=True)
class Seen:
    """Tracks ``members`` (n,) as observed: ``Y`` (T, n, 3) float64 (NaN where not seen), ``visible`` (T, n),
    ``finite`` (T, n) where Y is, ``clean``: Y with NaN as 0 (``np.nan_to_num``). Gathered once for all the
    poses and misfits of a cluster's parts."""

    members: np.ndarray
    Y: np.ndarray
    visible: np.ndarray
    finite: np.ndarray
    clean: np.ndarray

    @staticmethod
    def of(tracks: Tracks3D, members: np.ndarray) -> Seen:
        Y = tracks.points[:, members].astype(np.float64)
        return Seen(members, Y, tracks.visible[:, members], np.asarray(np.isfinite(Y).all(-1)), np.nan_to_num(Y))

    def pose(self, which: np.ndarray, ref: int, noise: float) -> tuple[Body, np.ndarray] | None:
        """:func:`pose_body` of the tracks ``which`` (n,) bool of these."""
        return _pose(self.Y[:, which], self.visible[:, which], self.members[which], ref, noise)


def pose_body(tracks: Tracks3D, members: np.ndarray, ref: int, noise: float) -> tuple[Body, np.ndarray] | None:
    """Poses of the body made of tracks ``members`` (n,) and the members kept: those that move with the body in
    most of the frames they are seen in (the others were clustered in by chance: near a joint axis a point of the
    next link moves little) and lie with the others (``FAR``). ``noise``: the keypoints' per-axis noise, metres.
    None when fewer than 3 are seen in the reference frame ``ref``, or posed in any frame."""
    return _pose(tracks.points[:, members].astype(np.float64), tracks.visible[:, members], members, ref, noise)


def _pose(
    Y: np.ndarray, vis: np.ndarray, members: np.ndarray, ref: int, noise: float
) -> tuple[Body, np.ndarray] | None:
    """:func:`pose_body` of tracks ``members`` observed at ``Y`` (T, n, 3) float64 where ``vis`` (T, n), a copy
    of its own: its reference frame's row loses the far keypoints."""
    at_ref = vis[ref]
    if at_ref.sum() < 3:
        return None
    centre = np.median(Y[ref, at_ref], 0)
    d = np.linalg.norm(Y[ref, at_ref] - centre, axis=1)
    far = max(FAR * float(np.median(d)), FAR_FLOOR)
    at_ref[at_ref] = d <= far
    poses = robust_poses(Y[ref, at_ref], Y[:, at_ref], vis[:, at_ref], noise)
    X = body_coordinates(Y, vis, poses)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(X).all(1) & (np.linalg.norm(X - centre, axis=1) <= far)
    if ok.sum() < 3:  # no frame posed it (its points lie on a line)
        return None
    for _ in range(2):
        poses = robust_poses(X[ok], Y[:, ok], vis[:, ok], noise)
        seen = (vis[:, ok] & poses.valid[:, None]).sum(0)
        rate = poses.inliers.sum(0) / np.maximum(seen, 1)
        keep = np.flatnonzero(ok)[rate >= MIN_INLIER_RATE]
        if len(keep) < 3 or len(keep) == ok.sum():
            break
        ok = np.zeros(len(members), bool)
        ok[keep] = True
    return Body(X[ok], poses), members[ok]


def misfit(obs: Seen, body: Body) -> np.ndarray:
    """Median over frames (n,) of the distance (metres) between each of the tracks ``obs`` and where ``body``'s
    poses carry its reference coordinates (those the poses give it); inf where it is never seen in a posed
    frame."""
    ok = obs.visible & body.poses.valid[:, None] & obs.finite
    X = body_coordinates(obs.clean, ok, body.poses)
    R, t = np.nan_to_num(body.poses.R), np.nan_to_num(body.poses.t)
    r = residuals(np.nan_to_num(X), obs.clean, R, t)
    med = row_median(r.T, ok.T)
    return np.where(np.isfinite(med), med, np.inf)


def split(
    tracks: Tracks3D,
    members: np.ndarray,
    ref: int,
    noise: float,
    min_body: int,
    rigid: Callable[[Body, Body], bool],
    divide: bool = True,
) -> list[tuple[Body, np.ndarray]]:
    """The rigid parts (each posed, with its kept members) of the cluster of tracks ``members``, as the module
    docstring says: one part when it does not split (or not ``divide``); none when it cannot be posed.
    ``rigid(a, b)``: whether part b's motion relative to part a is no joint."""
    whole = pose_body(tracks, members, ref, noise)
    if whole is None:
        return []
    body, kept = whole
    if not divide or len(kept) < 2 * min_body:
        return [whole]
    obs = Seen.of(tracks, kept)
    worst = misfit(obs, body)
    along = (body.X - body.X.mean(0)) @ np.linalg.svd(body.X - body.X.mean(0), full_matrices=False)[2][0]
    starts = [worst > np.quantile(worst, 1 - WORST_SHARE), along > np.median(along)]
    best: tuple[float, list[tuple[Body, np.ndarray]]] | None = None
    for second in starts:
        got = _two_motions(obs, second, ref, noise, min_body)
        if got is None or rigid(got[1][0][0], got[1][1][0]):
            continue
        if best is None or got[0] < best[0]:
            best = got
    if best is None:
        return [whole]
    return [part for _, mem in best[1] for part in split(tracks, mem, ref, noise, min_body, rigid)]


def _two_motions(
    obs: Seen, second: np.ndarray, ref: int, noise: float, min_body: int
) -> tuple[float, list[tuple[Body, np.ndarray]]] | None:
    """Two parts of tracks ``obs`` from the start ``second`` (n,) bool (the second part's members), keypoints
    reassigned to the part they fit better until nothing changes: the summed misfit (metres) and the two posed
    parts; None when a part falls below ``min_body`` keypoints or cannot be posed."""
    for _ in range(ITERATIONS):
        parts = [obs.pose(~second, ref, noise), obs.pose(second, ref, noise)]
        if any(p is None or len(p[1]) < min_body for p in parts):
            return None
        fit = np.stack([misfit(obs, p[0]) for p in parts if p is not None])
        moved = fit[1] < fit[0]
        if (moved == second).all():
            return float(np.where(np.isfinite(fit), fit, 0.0).min(0).sum()), [p for p in parts if p is not None]
        second = moved
    return None
