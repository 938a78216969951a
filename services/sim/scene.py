"""Scenes: the built-in UR5-class arm or a user MJCF, with the rig's cameras added, ready for kinematic
playback (set qpos, forward kinematics; no dynamics).

MuJoCo cameras look along -z with y up (OpenGL); rig cameras use OpenCV axes. The conversion
``R_world_cam(OpenCV) = R_world_cam(MuJoCo) @ diag(1, -1, -1)`` happens here and nowhere else, as does MuJoCo's
``[w, x, y, z]`` quaternion order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from services.sim.textures import add_generated_textures
from services.sim.visibility import multi_joint_bodies, unseen_links
from shared.geometry import intrinsics_from_fovy, make_transform
from shared.rig import Camera

FLIP_YZ = np.diag([1.0, -1.0, -1.0])
SUPPORTED_JOINTS = {mujoco.mjtJoint.mjJNT_HINGE: "revolute", mujoco.mjtJoint.mjJNT_SLIDE: "prismatic"}
MAX_RENDER_SIZE = 4096


class SceneError(ValueError):
    """An MJCF or rig that the simulator cannot use; the message names the problem."""


@dataclass(frozen=True)
class JointInfo:
    """A 1-DoF joint. ``parent_body``/``child_body``: MuJoCo body names; ``range``: (lo, hi) radians or metres."""

    name: str
    type: str  # "revolute" | "prismatic"
    qpos_index: int
    parent_body: str
    child_body: str
    range: tuple[float, float]


def builtin_mjcf() -> Path:
    return Path(str(resources.files("services.sim") / "assets" / "ur5.xml"))


def zoo_names() -> list[str]:
    """Names of the zoo's mechanisms (MJCF files under ``assets/zoo``), sorted."""
    return sorted(p.stem for p in _zoo_dir().glob("*.xml"))


def zoo_mjcf(name: str) -> Path:
    """The MJCF file of zoo mechanism ``name``; raises :class:`SceneError` naming the known ones."""
    if name not in zoo_names():
        raise SceneError(f"no zoo mechanism {name!r}: the zoo has {', '.join(zoo_names())}")
    return _zoo_dir() / f"{name}.xml"


def _zoo_dir() -> Path:
    return Path(str(resources.files("services.sim") / "assets" / "zoo"))


def load_spec(mjcf: Path | None) -> mujoco.MjSpec:
    """The MjSpec of ``mjcf`` (or the built-in arm); raises :class:`SceneError` for a missing or invalid file."""
    path = builtin_mjcf() if mjcf is None else Path(mjcf)
    if not path.is_file():
        raise SceneError(f"MJCF file {path} does not exist")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        _absolute_asset_dirs(spec, path)
        _name_cameras(spec)
        spec.compile()
    except ValueError as exc:
        raise SceneError(f"invalid MJCF {path}: {mujoco_message(exc)}") from exc
    return spec


def mujoco_message(exc: Exception) -> str:
    """MuJoCo's error on one line: what is wrong, and the element and line it is at (its second line)."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _name_cameras(spec: mujoco.MjSpec) -> None:
    """Unnamed cameras named ``camera<index>`` (unless taken): a camera is rendered and listed by its name."""
    taken = {c.name for c in spec.cameras}
    for i, cam in enumerate(spec.cameras):
        if not cam.name:
            cam.name = next(n for n in (f"camera{i}", *(f"camera{i}_{k}" for k in range(1, 100))) if n not in taken)
            taken.add(cam.name)


def _absolute_asset_dirs(spec: mujoco.MjSpec, path: Path) -> None:
    """Mesh and texture directories made absolute (relative ones are the MJCF file's): the scene written beside
    a recording (``scene.xml``) then finds the same files."""
    base = Path(spec.modelfiledir or path.parent).resolve()
    for attr in ("meshdir", "texturedir"):
        setattr(spec, attr, str(base / getattr(spec, attr)))


def add_cameras(spec: mujoco.MjSpec, cameras: Sequence[Camera]) -> None:
    """Add fixed world cameras named by camera id. The simulator renders pinhole cameras with square pixels and
    the principal point at the image centre; other intrinsics are refused."""
    for cam in cameras:
        fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        if abs(fx - fy) > 1e-3 * fy or abs(cx - (cam.width - 1) / 2) > 0.5 or abs(cy - (cam.height - 1) / 2) > 0.5:
            raise SceneError(
                f"camera {cam.id}: the simulator renders square pixels with a centred principal point "
                f"(fx = fy, cx = {(cam.width - 1) / 2}, cy = {(cam.height - 1) / 2}); got fx={fx}, fy={fy}, cx={cx}, cy={cy}"
            )
        if max(cam.width, cam.height) > MAX_RENDER_SIZE:
            raise SceneError(f"camera {cam.id}: {cam.width}x{cam.height} exceeds {MAX_RENDER_SIZE} pixels")
        R_mj = cam.T_world_cam[:3, :3] @ FLIP_YZ
        quat_xyzw = Rotation.from_matrix(R_mj).as_quat()
        spec.worldbody.add_camera(
            name=cam.id,
            pos=cam.T_world_cam[:3, 3],
            quat=np.roll(quat_xyzw, 1),  # MuJoCo order [w, x, y, z]
            fovy=float(np.rad2deg(2 * np.arctan(cam.height / 2 / fy))),
        )


def mjcf_cameras(model: mujoco.MjModel, width: int, height: int) -> list[Camera]:
    """The model's own fixed world cameras as rig cameras of the given image size."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cams = []
    for i in range(model.ncam):
        if model.cam_bodyid[i] != 0 or model.cam_mode[i] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
            continue  # cameras that move with a body are not stationary
        name = model.camera(i).name  # every camera is named (load_spec)
        R = data.cam_xmat[i].reshape(3, 3) @ FLIP_YZ
        K = intrinsics_from_fovy(np.deg2rad(model.cam_fovy[i]), width, height)
        cams.append(Camera.create(name, width, height, K, make_transform(R, data.cam_xpos[i])))
    return cams


@dataclass(frozen=True)
class Contact:
    """Two geoms that touch: ``bodies`` and ``geoms`` by name (MuJoCo's order), ``depth`` metres (> 0:
    interpenetration, < 0: the gap between them)."""

    bodies: tuple[str, str]
    geoms: tuple[str, str]
    depth: float


class Scene:
    """A compiled model for kinematic playback. ``joints`` are its hinge and slide joints; free and ball joints
    (``held``) stay at their initial pose. ``links`` maps every body to the rigid group it moves with (the
    nearest ancestor-or-self that has a hinge or slide joint, or ``world``): what a vision system can tell
    apart."""

    def __init__(self, spec: mujoco.MjSpec) -> None:
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.body_names = [m.body(i).name or f"body{i}" for i in range(m.nbody)]
        self._moved = moved = [j for j in range(m.njnt) if mujoco.mjtJoint(m.jnt_type[j]) in SUPPORTED_JOINTS]
        self.joints = [
            JointInfo(
                name=m.joint(j).name or f"joint{j}",
                type=SUPPORTED_JOINTS[mujoco.mjtJoint(m.jnt_type[j])],
                qpos_index=int(m.jnt_qposadr[j]),
                parent_body=self.body_names[m.body_parentid[m.jnt_bodyid[j]]],
                child_body=self.body_names[m.jnt_bodyid[j]],
                range=self._joint_range(j),
            )
            for j in moved
        ]
        self.held = [  # free and ball joints: held at their initial pose (obik learns hinges and slides)
            f"{m.joint(j).name or f'joint{j}'} ({mujoco.mjtJoint(m.jnt_type[j]).name.removeprefix('mjJNT_').lower()})"
            for j in range(m.njnt)
            if j not in moved
        ]
        self._jointed = {int(m.jnt_bodyid[j]) for j in moved}
        self.links = [self.body_names[self._link_of(b)] for b in range(m.nbody)]
        self.multi_joint = multi_joint_bodies([(j.name, j.child_body) for j in self.joints])
        self.unseen_links = unseen_links(m, self.links, self._jointed, self.body_names)
        self.data.qpos[:] = self._initial_qpos()
        self.home = self._home_qpos()

    def _joint_range(self, j: int) -> tuple[float, float]:
        m = self.model
        if m.jnt_limited[j]:
            return float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])
        return (-np.pi, np.pi) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else (-0.5, 0.5)

    def _link_of(self, body: int) -> int:
        """The nearest ancestor-or-self with a hinge or slide joint (a held joint moves nothing)."""
        while body != 0 and body not in self._jointed:
            body = int(self.model.body_parentid[body])
        return body

    def _initial_qpos(self) -> np.ndarray:
        """The whole qpos (nq,) of the ``home`` keyframe, else the model's reference configuration."""
        m = self.model
        for k in range(m.nkey):
            if m.key(k).name == "home":
                return m.key_qpos[k].copy()
        return m.qpos0.copy()

    def _home_qpos(self) -> np.ndarray:
        q = self._initial_qpos()
        lo = np.array([j.range[0] for j in self.joints])
        hi = np.array([j.range[1] for j in self.joints])
        idx = [j.qpos_index for j in self.joints]
        return np.clip(q[idx], lo, hi)

    @property
    def link_names(self) -> list[str]:
        """Distinct rigid groups in body order, ``world`` (the stationary group) first."""
        return list(dict.fromkeys(self.links))

    def set_qpos(self, q: np.ndarray) -> None:
        """Joint values (J,) in ``self.joints`` order; runs forward kinematics."""
        self.data.qpos[[j.qpos_index for j in self.joints]] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def body_poses(self) -> np.ndarray:
        """``T_world_body`` (B, 4, 4) of every body at the current configuration."""
        R = self.data.xmat.reshape(-1, 3, 3)
        return make_transform(R, self.data.xpos)

    def penetrating_contacts(self, tolerance: float = 1e-4) -> list[tuple[str, str]]:
        """Pairs of bodies whose geoms interpenetrate (deeper than ``tolerance`` metres) at the current qpos."""
        return [c.bodies for c in self.contacts(-tolerance)]

    def contacts(self, within: float) -> list[Contact]:
        """Geom pairs that MuJoCo's collision filter lets collide and that are closer than ``within`` metres at
        the current qpos (negative: interpenetrating deeper than ``-within``; positive: touching or nearly)."""
        m, d = self.model, self.data
        margin = m.geom_margin.copy()
        try:
            m.geom_margin[:] = margin + max(within, 0.0)
            mujoco.mj_collision(m, d)
        finally:
            m.geom_margin[:] = margin
        out = []
        for c in d.contact[: d.ncon]:
            if c.dist < within:
                g1, g2 = int(c.geom1), int(c.geom2)
                bodies = (self.body_names[m.geom_bodyid[g1]], self.body_names[m.geom_bodyid[g2]])
                geoms = (m.geom(g1).name or f"geom{g1}", m.geom(g2).name or f"geom{g2}")
                out.append(Contact(bodies, geoms, float(-c.dist)))
        return out

    def joint_axes_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis directions (J, 3) and anchors (J, 3) of the joints in the world frame, at the current qpos."""
        return self.data.xaxis[self._moved].copy(), self.data.xanchor[self._moved].copy()

    def to_xml(self) -> str:
        return self.spec.to_xml()


def build_scene(
    mjcf: Path | None, cameras: Sequence[Camera] | None, *, texture: bool, rng: np.random.Generator
) -> Scene:
    """Load an MJCF (``None``: the built-in arm), texture it on request and add ``cameras``."""
    spec = load_spec(mjcf)
    if texture:
        add_generated_textures(spec, rng)
    if cameras:
        existing = {c.name for c in spec.cameras}
        clash = existing & {c.id for c in cameras}
        if clash:
            raise SceneError(
                f"rig camera ids clash with the MJCF's own cameras: {sorted(clash)}: rename them in the rig"
            )
        add_cameras(spec, cameras)
    try:
        scene = Scene(spec)
    except ValueError as exc:
        raise SceneError(f"cannot compile the scene: {mujoco_message(exc)}") from exc
    if not scene.joints:
        held = f" (held at their initial pose: {', '.join(scene.held)})" if scene.held else ""
        raise SceneError(f"the MJCF has no hinge or slide joint to move{held}")
    return scene
