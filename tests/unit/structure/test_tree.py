"""Branching mechanisms: a palm carrying two fingers on parallel slides (a parallel gripper). The motion of one
finger relative to the other is itself a pure translation along the same axis, so a finger hung from the
other finger fits as well as one hung from the palm; the chain must hang both from the palm."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.structure.learn import learn
from shared.geometry import angle_between
from shared.tracks import Tracks3D

FRAMES = 100


def _gripper(rng: np.random.Generator, noise: float = 0.001, points: int = 40) -> tuple[Tracks3D, np.ndarray]:
    """Tracks of a base (0), a palm turning about z on it (1) and two fingers sliding along +y and -y on the
    palm (2, 3), each finger excited on its own; and the true body (N,) of each track."""
    t = np.linspace(0.0, 1.0, FRAMES)
    theta = 0.6 * np.sin(2 * np.pi * 0.8 * t)
    left = 0.05 * (np.sin(2 * np.pi * 1.3 * t + 0.4) - np.sin(0.4))
    right = 0.05 * (np.sin(2 * np.pi * 1.9 * t + 1.1) - np.sin(1.1))
    R = Rotation.from_rotvec(theta[:, None] * np.array([0.0, 0.0, 1.0])).as_matrix()  # (T, 3, 3)
    centres = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.3], [0.35, 0.08, 0.3], [0.35, -0.08, 0.3]])
    half = np.array([[0.15, 0.15, 0.05], [0.08, 0.1, 0.05], [0.06, 0.02, 0.03], [0.06, 0.02, 0.03]])
    label = np.repeat(np.arange(4), points)
    X = centres[label] + rng.uniform(-1.0, 1.0, (len(label), 3)) * half[label]
    P = np.broadcast_to(X, (FRAMES, *X.shape)).copy()
    slide = {2: left[:, None] * [0.0, 1.0, 0.0], 3: right[:, None] * [0.0, -1.0, 0.0]}
    for b in (1, 2, 3):
        sel = label == b
        local = X[sel][None] + (slide[b][:, None] if b in slide else 0.0)
        P[:, sel] = local @ np.swapaxes(R, 1, 2)
    P += rng.normal(0.0, noise, P.shape)
    return Tracks3D.create(P.astype(np.float32), np.ones(P.shape[:2], bool)), label


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_fingers_hang_from_the_palm(seed):
    tracks, truth = _gripper(np.random.default_rng(seed))
    L = learn(tracks)
    assert len(L.bodies) == 4 and not L.chain.unconnected
    link = {b: int(np.bincount(truth[L.labels == b]).argmax()) for b in range(4)}
    axes = L.kinematics.axes  # refined over all frames, as model.json has them
    joints = {link[j.child]: (link[j.parent], j.type, axes[i]) for i, j in enumerate(L.chain.joints)}
    assert joints[1][:2] == (0, "revolute")
    for finger in (2, 3):
        parent, kind, axis = joints[finger]
        assert (parent, kind) == (1, "prismatic"), f"finger {finger}: {kind} from body {parent}"
        assert np.degrees(angle_between(axis, [0.0, 1.0, 0.0], undirected=True)) < 2.0
