"""Learning a kinematic model from 3D tracks: the OBIK pipeline end to end.

noise level -> pairwise statistics -> clustering into bodies -> body poses (Kabsch) -> stationary bodies and
rigidly joined clusters merged -> joint models for every body pair -> chain -> the chain's model and joint values
refined over all frames together -> keypoints reassigned to the bodies they move with, the model refined again
-> bodies found among the tracks left in no body, clustered again at a few times their noise
(:mod:`services.structure.second_look`) -> learned again, up to THIN_ROUNDS times, without a body that
reassignment took most keypoints of (a cluster of several links' points), a small body ending the chain on a
weakly excited joint, or a small body no joint joins, unless the chain learned without them reaches fewer bodies
-> joint values per frame from all keypoints."""

from __future__ import annotations

import functools
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from services.structure import clustering as cl
from services.structure import diagnostics as dg
from services.structure.assign import reassign
from services.structure.chain import Chain, build_chain
from services.structure.estimator import estimate_frames
from services.structure.joints import Body, JointFit, analyse_pair
from services.structure.kinematics import KinematicModel
from services.structure.merge import merge_rigid
from services.structure.noise import NoiseModel, from_jitter, from_static, from_static_frames
from services.structure.refine import refine
from services.structure.second_look import loose_clusters, second_look
from services.structure.segment import split
from services.structure.statistics import rigidity
from services.structure.world import fixed, with_base
from shared.rig import Camera
from shared.tracks import Tracks3D

log = logging.getLogger(__name__)

MIN_FRAMES = 10
KEPT_SHARE = 0.5  # a body whose keypoints mostly move with other bodies was a cluster of two links' points
THIN_ROUNDS = 3


class LearnError(ValueError):
    """Learning cannot produce a model from these tracks; the message says why."""


@dataclass(frozen=True)
class LearnConfig:
    clustering: str = "quasi-clique"  # or "complete"
    gamma: float = 0.7
    threshold: float = 0.99
    max_missing: int | None = None
    min_body: int = 10
    min_pair_frames: int = MIN_FRAMES
    reference_frame: int = 0
    fit_tolerance: float = 3.0
    # Two clusters of at least apart_min_tracks tracks each that are not rigid and turn against each other by at
    # least apart_min_turn are never merged: a small cluster near a joint's axis fits rigid against both sides.
    apart_min_tracks: int = 30
    apart_min_turn: float = 0.175  # radians, 10 deg
    # split a cluster whose keypoints move as two rigid parts joined by one joint (services.structure.segment)
    split_clusters: bool = True
    # find bodies among the tracks left in no body (services.structure.second_look)
    second_look: bool = True


@dataclass(frozen=True)
class Learned:
    config: LearnConfig
    noise: NoiseModel
    q: np.ndarray  # (N, N) dissimilarity
    clustering: cl.Clustering
    labels: np.ndarray  # (N,) final body of each track (-1 unassigned), after merging
    bodies: list[Body]
    stationary: list[bool]
    base: int
    fits: dict[tuple[int, int], JointFit]  # the pairs the chain was chosen from
    chain: Chain
    joint_values: np.ndarray  # (T, J) chain order
    kinematics: KinematicModel = field(repr=False)
    diagnostics: list[dg.Diagnostic] = field(default_factory=list)  # what could not be seen (body ids as here)


def _check(tracks: Tracks3D, config: LearnConfig) -> None:
    if tracks.frames < MIN_FRAMES:
        raise LearnError(f"too few frames: {tracks.frames}, at least {MIN_FRAMES} are needed")
    if tracks.count < 2 * config.min_body:
        raise LearnError(f"too few tracks: {tracks.count}")
    if not 0 <= config.reference_frame < tracks.frames:
        raise LearnError(f"reference frame {config.reference_frame} outside the {tracks.frames} frames")
    if tracks.visible[config.reference_frame].sum() < 2 * config.min_body:
        raise LearnError(f"fewer than {2 * config.min_body} tracks are visible in the reference frame")


def learn(
    tracks: Tracks3D,
    config: LearnConfig | None = None,
    static: Tracks3D | None = None,
    cameras: list[Camera] | None = None,
    static_frames: int = 0,
) -> Learned:
    """The kinematic model of ``tracks``. The noise level comes from the first ``static_frames`` frames of the
    tracks themselves (a scene that stands still before it moves), else from ``static`` (tracks of a separate
    static recording), else from the tracks' own jitter; learning uses the frames after the static ones."""
    config = config or LearnConfig()
    noise: NoiseModel
    if static_frames:
        if static_frames >= tracks.frames:
            raise LearnError(f"all {tracks.frames} frames are static: no motion to learn from")
        static_noise = from_static_frames(tracks, static_frames)
        tracks = tracks.select_frames(range(static_frames, tracks.frames))
        noise = static_noise.at_least(from_jitter(tracks))
    elif static is not None:
        noise = from_static(static, tracks, cameras or [])
    else:
        noise = from_jitter(tracks)
    _check(tracks, config)
    ref = config.reference_frame
    sigma0 = functools.partial(noise.pair_sigma, tracks.points[ref])  # a rigid pair's (i, j) expected deviation
    pairs = rigidity(tracks.points, tracks.visible, sigma0, noise.dof, noise.sigma_max, config.min_pair_frames)
    q, measured = pairs.q, pairs.measured
    if config.clustering == "complete":
        clusters = cl.complete_linkage(q, config.threshold, config.min_body)
    elif config.clustering == "quasi-clique":
        clusters = cl.quasi_cliques(q, config.threshold, config.gamma, config.min_body, config.max_missing, measured)
    else:
        raise LearnError(f"unknown clustering {config.clustering!r}: use quasi-clique or complete")
    log.info("clustering %s: %d bodies, %d tracks unassigned", clusters.method, clusters.clusters, clusters.unassigned)
    level = float(np.median(noise.sigma))
    built = _built(tracks, clusters.labels, config, noise, level)
    built = _second_look(tracks, built, config, noise, level)
    notes = []
    for _ in range(THIN_ROUNDS):  # reassignment took most of a body's tracks (they move with others): learn again
        counts = np.bincount(built.kinematics.body[built.kinematics.body >= 0], minlength=len(built.bodies))
        least = [max(config.min_body, KEPT_SHARE * len(body.X)) for body in built.bodies]
        thin = [b for b in range(len(built.bodies)) if counts[b] < least[b] and b != built.base]
        small = config.apart_min_tracks
        unsure = [b for b in dg.unsure_leaves(built.chain.joints, counts, small, built.chain.fits) if b not in thin]
        stray = [b for b in dg.stray(built.chain.unconnected, counts, small) if b not in thin + unsure]
        if not thin + unsure + stray:
            break
        labels = np.where(np.isin(built.kinematics.body, thin + unsure + stray), -1, built.kinematics.body)
        kept = np.unique(labels[labels >= 0])
        try:  # the bodies kept are posed whole: split again, a body can leave a part that reassignment empties
            relabelled = np.where(labels >= 0, np.searchsorted(kept, labels), -1)
            again = _built(tracks, relabelled, config, noise, level, len(kept))
        except LearnError:  # without them nothing moves, or nothing is posed: they are what was seen
            break
        if len(again.chain.unconnected) > len(built.chain.unconnected):  # the body held the chain together
            break
        notes += [dg.dropped(len(built.bodies[b].X), dg.THIN) for b in thin]
        notes += [dg.dropped(int(counts[b]), dg.UNSURE) for b in unsure]
        notes += [dg.dropped(int(counts[b]), dg.STRAY) for b in stray]
        built = again
    k = built.kinematics
    notes += built.diagnostics + dg.unexplained(built.chain.unconnected, built.chain.fits)
    notes += dg.weakly_excited(built.chain.joints)
    b = built
    return Learned(
        config, noise, q, clusters, k.body, b.bodies, b.stationary, b.base, b.chain.fits, b.chain, b.values, k, notes
    )


def _second_look(tracks: Tracks3D, built: _Built, config: LearnConfig, noise: NoiseModel, level: float) -> _Built:
    """The model with the bodies found among the tracks left in no body (:mod:`second_look`), where it is better."""
    c = config
    if not c.second_look:
        return built
    args = (noise, c.reference_frame, c.min_body, c.threshold, c.gamma, c.min_pair_frames)

    learned = int(built.kinematics.body.max()) + 1  # the bodies learned so far, posed whole (no split)

    def build(labels: np.ndarray) -> _Built:
        try:
            return _built(tracks, labels, config, noise, level, learned)
        except LearnError:
            return built

    return second_look(built, build, lambda lab: loose_clusters(tracks, lab, *args), c.min_body, c.apart_min_tracks)


@dataclass(frozen=True)
class _Built:
    bodies: list[Body]
    stationary: list[bool]
    base: int
    chain: Chain
    values: np.ndarray
    kinematics: KinematicModel
    diagnostics: list[dg.Diagnostic]


def _built(
    tracks: Tracks3D, labels: np.ndarray, config: LearnConfig, noise: NoiseModel, level: float, whole: int = 0
) -> _Built:
    """From track ``labels`` (N,) (-1 unassigned) to the model: bodies posed (clusters below ``whole`` whole:
    bodies of a model learned before; the others split where they move as two parts), stationary and rigidly
    joined ones merged, joints fitted, the chain, its refinement, the keypoints reassigned, refined again, joint
    values."""
    ref = config.reference_frame

    def no_joint(a: Body, b: Body) -> bool:
        """Parts of a cluster are two links only where one joint explains their motion (noise splits a link)."""
        return analyse_pair(0, 1, a, b, tracks.frames, config.fit_tolerance).type not in ("revolute", "prismatic")

    notes: list[dg.Diagnostic] = []
    pieces: list[tuple[Body, np.ndarray]] = []

    def parts(b: int) -> list[tuple[Body, np.ndarray]]:
        divide = config.split_clusters and b >= whole
        return split(tracks, np.flatnonzero(labels == b), ref, level, config.min_body, no_joint, divide)

    with ThreadPoolExecutor(max_workers=2) as pool:  # clusters split apart from each other, one per core
        split_clusters = list(pool.map(parts, range(labels.max() + 1)))
    for b, found in enumerate(split_clusters):
        if not found:
            notes.append(
                dg.dropped(int((labels == b).sum()), "a cluster not posed (on a line, or unseen at reference)")
            )
        pieces += found
    bodies, members = [body for body, _ in pieces], [mem for _, mem in pieces]
    if not bodies:
        raise LearnError("no rigid body found: no cluster has 3 tracks seen in the reference frame")
    bodies, members, stationary, based = with_base(
        bodies, members, tracks.frames, config.fit_tolerance, config.apart_min_turn
    )
    notes += based
    if all(stationary):
        raise LearnError("no relative motion observed: every body stays still")
    bodies, members, stationary, merges = merge_rigid(tracks, bodies, members, stationary, config, level)
    notes += merges
    labels = np.full(tracks.count, -1)
    for b, mem in enumerate(members):
        labels[mem] = b
    base = int(np.argmax([len(b.X) if st else -1 for b, st in zip(bodies, stationary, strict=True)]))
    bodies[base] = fixed(bodies[base])  # the cameras are fixed: a stationary body's pose is known exactly
    chain = build_chain(
        base,
        list(range(len(bodies))),
        lambda a, b: analyse_pair(a, b, bodies[a], bodies[b], tracks.frames, config.fit_tolerance),
    )
    X = np.full((tracks.count, 3), np.nan)
    for b, mem in enumerate(members):
        X[mem] = bodies[b].X[: len(mem)]  # the world as the base: no keypoints
    kin = KinematicModel(
        X=X,
        body=np.where(np.isfinite(X).all(1), labels, -1),
        base=base,
        joint_types=[j.type for j in chain.joints],
        parents=[j.parent for j in chain.joints],
        children=[j.child for j in chain.joints],
        axes=np.array([j.axis for j in chain.joints]).reshape(-1, 3),
        points=np.array([j.point if j.point is not None else np.zeros(3) for j in chain.joints]).reshape(-1, 3),
    )
    pairwise = np.stack([j.values for j in chain.joints], 1) if chain.joints else np.zeros((tracks.frames, 0))
    first = refine(kin, tracks.points, tracks.visible, pairwise, ref, scale=3 * noise.sigma)
    f = first.frames
    kin = reassign(first.model, tracks.points[f], tracks.visible[f], first.values, noise.sigma, config.min_pair_frames)
    start = pairwise.copy()
    start[f] = first.values
    kin = refine(kin, tracks.points, tracks.visible, start, ref, scale=3 * noise.sigma).model
    values = _joint_values(kin, tracks, pairwise)
    return _Built(bodies, stationary, base, chain, values, kin, notes)


def _joint_values(kin: KinematicModel, tracks: Tracks3D, start: np.ndarray) -> np.ndarray:
    """(T, J) joint values of the learning frames from the chain-constrained estimator over all keypoints, from
    ``start`` (T, J); ``start`` where it cannot say."""
    est = estimate_frames(kin, tracks.points, tracks.visible, start, sequence=True).positions
    return np.where(np.isfinite(est), est, start)
