"""A second look at the tracks that learning left in no body.

The rigidity test compares a pair's distance changes with the noise of the still frames, and a still frame holds
no tracking error: a small link that moves fast (the zoo's gantry tool, a 2.4 cm bar about 6 px across, turning
by about a radian) is tracked in motion several times worse than it stands still (on the gantry, seed 1: the
tool's tracks 2.9 mm median off the simulator's points, its pairs' distances varying 1-2 mm against the 0.6-1 mm
the still frames expect; the trolley's and hoist's tracks 0.55-0.76 mm off). Most of its pairs then fail the test
and the link forms no cluster; its tracks stay unassigned. The unassigned tracks are clustered again among
themselves at ``LOOSE`` times their noise, and the model is learned again with them. A body made of them is kept
only where that model joins it to the chain (no unconnected body), reassignment leaves it most of its keypoints
(not a mix of points that move with other links) and it is no unsure end of the chain
(:func:`services.structure.diagnostics.unsure_leaves`); the model is then learned with the kept ones alone, and
taken where it joins more bodies than before and leaves none more unconnected or thin (the zoo's gantry, seed 4:
a kept body that relearning left thin, and the learner's rounds then ended on a body without keypoints). Without that filter, loose
clusters of several links' stray points joined the UR5's chain (the zoo's seeds 4 and 10: 8 bodies for 7).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np

from services.structure import clustering as cl
from services.structure import diagnostics as dg
from services.structure.chain import Chain
from services.structure.joints import Body
from services.structure.kinematics import KinematicModel
from services.structure.noise import NoiseModel
from services.structure.statistics import rigidity
from shared.tracks import Tracks3D

LOOSE = 3.0  # times the noise at which the unassigned tracks are clustered again
KEPT_SHARE = 0.5  # a new body keeps at least this share of its keypoints through reassignment


class Model(Protocol):
    """What the second look reads of a learned model."""

    @property
    def bodies(self) -> list[Body]: ...
    @property
    def chain(self) -> Chain: ...
    @property
    def kinematics(self) -> KinematicModel: ...


M = TypeVar("M", bound=Model)


def second_look(
    built: M, build: Callable[[np.ndarray], M], loose: Callable[[np.ndarray], np.ndarray], min_body: int, small: int
) -> M:
    """``built``, or the model ``build`` (track labels -> model) learns with the bodies found among the tracks
    ``built`` left unassigned (module docstring); ``loose`` (labels -> labels): :func:`loose_clusters`; bodies
    of fewer than ``small`` keypoints at the chain's end must not be unsure."""
    labels = built.kinematics.body
    found = loose(labels)
    if found.max() == labels.max():
        return built
    tried = build(found)
    body, counts = tried.kinematics.body, _counts(tried)
    new = found >= 0
    new[labels >= 0] = False
    children = {j.child for j in tried.chain.joints} - set(tried.chain.unconnected)
    unsure = set(dg.unsure_leaves(tried.chain.joints, counts, small, tried.chain.fits))
    keep = [b for b in children - unsure - set(_thin(tried, min_body)) if new[body == b].mean() > 0.5]
    if not keep:
        return built
    with_kept = labels.copy()
    for i, b in enumerate(keep):
        with_kept[(body == b) & new] = labels.max() + 1 + i
    again = build(with_kept)
    joined = len(again.chain.joints) > len(built.chain.joints)
    no_worse = len(again.chain.unconnected) <= len(built.chain.unconnected)
    return again if joined and no_worse and len(_thin(again, min_body)) <= len(_thin(built, min_body)) else built


def _counts(model: Model) -> np.ndarray:
    """Keypoints (B,) of each body after reassignment."""
    body = model.kinematics.body
    return np.bincount(body[body >= 0], minlength=len(model.bodies))


def _thin(model: Model, min_body: int) -> list[int]:
    """The bodies that reassignment left fewer than ``min_body`` keypoints, or under ``KEPT_SHARE`` of theirs."""
    counts = _counts(model)
    return [b for b, body in enumerate(model.bodies) if counts[b] < max(min_body, KEPT_SHARE * len(body.X))]


def loose_clusters(
    tracks: Tracks3D,
    labels: np.ndarray,
    noise: NoiseModel,
    reference_frame: int,
    min_body: int,
    threshold: float,
    gamma: float,
    min_pair_frames: int,
) -> np.ndarray:
    """``labels`` (N,) (-1 unassigned, bodies 0..B-1) with the clusters of the unassigned tracks at ``LOOSE``
    times their noise (quasi-cliques, as the first clustering) numbered from B on."""
    un = np.flatnonzero(labels < 0)
    if len(un) < min_body:
        return labels
    ref_points = tracks.points[reference_frame]

    def sigma(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return LOOSE * noise.pair_sigma(ref_points, un[i], un[j])

    pairs = rigidity(
        tracks.points[:, un], tracks.visible[:, un], sigma, noise.dof, LOOSE * noise.sigma_max[un], min_pair_frames
    )
    found = cl.quasi_cliques(pairs.q, threshold, gamma, min_body, None, pairs.measured).labels
    out = labels.copy()
    out[un[found >= 0]] = labels.max() + 1 + found[found >= 0]
    return out
