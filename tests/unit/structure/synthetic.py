"""Synthetic articulated mechanisms with known answers: tracks of points on bodies joined by revolute and
prismatic joints, with noise and dropouts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.kinematics import KinematicModel
from shared.tracks import Tracks3D


@dataclass(frozen=True)
class Joint:
    type: str  # revolute | prismatic
    axis: tuple[float, float, float]
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    amplitude: float = 0.6
    cycles: float = 1.0


@dataclass(frozen=True)
class Mechanism:
    tracks: Tracks3D
    label: np.ndarray  # (N,) true body, 0 = base
    values: np.ndarray  # (T, J) true joint values relative to frame 0
    joints: list[Joint]
    poses: np.ndarray  # (B, T, 4, 4) true body poses, T_world_body relative to frame 0


def chain(
    joints: list[Joint],
    points_per_body: int = 40,
    frames: int = 80,
    noise: float = 0.001,
    dropout: float = 0.05,
    rng: np.random.Generator | None = None,
    spacing: float = 0.3,
) -> Mechanism:
    """A serial chain: body b sits around (0, 0, spacing * b); joint b joins body b to body b + 1."""
    rng = rng or np.random.default_rng(0)
    B = len(joints) + 1
    t = np.linspace(0.0, 1.0, frames)
    poses = [np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()]
    values = np.zeros((frames, len(joints)))
    for j, jt in enumerate(joints):
        q = jt.amplitude * np.sin(2 * np.pi * jt.cycles * t + 0.3 * j)
        q -= q[0]
        values[:, j] = q
        axis = np.asarray(jt.axis, float) / np.linalg.norm(jt.axis)
        M = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
        if jt.type == "revolute":
            R = Rotation.from_rotvec(q[:, None] * axis).as_matrix()
            c = np.asarray(jt.point, float)
            M[:, :3, :3], M[:, :3, 3] = R, c - R @ c
        else:
            M[:, :3, 3] = q[:, None] * axis
        poses.append(poses[-1] @ M)
    label = np.repeat(np.arange(B), points_per_body)
    centre = np.c_[np.zeros(B), np.zeros(B), spacing * np.arange(B)]
    X = centre[label] + rng.uniform(-0.1, 0.1, (len(label), 3))
    P = np.empty((frames, len(label), 3))
    for b in range(B):
        sel = label == b
        P[:, sel] = X[sel] @ np.swapaxes(poses[b][:, :3, :3], 1, 2) + poses[b][:, None, :3, 3]
    P += rng.normal(0, noise, P.shape)
    visible = rng.random(P.shape[:2]) >= dropout
    visible[0] = True
    return Mechanism(Tracks3D.create(P.astype(np.float32), visible), label, values, joints, np.stack(poses))


def true_model(m: Mechanism) -> KinematicModel:
    """The kinematic model of a chain, with frame 0's observations as the keypoints' reference coordinates."""
    return KinematicModel(
        X=m.tracks.points[0].astype(float),
        body=m.label.copy(),
        base=0,
        joint_types=[j.type for j in m.joints],
        parents=list(range(len(m.joints))),
        children=list(range(1, len(m.joints) + 1)),
        axes=np.array([np.asarray(j.axis, float) / np.linalg.norm(j.axis) for j in m.joints]),
        points=np.array([j.point for j in m.joints], float),
    )
