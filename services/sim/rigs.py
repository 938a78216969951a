"""Camera rigs for the simulator: the default rig (3 cameras around the mechanism, aimed at the centre of its
workspace, like the paper's Fig. 1) and the check that a trajectory keeps every link in view."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.sim.scene import Scene
from shared.geometry import intrinsics_from_fovy, look_at, world_to_pixel
from shared.rig import Camera

DEFAULT_FOVY = np.deg2rad(50.0)
AZIMUTHS = np.deg2rad([-45.0, 75.0, 195.0])
ELEVATION = np.deg2rad(28.0)
MARGIN = 1.05


def _mechanism_geoms(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Centres (G, 3) and bounding radii (G,) of the geoms not attached to the world body itself (the floor)."""
    m, d = scene.model, scene.data
    ids = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    return d.geom_xpos[ids].copy(), m.geom_rbound[ids].copy()


def workspace(scene: Scene, qpos: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius (m) of a sphere holding the mechanism's geoms over the trajectory (T, J)."""
    samples = []
    for q in qpos[:: max(1, len(qpos) // 40)]:
        scene.set_qpos(q)
        samples.append(_mechanism_geoms(scene))
    centres = np.concatenate([c for c, _ in samples])
    radii = np.concatenate([r for _, r in samples])
    centre = ((centres - radii[:, None]).min(0) + (centres + radii[:, None]).max(0)) / 2
    return centre, float((np.linalg.norm(centres - centre, axis=1) + radii).max())


def default_rig(scene: Scene, qpos: np.ndarray, width: int, height: int) -> list[Camera]:
    """Three cameras around the workspace, elevated, all seeing all of it."""
    centre, radius = workspace(scene, qpos)
    fov = min(DEFAULT_FOVY, 2 * np.arctan(np.tan(DEFAULT_FOVY / 2) * width / height))
    distance = MARGIN * radius / np.tan(fov / 2)
    K = intrinsics_from_fovy(DEFAULT_FOVY, width, height)
    cams = []
    for i, az in enumerate(AZIMUTHS):
        direction = np.array([np.cos(az) * np.cos(ELEVATION), np.sin(az) * np.cos(ELEVATION), np.sin(ELEVATION)])
        eye = centre + distance * direction
        eye[2] = max(eye[2], 0.3)
        cams.append(Camera.create(f"cam{i}", width, height, K, look_at(eye, centre)))
    return cams


def links_in_view(scene: Scene, cameras: Sequence[Camera]) -> bool:
    """True when every moving link has a geom centre inside the image of at least one camera (current qpos)."""
    m, d = scene.model, scene.data
    for link in scene.link_names[1:]:
        geoms = [g for g in range(m.ngeom) if scene.links[m.geom_bodyid[g]] == link]
        pts = d.geom_xpos[geoms] if geoms else d.xpos[[scene.body_names.index(link)]]
        seen = False
        for cam in cameras:
            uv, z = world_to_pixel(cam.K, cam.T_world_cam, pts)
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
            seen = seen or bool(inside.any())
        if not seen:
            return False
    return True
