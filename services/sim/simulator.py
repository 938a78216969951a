"""The simulator core: a scene, its rig, a trajectory and the sensor models, producing frame sets. Used by the
recorder (``obik sim record``) and by the sim service (frames on the bus)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.sim import excitation, noise, rigs, trajectories
from services.sim.render import RigRenderer, Views
from services.sim.scene import Scene, SceneError, build_scene, mjcf_cameras
from services.sim.visibility import LinkView, link_views
from shared.dataset import depth_to_mm
from shared.rig import Camera, RigError, load_rig

FPS = 30.0
ENVELOPE_SEEDS = 4  # multisines whose excursions the default rig holds, beside a sequential sweep
PLAN_ROUNDS = 3


def texture_rng(mjcf: Path | None) -> np.random.Generator:
    """The generator of a scene's generated textures, seeded by the MJCF's bytes (not the run's seed): every
    recording of a mechanism shows it with the same look, as a real one has, so a model learned from one
    recording follows its keypoints in another."""
    try:
        data = Path(mjcf).read_bytes() if mjcf is not None else b""
    except OSError:  # loading the scene says what is wrong with the file
        data = str(mjcf).encode()
    return np.random.default_rng(int.from_bytes(hashlib.sha256(data).digest()[:8], "little"))


@dataclass(frozen=True)
class SimConfig:
    """What to simulate. ``mjcf`` None: the built-in arm; ``rig`` None: a rig fitted to the mechanism, or with
    ``mjcf_cameras`` the MJCF's own fixed world cameras (the cameras of a model written for rendering rarely see
    a mechanism from enough sides). ``texture``: give untextured geoms of a user MJCF generated materials."""

    mjcf: Path | None = None
    rig: Path | None = None
    mjcf_cameras: bool = False
    trajectory: str = "multisine"
    frames: int = 120
    seed: int = 0
    width: int = 640
    height: int = 480
    depth_noise: str = "default"
    rgb_noise: float = 0.0
    shadows: bool = False
    reflections: bool = False  # the MJCF's reflective materials mirror the scene (off: phantom moving keypoints)
    texture: bool = True


@dataclass(frozen=True)
class Frame:
    """One timestep of every camera: ``rgb`` (C, H, W, 3) uint8, ``depth_mm`` (C, H, W) uint16 (0 = invalid)."""

    index: int
    rgb: np.ndarray
    depth_mm: np.ndarray


def plan_default_rig(scene: Scene, width: int, height: int) -> tuple[list[Camera], np.ndarray]:
    """The default rig and the amplitudes (J,) rad or m fitted to each other: the rig holds the mechanism over
    an envelope of the excitation (a sequential sweep and ``ENVELOPE_SEEDS`` multisines at those amplitudes),
    and the amplitudes move every joint's bodies by the target pixels in that rig (a few rounds, the rig fitted
    last). Depends on the scene and the image size only."""
    shapes = [excitation.unit_shape(scene, trajectories.TrajectorySpec("sequential"), 120, np.random.default_rng(0))]
    for seed in range(ENVELOPE_SEEDS):
        rng = np.random.default_rng(seed)
        shapes.append(excitation.unit_shape(scene, trajectories.TrajectorySpec("multisine"), 90, rng))
    envelope = np.concatenate(shapes)
    amplitudes = excitation.default_amplitudes(scene)
    for _ in range(PLAN_ROUNDS):
        cameras = rigs.default_rig(scene, scene.home + amplitudes * envelope, width, height)
        chosen = excitation.choose_amplitudes(scene, cameras)
        if np.allclose(chosen, amplitudes, rtol=0.02, atol=1e-6):
            return cameras, amplitudes
        amplitudes = chosen
    return rigs.default_rig(scene, scene.home + amplitudes * envelope, width, height), amplitudes


class Simulation:
    """A prepared simulation: the scene with its cameras and a collision-free trajectory ``qpos`` (T, J)."""

    def __init__(
        self,
        scene: Scene,
        cameras: list[Camera],
        qpos: np.ndarray,
        config: SimConfig,
        motions: Sequence[excitation.JointMotion] = (),
        unused_cameras: Sequence[str] = (),
    ) -> None:
        self.scene = scene
        self.cameras = cameras
        self.qpos = qpos
        self.config = config
        self.motions = tuple(motions)  # how far each joint moved over qpos, in rad or m and in pixels
        self.unused_cameras = tuple(unused_cameras)  # the MJCF's fixed cameras that a fitted rig replaced

    @classmethod
    def prepare(cls, config: SimConfig) -> Simulation:
        """Build the scene, choose the rig and the per-joint amplitudes, and generate the trajectory; raises a
        ``ValueError`` subclass (SceneError, RigError, TrajectoryError) that names the problem.

        Without ``config.rig`` or ``config.mjcf_cameras``, the rig and the amplitudes are fitted to each other
        (:func:`plan_default_rig`); otherwise the amplitudes are chosen for the given cameras. Both depend on the
        scene and the image size only, so every recording of a scene shares its rig and amplitudes."""
        if config.frames <= 0:
            raise trajectories.TrajectoryError(f"frames must be > 0, got {config.frames}")
        texture = config.texture and config.mjcf is not None
        scene = build_scene(config.mjcf, None, texture=texture, rng=texture_rng(config.mjcf))
        if not scene.joints:
            raise SceneError("the MJCF has no hinge or slide joints: nothing can move")
        spec = trajectories.TrajectorySpec.parse(config.trajectory, [j.name for j in scene.joints])
        own = mjcf_cameras(scene.model, config.width, config.height)
        own_cameras = config.mjcf_cameras and config.rig is None
        if own_cameras and not own:
            moving = [scene.model.camera(i).name for i in range(scene.model.ncam)]  # all named (load_spec)
            raise RigError(
                "the MJCF has no fixed world camera"
                + (f" ({', '.join(moving)}: moving with a body or following one)" if moving else "")
                + ": record without its cameras for a rig fitted to the mechanism, or give a rig"
            )
        cameras = load_rig(config.rig) if config.rig else own if own_cameras else []
        unused = [] if config.rig or own_cameras else [c.id for c in own]
        if cameras:
            amplitudes = excitation.choose_amplitudes(scene, cameras)
        else:
            cameras, amplitudes = plan_default_rig(scene, config.width, config.height)

        def in_view(_q: np.ndarray) -> bool:
            return rigs.links_in_view(scene, cameras)

        shape = excitation.unit_shape(scene, spec, config.frames, np.random.default_rng(config.seed))
        qpos = trajectories.excursion(scene, shape, amplitudes, in_view)
        motions = excitation.motions(scene, cameras, qpos)
        rendered = build_scene(
            config.mjcf, None if own_cameras else cameras, texture=texture, rng=texture_rng(config.mjcf)
        )
        if rigs.add_lights(rendered.spec):
            rendered = Scene(rendered.spec)
        return cls(rendered, cameras, qpos, config, motions, unused)

    def frames(self, qpos: np.ndarray | None = None, seed_offset: int = 0) -> Iterator[Frame]:
        """Render the frames of ``qpos`` (default: the trajectory) with the configured sensor noise. Runs in the
        calling thread (the renderer's GL context belongs to it)."""
        qpos = self.qpos if qpos is None else qpos
        rng = self.noise_rng(seed_offset)
        renderer = self.renderer()
        try:
            for k, q in enumerate(qpos):
                self.scene.set_qpos(q)
                yield self.sensed(k, renderer.render(), rng)
        finally:
            renderer.close()

    def link_views(self) -> dict[str, LinkView]:
        """Per moving link, its pixels in the view that shows the most of it in the trajectory's first frame and
        their depth (:func:`services.sim.visibility.link_views`). Renders in the calling thread."""
        renderer = self.renderer()
        try:
            self.scene.set_qpos(self.qpos[0])
            views = renderer.render(segmentation=True, depth=True)
        finally:
            renderer.close()
        assert views.body is not None
        return link_views(views.body, views.depth, self.scene.links)

    def renderer(self) -> RigRenderer:
        """A renderer of the rig (close it); it belongs to the calling thread."""
        return RigRenderer(self.scene, self.cameras, shadows=self.config.shadows, reflections=self.config.reflections)

    def render(self, renderer: RigRenderer, index: int, rng: np.random.Generator) -> Frame:
        """Frame ``index``: the scene as it stands, rendered with the configured sensor noise."""
        return self.sensed(index, renderer.render(), rng)

    def noise_rng(self, seed_offset: int = 0) -> np.random.Generator:
        """The generator of the sensor noise of a run of frames (:meth:`sensed` draws from it in frame order)."""
        return np.random.default_rng([self.config.seed, 1 + seed_offset])

    def sensed(self, k: int, views: Views, rng: np.random.Generator) -> Frame:
        """Frame ``k`` as the sensors give it: rendered ``views`` with the configured noise from ``rng`` (the
        frames of a run in order, so that a run's noise is the same however it is rendered)."""
        rgb = np.stack([noise.noisy_rgb(im, self.config.rgb_noise, rng) for im in views.rgb])
        if self.config.depth_noise == "default":
            depth = [noise.noisy_depth(d, c.K, rng) for d, c in zip(views.depth, self.cameras, strict=True)]
        else:
            depth = list(views.depth)
        return Frame(k, rgb, np.stack([depth_to_mm(d) for d in depth]))
