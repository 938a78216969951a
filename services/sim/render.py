"""Offscreen rendering of a scene's rig cameras: RGB, depth and per-pixel body ids.

Set ``MUJOCO_GL=egl`` (or ``osmesa``) before MuJoCo is imported. An EGL context belongs to the thread that made
it: create and use a :class:`RigRenderer` in one thread.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from services.sim.scene import Scene
from shared.rig import Camera


@dataclass(frozen=True)
class Views:
    """One timestep of every camera. ``rgb``: (C, H, W, 3) uint8; ``depth``: (C, H, W) float32 z-depth metres,
    0 where nothing was hit; ``body``: (C, H, W) int32 MuJoCo body id, -1 for background (only when asked)."""

    rgb: np.ndarray
    depth: np.ndarray
    body: np.ndarray | None


class RigRenderer:
    """Renders the named rig cameras of ``scene``; all cameras must share one image size. Without ``shadows``
    and ``reflections``: a reflective floor (dm_control's and Menagerie's scenes have one) mirrors the moving
    links, and its keypoints move with them on the floor's depth, phantom bodies to learn. Sites are not drawn
    (a tool frame's marker would be a surface of no body)."""

    def __init__(
        self, scene: Scene, cameras: Sequence[Camera], *, shadows: bool = False, reflections: bool = False
    ) -> None:
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) != 1:
            raise ValueError(f"all cameras must share one image size, got {sorted(sizes)}")
        ((self.width, self.height),) = sizes
        self.scene = scene
        self.camera_ids = [c.id for c in cameras]
        self._cam_index = [scene.model.camera(c.id).id for c in cameras]
        frame = scene.model.vis.global_  # the offscreen buffer at least the image size (dm_control's are 640x480)
        frame.offwidth, frame.offheight = max(frame.offwidth, self.width), max(frame.offheight, self.height)
        self._renderer = mujoco.Renderer(scene.model, self.height, self.width)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflections
        self._far = 0.99 * scene.model.vis.map.zfar * scene.model.stat.extent
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # sites are markers for the modeller: a camera sees none

    def close(self) -> None:
        self._renderer.close()

    def render(self, *, segmentation: bool = False, depth: bool = True) -> Views:
        """Views of the scene's current configuration (see :meth:`Scene.set_qpos`)."""
        r, m, d = self._renderer, self.scene.model, self.scene.data
        n = len(self._cam_index)
        rgb = np.empty((n, self.height, self.width, 3), np.uint8)
        dep = np.zeros((n, self.height, self.width), np.float32)
        body = np.empty((n, self.height, self.width), np.int32) if segmentation else None
        for i, cam in enumerate(self._cam_index):
            r.update_scene(d, cam, scene_option=self._option)
            r.render(out=rgb[i])
            if depth:
                r.enable_depth_rendering()
                r.render(out=dep[i])
                r.disable_depth_rendering()
            if body is not None:
                r.enable_segmentation_rendering()
                seg = r.render()
                r.disable_segmentation_rendering()
                is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
                body[i] = np.where(is_geom, m.geom_bodyid[np.clip(seg[..., 0], 0, None)], -1)
        dep[dep >= self._far] = 0.0
        return Views(rgb, dep, body)
