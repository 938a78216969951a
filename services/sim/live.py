"""The live simulator's mechanism, no bus in it: joint commands checked against the scene's joints
(:func:`check_command`), and the mechanism moved toward its targets in time (:class:`Mechanism`): by the MJCF's
position actuators where it has them (MuJoCo's dynamics), kinematically elsewhere (at up to a speed limit), or
along a trajectory played back and forth until the first command.

Joint values are the scene's own (radians, metres), in ``scene.joints`` order; a target is always within its
joint's range, and so is every position the mechanism takes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from services.sim.scene import JointInfo, Scene


class CommandRefused(ValueError):
    """A joint command the mechanism does not take; the message names the problem. Nothing moved."""


@dataclass(frozen=True)
class Speeds:
    """The kinematic joints' speed limits: revolute rad/s, prismatic m/s."""

    revolute: float = 1.0
    prismatic: float = 0.25


def check_command(positions: Mapping[str, object], joints: Sequence[JointInfo]) -> dict[int, float]:
    """The targets of ``positions`` (joint name -> value) by joint index, all checked before any is taken: every
    name one of ``joints``, every value a finite number (not a boolean) within its joint's range. Raises
    :class:`CommandRefused` naming the first problem."""
    index = {j.name: i for i, j in enumerate(joints)}
    out: dict[int, float] = {}
    for name, value in positions.items():
        if name not in index:
            raise CommandRefused(f"unknown joint {name!r}: the mechanism has {sorted(index)}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise CommandRefused(f"joint {name!r}: the target must be a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise CommandRefused(f"joint {name!r}: the target must be finite, got {value}")
        joint = joints[index[name]]
        lo, hi = joint.range
        if not lo <= value <= hi:
            unit = "rad" if joint.type == "revolute" else "m"
            raise CommandRefused(f"joint {name!r}: target {value:.6g} is outside its range [{lo:.6g}, {hi:.6g}] {unit}")
        out[index[name]] = float(value)
    return out


def position_actuators(model: mujoco.MjModel, joints: Sequence[JointInfo]) -> dict[int, int]:
    """Joint index -> the actuator that servos its position: a joint transmission with position feedback (a
    ``<position>`` actuator: bias ``-kp * q``). Other actuators (motors, velocity servos) leave a joint kinematic."""
    by_qpos = {j.qpos_index: i for i, j in enumerate(joints)}
    out = {}
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_biasprm[a, 1] >= 0:
            continue
        i = by_qpos.get(int(model.jnt_qposadr[model.actuator_trnid[a, 0]]))
        if i is not None:
            out[i] = a
    return out


class Mechanism:
    """The scene's joints moving in time. ``trajectory`` (T, J), played back and forth at ``fps``, moves it until
    the first :meth:`command`; then it follows its targets: actuated joints through ``mj_step`` (the kinematic
    ones held at their values meanwhile), kinematic joints at up to ``speeds``. Not thread-safe: one caller."""

    def __init__(
        self, scene: Scene, trajectory: np.ndarray | None = None, fps: float = 10.0, speeds: Speeds = Speeds()
    ) -> None:
        self.scene = scene
        self.joints = scene.joints
        self.lo = np.array([j.range[0] for j in self.joints])
        self.hi = np.array([j.range[1] for j in self.joints])
        self.actuators = position_actuators(scene.model, self.joints)
        self._qadr = np.array([j.qpos_index for j in self.joints], int)
        self._dofadr = np.array([scene.model.jnt_dofadr[scene.model.joint(j.name).id] for j in self.joints], int)
        self._speed = np.array([speeds.revolute if j.type == "revolute" else speeds.prismatic for j in self.joints])
        self._trajectory = None if trajectory is None or len(trajectory) < 2 else np.clip(trajectory, self.lo, self.hi)
        self._fps = fps
        self._time = 0.0
        self.positions = np.clip(scene.home if self._trajectory is None else self._trajectory[0], self.lo, self.hi)
        self.targets = self.positions.copy()
        scene.set_qpos(self.positions)

    @property
    def mode(self) -> Literal["trajectory", "commanded"]:
        return "trajectory" if self._trajectory is not None else "commanded"

    @property
    def driven(self) -> list[str]:
        return ["actuator" if i in self.actuators else "kinematic" for i in range(len(self.joints))]

    def command(self, targets: Mapping[int, float]) -> None:
        """Take checked targets (:func:`check_command`); the first ends the trajectory where it stands."""
        if self._trajectory is not None:
            self._trajectory = None
            self.targets = self.positions.copy()
        for i, v in targets.items():
            self.targets[i] = float(np.clip(v, self.lo[i], self.hi[i]))

    def advance(self, dt: float) -> np.ndarray:
        """Move ``dt`` seconds on; returns the positions (J,) the scene now stands at."""
        dt = max(float(dt), 0.0)
        self._time += dt
        if self._trajectory is not None:
            q = self._trajectory[_back_and_forth(self._time * self._fps, len(self._trajectory))]
        else:
            step = np.clip(self.targets - self.positions, -self._speed * dt, self._speed * dt)
            q = self.positions + step
            if self.actuators:
                q = self._dynamics(q, dt)
        self.positions = np.clip(q, self.lo, self.hi)
        self.scene.set_qpos(self.positions)
        return self.positions.copy()

    def _dynamics(self, kinematic: np.ndarray, dt: float) -> np.ndarray:
        """MuJoCo's steps over ``dt`` with the position actuators at their targets and the kinematic joints held
        at ``kinematic``; the joint values (J,) after."""
        m, d = self.scene.model, self.scene.data
        held = [i for i in range(len(self.joints)) if i not in self.actuators]
        for i, a in self.actuators.items():
            d.ctrl[a] = self.targets[i]
        for _ in range(max(1, round(dt / m.opt.timestep))):
            d.qpos[self._qadr[held]] = kinematic[held]
            d.qvel[self._dofadr[held]] = 0.0
            mujoco.mj_step(m, d)
        q = d.qpos[self._qadr].copy()
        q[held] = kinematic[held]
        return q


def _back_and_forth(t: float, n: int) -> int:
    """The frame of a trajectory of ``n`` frames at (fractional) frame count ``t``, played forth, then back."""
    k = int(t) % (2 * (n - 1))
    return k if k < n else 2 * (n - 1) - k
