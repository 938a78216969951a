"""A second look at the tracks that learning left in no body.

The rigidity test compares a pair's distance changes with the noise of the still frames, and a still frame holds
no tracking error: a small link that moves fast (the zoo's gantry tool, a 2.4 cm bar about 6 px across, turning
by up to 0.9 rad) is tracked in motion several times worse than it stands still (on the gantry, seed 1: the
tool's tracks 2.9 mm median off the simulator's points, its pairs' distances varying 1-2 mm against the 0.6-1 mm
the still frames expect; the trolley's and hoist's tracks 0.55-0.76 mm off). Most of its pairs then fail the test
and the link forms no cluster; its tracks stay unassigned. The unassigned tracks are clustered again among
themselves at ``LOOSE`` times their noise; the learner keeps what it finds only where the model with those
clusters joins more bodies to the chain, and its usual checks (reassignment, stray and unsure bodies) then drop
the clusters that are no link.
"""

from __future__ import annotations

import numpy as np

from services.structure import clustering as cl
from services.structure.noise import NoiseModel
from services.structure.statistics import rigidity
from shared.tracks import Tracks3D

LOOSE = 3.0  # times the noise at which the unassigned tracks are clustered again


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
