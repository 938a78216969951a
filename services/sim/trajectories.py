"""Excitation trajectories: joint values (T, J) around the scene's home pose, inside joint ranges, free of new
contacts (self-collision, floor).

Kinds: ``static``; ``single:<joint>`` (one joint sweeps a sinusoid, the others hold: the paper's 1-DoF
experiment); ``sequential`` (each joint in turn, a smooth raised-cosine excursion); ``multisine`` (every joint a
sum of two sines at distinct, incommensurate frequencies with seeded phases).

Contacts are excused between bodies that already touch at home (a bridge resting on its rails) and between a
joint's parent body and its child link (unless the parent is the world body itself, which holds the floor); any
other interpenetration is a new contact. A trajectory with one is shrunk towards home, all joints together;
one that still collides at the smallest excursion is refused, naming the pair, the joints that move it and
what to change.

A joint whose home is at or next to one end of its range (a gripper's slide closed at 0 of 0..4 cm, as Menagerie
writes them without a keyframe; a knee straight at its stop) has no room around home: it moves to the side that
has room only (:func:`sides`), its shape folded there, twice the amplitude of a joint moving both ways.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.sim.scene import Contact, Scene

REVOLUTE_AMPLITUDE = 0.6  # radians, before clipping to the joint range
PRISMATIC_FRACTION = 0.4  # of the half range
SHRINK = 0.8
MAX_SHRINKS = 12
MIN_SCALE = SHRINK ** (MAX_SHRINKS - 1)  # the smallest excursion tried, as a share of the full one
PENETRATION = 1e-4  # metres: interpenetration deeper than this is a contact
HOME_GAP = 1e-3  # metres: bodies closer than this at home rest on each other
ONE_SIDED = 0.1  # a joint whose room on one side of home is below this share of the other's moves one way only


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


def sides(scene: Scene) -> np.ndarray:
    """Per joint (J,) the way it moves from home: 0 both ways, +1 up or -1 down only (module docstring)."""
    out = np.zeros(len(scene.joints))
    for i, j in enumerate(scene.joints):
        down, up = scene.home[i] - j.range[0], j.range[1] - scene.home[i]
        if min(down, up) < ONE_SIDED * max(down, up):
            out[i] = 1.0 if up > down else -1.0
    return out


def room(scene: Scene) -> np.ndarray:
    """Per joint (J,) how far it can move from home the way(s) it moves (:func:`sides`), inside its range."""
    side = sides(scene)
    out = np.empty(len(scene.joints))
    for i, j in enumerate(scene.joints):
        down, up = scene.home[i] - j.range[0], j.range[1] - scene.home[i]
        out[i] = max(0.0, min(down, up) if side[i] == 0 else up if side[i] > 0 else down)
    return out


def reach(home: float, amplitude: float, side: float) -> tuple[float, float]:
    """The lowest and highest value of a joint at ``home`` moving ``amplitude`` the way ``side`` says."""
    if side == 0:
        return home - amplitude, home + amplitude
    return min(home, home + side * amplitude), max(home, home + side * amplitude)


def _amplitudes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Per joint the largest excursion from home (:func:`sides`) that stays in range, and the home pose."""
    wide = np.where(sides(scene) == 0, 1.0, 2.0)
    wanted = [
        REVOLUTE_AMPLITUDE if j.type == "revolute" else PRISMATIC_FRACTION * np.ptp(j.range) / 2 for j in scene.joints
    ]
    return scene.home, np.minimum(wide * np.array(wanted), room(scene))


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


def excused_pairs(scene: Scene) -> frozenset[tuple[str, str]]:
    """Body pairs (sorted names) whose contacts the excitation keeps: those closer than ``HOME_GAP`` at home,
    and each joint's parent body (not the world body) with every body of the joint's child link."""
    scene.set_qpos(scene.home)
    pairs = {tuple(sorted(c.bodies)) for c in scene.contacts(HOME_GAP)}
    world = scene.body_names[0]
    for j in scene.joints:
        if j.parent_body != world:
            link = scene.links[scene.body_names.index(j.child_body)]
            pairs |= {
                tuple(sorted((j.parent_body, b)))
                for b, lk in zip(scene.body_names, scene.links, strict=True)
                if lk == link
            }
    return frozenset((a, b) for a, b in pairs)


def new_contacts(scene: Scene, q: np.ndarray, excused: frozenset[tuple[str, str]]) -> list[Contact]:
    """Interpenetrations (deeper than ``PENETRATION``) at joint values ``q`` (J,) between bodies not excused."""
    scene.set_qpos(q)
    return [c for c in scene.contacts(-PENETRATION) if tuple(sorted(c.bodies)) not in excused]


def moving_joints(scene: Scene, a: str, b: str) -> list[int]:
    """Indices of the joints that move body ``a`` relative to body ``b`` (the joints on the tree path between them)."""
    m = scene.model
    child = {scene.body_names.index(j.child_body): i for i, j in enumerate(scene.joints)}

    def above(body: int) -> set[int]:
        out = set()
        while body != 0:
            if body in child:
                out.add(child[body])
            body = int(m.body_parentid[body])
        return out

    return sorted(above(scene.body_names.index(a)) ^ above(scene.body_names.index(b)))


def generate(
    scene: Scene,
    spec: TrajectorySpec,
    frames: int,
    rng: np.random.Generator,
    acceptable: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """Joint values (T, J) in ``scene.joints`` order: the kind's shape at the default amplitudes, through
    :func:`excursion`."""
    if frames <= 0:
        raise TrajectoryError(f"frames must be > 0, got {frames}")
    _, amp = _amplitudes(scene)
    return excursion(scene, _shape(spec, [j.name for j in scene.joints], frames, rng), amp, acceptable)


def excursion(
    scene: Scene,
    shape: np.ndarray,
    amplitudes: np.ndarray,
    acceptable: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """Joint values (T, J) ``home + s * amplitudes * shape`` (``shape`` (T, J) in [-1, 1], folded to the side a
    joint moves to where it moves one way, :func:`sides`; ``amplitudes`` (J,) rad or m) for the largest ``s`` in
    1, 0.8, ..., ``MIN_SCALE`` at which no frame has a new contact and
    ``acceptable(q)`` (a per-frame check such as the rig's view) holds where given. Raises
    :class:`TrajectoryError` when none does, naming the colliding pair and the joints that move it."""
    home, side = scene.home, sides(scene)
    shape = np.where(side == 0, shape, side * np.abs(shape))
    excused = excused_pairs(scene)
    scale = 1.0
    for _ in range(MAX_SHRINKS):
        q = home + scale * amplitudes * shape
        hits: list[Contact] = []
        for qk in q:
            hits = new_contacts(scene, qk, excused)
            if hits or (acceptable is not None and not acceptable(qk)):
                break
        else:
            return q
        scale *= SHRINK
    if not hits:
        raise TrajectoryError("no excursion around the home pose passes the per-frame check (links in view)")
    raise TrajectoryError(_refusal(scene, hits[0], moving_joints(scene, *hits[0].bodies)))


def _refusal(scene: Scene, hit: Contact, culprits: list[int]) -> str:
    a, b = hit.bodies
    names = ", ".join(scene.joints[i].name for i in culprits)
    return (
        f"no collision-free excitation: bodies {a!r} and {b!r} (geoms {hit.geoms[0]!r}, {hit.geoms[1]!r}) "
        f"interpenetrate by {hit.depth * 1000:.1f} mm even at {MIN_SCALE:.0%} of the excursion of joint(s) {names}; "
        f"give them room around the home pose (the 'home' keyframe, joint ranges, geom sizes) or exclude the pair "
        f'with <contact><exclude body1="{a}" body2="{b}"/></contact>'
    )
