"""Camera rigs for the simulator: the default rig fitted to the mechanism, its lighting, and the check that a
trajectory keeps every link in view.

The default rig has three cameras spread in azimuth and elevation around the mechanism. Each one looks along its
own fixed direction at the mechanism's bounding volume over the whole excitation (every moving geom at every
sampled configuration, plus the stationary base it stands on) and stands as close as that volume allows while
staying inside the image with a margin: the mechanism fills the image in its tighter dimension, whatever its size.
A camera whose sight of the mechanism stationary geoms block (a ceiling it hangs from, walls) looks from another
direction: lower, from below, or turned about the vertical.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from services.sim.scene import Scene
from services.sim.visibility import VISIBLE_GROUP
from shared.geometry import intrinsics_from_fovy, look_at, make_transform, world_to_pixel
from shared.rig import Camera

DEFAULT_FOVY = np.deg2rad(50.0)
MIN_FOVY = np.deg2rad(15.0)
SIGHT_SAMPLES = 12  # configurations of the excitation at which a camera's sight of the mechanism is checked
CLEAR = 0.9  # the share of the moving geoms' centres a camera must see past the stationary geoms ...
BETTER = 0.05  # ... else the direction that sees the most, where it sees this much more than the nearer ones
# Other directions for a camera whose sight is blocked, nearest first: (azimuth offset, share of its elevation);
# a negative share looks from below (a mechanism hung from a ceiling).
DETOURS = [(0.0, 1.0), (0.0, 0.0), (0.0, -1.0)] + [
    (s * np.deg2rad(a), e) for a in (40.0, 80.0) for s in (1, -1) for e in (1.0, 0.0, -1.0)
]
AZIMUTHS = np.deg2rad([-45.0, 75.0, 195.0])
ELEVATIONS = np.deg2rad([22.0, 42.0, 30.0])
MARGIN = 0.08  # the volume's projection stays this fraction of the half image inside each edge
MIN_DEPTH = 0.2  # metres: no point of the volume nearer to a camera than this
MAX_SAMPLES = 240  # configurations of the excitation sampled for the volume
BASE_REACH = 0.1  # stationary geoms count as base within this fraction of the moving volume's diagonal ...
BASE_SIZE = 0.5  # ... and no larger than this fraction of it
# Lighting added to an MJCF without lights of its own (headlight values replace MuJoCo's defaults only).
HEADLIGHT = {"ambient": (0.35, 0.35, 0.35), "diffuse": (0.45, 0.45, 0.45), "specular": (0.0, 0.0, 0.0)}
MUJOCO_HEADLIGHT = {"ambient": (0.1, 0.1, 0.1), "diffuse": (0.4, 0.4, 0.4), "specular": (0.5, 0.5, 0.5)}
KEY_LIGHTS = (((-0.5, 0.5, -1.0), (0.6, 0.6, 0.6)), ((1.0, -0.5, -1.0), (0.3, 0.3, 0.3)))  # (dir, diffuse)


def geom_corners(scene: Scene, geoms: Sequence[int]) -> np.ndarray:
    """World corners (len(geoms) * 8, 3) of the geoms' bounding boxes (MuJoCo ``geom_aabb``, in each geom's
    frame) at the scene's current configuration."""
    m, d = scene.model, scene.data
    if not len(geoms):
        return np.zeros((0, 3))
    ids = np.asarray(geoms, dtype=int)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    aabb = m.geom_aabb[ids]
    local = aabb[:, None, :3] + signs[None] * aabb[:, None, 3:]  # (G, 8, 3)
    R = d.geom_xmat[ids].reshape(-1, 3, 3)
    world = np.einsum("gij,gkj->gki", R, local) + d.geom_xpos[ids][:, None]
    return world.reshape(-1, 3)


def moving_geoms(scene: Scene) -> list[int]:
    """Geoms of the bodies that move (whose rigid group is not ``world``)."""
    m = scene.model
    return [g for g in range(m.ngeom) if scene.links[m.geom_bodyid[g]] != "world"]


def base_geoms(scene: Scene, moving: np.ndarray) -> list[int]:
    """Stationary geoms near the moving volume ``moving`` (P, 3) world points: the base, rails or frame the
    mechanism stands on. Planes (the floor), geoms farther than ``BASE_REACH`` of the moving volume's diagonal
    from its box (a leg of the frame, a wall) and geoms larger than ``BASE_SIZE`` of it (a table) are left out."""
    m = scene.model
    lo, hi = moving.min(0), moving.max(0)
    diagonal = float(np.linalg.norm(hi - lo))
    reach = BASE_REACH * diagonal
    out = []
    for g in range(m.ngeom):
        if scene.links[m.geom_bodyid[g]] != "world" or m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        corners = geom_corners(scene, [g])
        gap = np.maximum(0.0, np.maximum(lo - corners.max(0), corners.min(0) - hi))
        if np.linalg.norm(gap) <= reach and np.linalg.norm(np.ptp(corners, 0)) <= BASE_SIZE * diagonal:
            out.append(g)
    return out


def mechanism_volume(scene: Scene, qpos: np.ndarray) -> np.ndarray:
    """World points (P, 3) whose hull holds the mechanism over the configurations ``qpos`` (T, J): the box
    corners of every moving geom at up to ``MAX_SAMPLES`` evenly spaced configurations, and of the base's geoms
    at the first. Leaves the scene at ``qpos[0]``."""
    geoms = moving_geoms(scene)
    if not geoms:
        raise ValueError("the scene has no moving geoms to aim cameras at")
    step = max(1, int(np.ceil(len(qpos) / MAX_SAMPLES)))
    points = []
    for q in qpos[::step]:
        scene.set_qpos(q)
        points.append(geom_corners(scene, geoms))
    scene.set_qpos(qpos[0])
    moving = np.concatenate(points)
    return np.concatenate([moving, geom_corners(scene, base_geoms(scene, moving))])


def fit_view(points: np.ndarray, direction: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """``T_world_cam`` of a camera looking along ``-direction`` (unit, world) that holds ``points`` (P, 3) inside
    the image with ``MARGIN``, as near as that allows: aimed so that the points' projection is centred, at the
    distance where it touches the margin in the image's tighter dimension."""
    target = (points.min(0) + points.max(0)) / 2
    R = look_at(target + direction, target)[:3, :3]
    half = np.array([width / 2, height / 2]) * (1 - MARGIN)
    f = np.array([K[0, 0], K[1, 1]])
    distance = 0.0
    for _ in range(8):
        q = (points - target) @ R  # camera-axis coordinates relative to the target
        need = (f * np.abs(q[:, :2]) / half).max(1) - q[:, 2]
        distance = max(float(need.max()), MIN_DEPTH - float(q[:, 2].min()))
        depth = q[:, 2] + distance
        uv = f * q[:, :2] / depth[:, None]  # pixels from the image centre
        offset = (uv.min(0) + uv.max(0)) / 2
        if np.all(np.abs(offset) < 0.5):
            break
        target = target + R[:, :2] @ (offset * distance / f)
    return make_transform(R, target + distance * direction)


def sight_points(scene: Scene, qpos: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The configurations (up to ``SIGHT_SAMPLES`` of ``qpos``, evenly spaced) and, at each, the centres (G, 3) of
    the moving geoms a camera should see. Leaves the scene at ``qpos[0]``."""
    geoms = moving_geoms(scene)
    step = max(1, int(np.ceil(len(qpos) / SIGHT_SAMPLES)))
    out = []
    for q in qpos[::step]:
        scene.set_qpos(q)
        out.append((q, scene.data.geom_xpos[geoms].copy()))
    scene.set_qpos(qpos[0])
    return out


def sight(scene: Scene, position: np.ndarray, points: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """The share of the ``points`` (:func:`sight_points`) that a camera at ``position`` sees with no stationary
    geom in between (a ceiling the mechanism hangs from, a wall, a cell's fence; the camera inside one): rays
    against the geoms the rig renders (groups 0-2), the moving ones leaving a point seen. Leaves the scene at the
    last configuration's."""
    m, d = scene.model, scene.data
    groups = np.array([1] * (VISIBLE_GROUP + 1) + [0] * (mujoco.mjNGROUP - VISIBLE_GROUP - 1), np.uint8)
    hit = np.zeros(1, np.int32)
    clear = total = 0
    for q, centres in points:
        scene.set_qpos(q)
        for c in centres:
            x = mujoco.mj_ray(m, d, position, c - position, groups, 1, -1, hit)
            total += 1
            clear += x < 0 or x >= 1 or scene.links[m.geom_bodyid[hit[0]]] != "world"
    return clear / max(total, 1)


def _fitted(cam_id: str, points: np.ndarray, direction: np.ndarray, width: int, height: int) -> Camera:
    """The camera looking along ``-direction`` fitted to the volume ``points``, its field of view narrowed where
    ``MIN_DEPTH`` keeps it farther than the fit wants."""
    fovy = DEFAULT_FOVY
    for _ in range(6):
        K = intrinsics_from_fovy(fovy, width, height)
        cam = Camera.create(cam_id, width, height, K, fit_view(points, direction, K, width, height))
        lo, hi, _ = image_extent(cam, points)
        fill = float(((hi - lo) / (np.array([width, height]) * (1 - MARGIN))).max())
        if fill > 0.97 or fovy <= MIN_FOVY:
            break
        fovy = max(MIN_FOVY, 2 * np.arctan(np.tan(fovy / 2) * fill))
    return cam


def default_rig(scene: Scene, qpos: np.ndarray, width: int, height: int) -> list[Camera]:
    """Three cameras (``AZIMUTHS`` x ``ELEVATIONS``, world z up; ids cam0, cam1, ... where the MJCF's cameras do
    not take them) fitted to the mechanism's volume over the excitation ``qpos`` (T, J), all seeing all of it; a
    pure function of the scene and ``qpos``. A camera that ``MIN_DEPTH`` keeps farther than the fit wants narrows
    its field of view (down to ``MIN_FOVY``) instead. A camera whose sight of the mechanism stationary geoms block
    (:func:`sight` under ``CLEAR``) looks from the nearest direction of ``DETOURS`` that sees it, or the one that
    sees the most of it (by ``BETTER``)."""
    points = mechanism_volume(scene, qpos)
    sights = sight_points(scene, qpos)
    taken = {scene.model.camera(i).name for i in range(scene.model.ncam)}
    ids = [n for n in (f"cam{i}" for i in range(len(AZIMUTHS) + len(taken))) if n not in taken]
    cams = []
    for i, (az, el) in enumerate(zip(AZIMUTHS, ELEVATIONS, strict=True)):
        best: tuple[float, Camera] | None = None
        for d_az, el_share in DETOURS:
            e = el * el_share
            direction = np.array([np.cos(az + d_az) * np.cos(e), np.sin(az + d_az) * np.cos(e), np.sin(e)])
            cam = _fitted(ids[i], points, direction, width, height)
            seen = sight(scene, cam.T_world_cam[:3, 3], sights)
            if seen >= CLEAR:
                best = (seen, cam)
                break
            if best is None or seen > best[0] + BETTER:  # a geom inside a stationary one is hidden from all
                best = (seen, cam)
        assert best is not None
        cams.append(best[1])
    scene.set_qpos(qpos[0])
    return cams


def image_extent(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Projected box of ``points`` (P, 3) world in ``camera``: its low and high pixel corners (2,) and the
    smallest depth (m; <= 0 when a point is behind the camera)."""
    uv, z = world_to_pixel(camera.K, camera.T_world_cam, points)
    return uv.min(0), uv.max(0), float(z.min())


def add_lights(spec: mujoco.MjSpec) -> bool:
    """Light a spec that has no lights of its own: two directional lights from above and, where the headlight
    is MuJoCo's default, a brighter headlight without specular glare. Returns whether it changed the spec."""
    if len(spec.lights):
        return False
    head = spec.visual.headlight
    if all(np.allclose(getattr(head, k), v) for k, v in MUJOCO_HEADLIGHT.items()):
        for key, value in HEADLIGHT.items():
            setattr(head, key, value)
    for i, (direction, diffuse) in enumerate(KEY_LIGHTS):
        spec.worldbody.add_light(
            name=f"obik_light_{i}",
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            pos=[0.0, 0.0, 3.0],
            dir=list(direction),
            diffuse=list(diffuse),
            castshadow=i == 0,
        )
    return True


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
