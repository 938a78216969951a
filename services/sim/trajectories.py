"""Excitation trajectories: joint values (T, J) around the scene's home pose, inside joint ranges, free of
self-collision and floor contact.

Kinds: ``static``; ``single:<joint>`` (one joint sweeps a sinusoid, the others hold: the paper's 1-DoF
experiment); ``sequential`` (each joint in turn, a smooth raised-cosine excursion); ``multisine`` (every joint a
sum of two sines at distinct, incommensurate frequencies with seeded phases). A trajectory that collides is
shrunk towards home until it does not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.sim.scene import Scene

REVOLUTE_AMPLITUDE = 0.6  # radians, before clipping to the joint range
PRISMATIC_FRACTION = 0.4  # of the half range
SHRINK = 0.8
MAX_SHRINKS = 12


class TrajectoryError(ValueError):
    """An unknown or impossible trajectory; the message names the problem."""


@dataclass(frozen=True)
class TrajectorySpec:
    kind: str  # static | single | sequential | multisine
    joint: str | None = None

    @classmethod
    def parse(cls, text: str, joint_names: list[str]) -> TrajectorySpec:
        kind, _, arg = text.partition(":")
        if kind == "single":
            if arg not in joint_names:
                raise TrajectoryError(f"unknown joint {arg!r} in {text!r}; joints are {', '.join(joint_names)}")
            return cls("single", arg)
        if kind in ("static", "sequential", "multisine") and not arg:
            return cls(kind)
        raise TrajectoryError(f"unknown trajectory {text!r}: use static, single:<joint>, sequential or multisine")


def _amplitudes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Per joint the largest symmetric excursion around home that stays in range, and the home pose."""
    home = scene.home
    amp = np.empty(len(scene.joints))
    for i, j in enumerate(scene.joints):
        lo, hi = j.range
        wanted = REVOLUTE_AMPLITUDE if j.type == "revolute" else PRISMATIC_FRACTION * (hi - lo) / 2
        amp[i] = max(0.0, min(wanted, home[i] - lo, hi - home[i]))
    return home, amp


def _shape(spec: TrajectorySpec, names: list[str], frames: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-amplitude excursions (T, J) in [-1, 1], zero at frame 0."""
    t = np.linspace(0.0, 1.0, frames)
    n = len(names)
    out = np.zeros((frames, n))
    if spec.kind == "single":
        out[:, names.index(str(spec.joint))] = np.sin(2 * np.pi * 1.5 * t)
    elif spec.kind == "sequential":
        edges = np.linspace(0.0, 1.0, n + 1)
        for i in range(n):
            inside = (t >= edges[i]) & (t <= edges[i + 1])
            phase = (t[inside] - edges[i]) / (edges[i + 1] - edges[i])
            out[inside, i] = np.sin(2 * np.pi * phase) * np.sin(np.pi * phase)
    elif spec.kind == "multisine":
        primes = np.array([2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37])
        for i in range(n):
            f1 = 0.35 + 0.2 * np.sqrt(primes[i % len(primes)])  # cycles per sequence, incommensurate
            f2 = 1.6 * f1 + 0.1 * (i + 1)
            p1, p2 = rng.uniform(0, 2 * np.pi, 2)
            s = 0.8 * (np.sin(2 * np.pi * f1 * t + p1) - np.sin(p1))
            s += 0.2 * (np.sin(2 * np.pi * f2 * t + p2) - np.sin(p2))
            out[:, i] = s / max(np.abs(s).max(), 1e-9)
    return np.clip(out, -1.0, 1.0)


def generate(
    scene: Scene,
    spec: TrajectorySpec,
    frames: int,
    rng: np.random.Generator,
    acceptable: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """Joint values (T, J) in ``scene.joints`` order. ``acceptable(q)`` may add a per-frame check (the rig's
    view, say) on top of the collision check; the excursion shrinks until every frame passes."""
    if frames <= 0:
        raise TrajectoryError(f"frames must be > 0, got {frames}")
    home, amp = _amplitudes(scene)
    shape = _shape(spec, [j.name for j in scene.joints], frames, rng)
    base_contacts = set(_contacts(scene, home))
    if base_contacts:
        raise TrajectoryError(f"the home pose already has interpenetrating bodies: {sorted(base_contacts)}")
    scale = 1.0
    for _ in range(MAX_SHRINKS):
        q = home + scale * amp * shape
        if all(not _contacts(scene, qk) and (acceptable is None or acceptable(qk)) for qk in q):
            return q
        scale *= SHRINK
    raise TrajectoryError("no collision-free excursion found around the home pose")


def _contacts(scene: Scene, q: np.ndarray) -> list[tuple[str, str]]:
    scene.set_qpos(q)
    return scene.penetrating_contacts()
