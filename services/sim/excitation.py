"""Excitation amplitudes that make every joint observable in the rig's images, and the report of how much each
joint moved.

A joint's pixel travel between two values ``a`` and ``b``: with every other joint at home, the points of the
bodies it moves (the box corners of their geoms, see :func:`services.sim.rigs.geom_corners`) are projected into
every camera at ``a`` and at ``b``; per camera the median over the points of their pixel displacement, then the
median over the cameras. Each joint gets the smallest amplitude around home whose travel from ``home - A`` to
``home + A`` (from home to ``home + A`` or ``home - A`` for a joint that moves one way only,
:func:`services.sim.trajectories.sides`) reaches ``TARGET_PX`` (per 480 image rows), never below the
trajectory's default amplitude and never beyond the joint's range or ``REVOLUTE_MAX`` / ``PRISMATIC_MAX`` of its
half range (twice that one way).

Trajectories keep the shapes of :mod:`services.sim.trajectories` (:func:`unit_shape`), so a joint moving both ways
whose excursion happens to keep to one side of home travels about half of what its amplitude was chosen for (the
report says what it did); :func:`services.sim.trajectories.excursion` turns shape and amplitudes into joint values free of new
contacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.sim import trajectories
from services.sim.rigs import geom_corners
from services.sim.scene import Scene
from shared.geometry import world_to_pixel
from shared.rig import Camera

TARGET_PX = 25.0  # wanted travel of a joint's moved points, pixels per 480 image rows
WARN_PX = 12.0  # below this (per 480 rows) a joint is reported as too weakly excited to learn
REVOLUTE_MAX = 1.2  # radians
PRISMATIC_MAX = 0.8  # fraction of the half range


@dataclass(frozen=True)
class JointMotion:
    """How far one joint moved over a trajectory: ``low``/``high`` its extreme values (rad or m), ``travel_px``
    the pixel travel between them (module docstring), ``warn_px`` the travel below which it is too weak."""

    name: str
    type: str  # "revolute" | "prismatic"
    low: float
    high: float
    travel_px: float
    warn_px: float

    @property
    def weak(self) -> bool:
        return self.travel_px < self.warn_px

    def describe(self) -> str:
        unit = "rad" if self.type == "revolute" else "m"
        line = (
            f"{self.name} ({self.type}): {self.low:+.3f} .. {self.high:+.3f} {unit} "
            f"(range {self.high - self.low:.3f} {unit}), {self.travel_px:.1f} px"
        )
        if self.weak:
            line += f"  WARNING: below the {self.warn_px:.0f} px learning needs; this joint may not be found"
        return line


def moved_geoms(scene: Scene, joint: int) -> list[int]:
    """Geoms of the bodies that joint ``joint`` (index into ``scene.joints``) moves: its child body's subtree."""
    m = scene.model
    child = scene.body_names.index(scene.joints[joint].child_body)
    moved = {child}
    for b in range(child + 1, m.nbody):  # MuJoCo orders bodies depth-first: descendants follow their parent
        if int(m.body_parentid[b]) in moved:
            moved.add(b)
    return [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in moved]


def _moved_points(scene: Scene, joint: int, value: float) -> np.ndarray:
    q = scene.home.copy()
    q[joint] = value
    scene.set_qpos(q)
    geoms = moved_geoms(scene, joint)
    if geoms:
        return geom_corners(scene, geoms)
    return scene.data.xpos[[scene.body_names.index(scene.joints[joint].child_body)]].copy()


def travel_px(scene: Scene, cameras: Sequence[Camera], joint: int, a: float, b: float) -> float:
    """Pixel travel (module docstring) of joint ``joint`` between values ``a`` and ``b`` (rad or m), in the
    cameras' own pixels. Points behind a camera do not count; leaves the scene at home."""
    pa, pb = _moved_points(scene, joint, a), _moved_points(scene, joint, b)
    scene.set_qpos(scene.home)
    per_camera = []
    for cam in cameras:
        ua, za = world_to_pixel(cam.K, cam.T_world_cam, pa)
        ub, zb = world_to_pixel(cam.K, cam.T_world_cam, pb)
        ok = (za > 0) & (zb > 0)
        per_camera.append(float(np.median(np.linalg.norm(ua[ok] - ub[ok], axis=1))) if ok.any() else 0.0)
    return float(np.median(per_camera)) if per_camera else 0.0


def amplitude_limits(scene: Scene) -> np.ndarray:
    """Largest amplitude (J,) per joint: inside its range the way(s) it moves, at most ``REVOLUTE_MAX`` rad or
    ``PRISMATIC_MAX`` of the half range (twice that for a joint moving one way)."""
    wide = np.where(trajectories.sides(scene) == 0, 1.0, 2.0)
    cap = [REVOLUTE_MAX if j.type == "revolute" else PRISMATIC_MAX * np.ptp(j.range) / 2 for j in scene.joints]
    return np.minimum(wide * np.array(cap), trajectories.room(scene))


def default_amplitudes(scene: Scene) -> np.ndarray:
    """The trajectories' own amplitudes (J,): ``REVOLUTE_AMPLITUDE`` rad or ``PRISMATIC_FRACTION`` of the half
    range (twice that for a joint moving one way), inside :func:`amplitude_limits`."""
    wide = np.where(trajectories.sides(scene) == 0, 1.0, 2.0)
    wanted = [
        trajectories.REVOLUTE_AMPLITUDE
        if j.type == "revolute"
        else trajectories.PRISMATIC_FRACTION * np.ptp(j.range) / 2
        for j in scene.joints
    ]
    return np.minimum(wide * np.array(wanted), amplitude_limits(scene))


def target_px(cameras: Sequence[Camera], per_480: float = TARGET_PX) -> float:
    """A travel given per 480 image rows, in the pixels of the rig's (first) camera."""
    return per_480 * (cameras[0].height / 480.0 if cameras else 1.0)


def choose_amplitudes(scene: Scene, cameras: Sequence[Camera], per_480: float = TARGET_PX) -> np.ndarray:
    """Amplitudes (J,) rad or m (module docstring): per joint the smallest one in [default, limit] whose
    travel over its reach (:func:`services.sim.trajectories.reach`) reaches the target, the limit where none
    does."""
    floor, limit = default_amplitudes(scene), amplitude_limits(scene)
    target = target_px(cameras, per_480)
    home, side = scene.home, trajectories.sides(scene)
    out = floor.copy()
    for j in range(len(scene.joints)):

        def travel(a: float, j: int = j) -> float:
            return travel_px(scene, cameras, j, *trajectories.reach(home[j], a, side[j]))

        if limit[j] <= floor[j] or travel(floor[j]) >= target:
            continue
        if travel(limit[j]) <= target:
            out[j] = limit[j]
            continue
        lo, hi = floor[j], limit[j]
        for _ in range(20):
            mid = (lo + hi) / 2
            lo, hi = (lo, mid) if travel(mid) >= target else (mid, hi)
        out[j] = hi
    return out


def unit_shape(scene: Scene, spec: trajectories.TrajectorySpec, frames: int, rng: np.random.Generator) -> np.ndarray:
    """The trajectory kind's excursions (T, J) around home, each joint's scaled to a largest magnitude of 1 (0 for
    joints it holds); starts at 0. Raises what :func:`services.sim.trajectories.generate` raises."""
    q = trajectories.generate(scene, spec, frames, rng) - scene.home
    peak = np.abs(q).max(0)
    return np.divide(q, peak, out=np.zeros_like(q), where=peak > 1e-12)


def motions(scene: Scene, cameras: Sequence[Camera], qpos: np.ndarray) -> list[JointMotion]:
    """How far each joint moved over ``qpos`` (T, J): its extremes and their pixel travel in ``cameras``."""
    low, high = qpos.min(0), qpos.max(0)
    warn = target_px(cameras, WARN_PX)
    return [
        JointMotion(j.name, j.type, float(low[i]), float(high[i]), travel_px(scene, cameras, i, low[i], high[i]), warn)
        for i, j in enumerate(scene.joints)
    ]
