"""Triangle meshes of MuJoCo's primitive geoms (box, sphere, capsule, ellipsoid, cylinder) in the geom's own
frame, from the geom's ``size`` as MuJoCo reads it: so that a primitive can be drawn as a mesh with texture
coordinates of its own (:mod:`services.sim.textures`). Faces wind counter-clockwise seen from outside."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np

SEGMENTS = 32  # around a round primitive's axis
RINGS = 16  # from pole to pole of a sphere (a capsule's caps share them)

MESHABLE = {
    mujoco.mjtGeom.mjGEOM_BOX,
    mujoco.mjtGeom.mjGEOM_SPHERE,
    mujoco.mjtGeom.mjGEOM_CAPSULE,
    mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    mujoco.mjtGeom.mjGEOM_CYLINDER,
}


def primitive_mesh(kind: mujoco.mjtGeom, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of the primitive ``kind`` of MuJoCo ``size`` (3,)."""
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return _box(np.asarray(size[:3], float))
    theta = np.linspace(0.0, np.pi, RINGS + 1)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return revolve(size[0] * np.stack([np.sin(theta), np.cos(theta)], 1))
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        vertices, faces = revolve(np.stack([np.sin(theta), np.cos(theta)], 1))
        return vertices * np.asarray(size[:3], float), faces
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        r, h = float(size[0]), float(size[1])
        top, bottom = theta[theta <= np.pi / 2], theta[theta >= np.pi / 2]
        caps = [r * np.sin(top), h + r * np.cos(top)], [r * np.sin(bottom), -h + r * np.cos(bottom)]
        return revolve(np.concatenate([np.stack(c, 1) for c in caps]))
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        r, h = float(size[0]), float(size[1])
        return revolve(np.array([[0.0, h], [r, h], [r, -h], [0.0, -h]]))
    raise ValueError(f"no mesh for geom type {kind}")


def revolve(profile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The surface swept by ``profile`` (K, 2) of (radius, z) points, top to bottom, turned about z; a point of
    radius 0 is a pole (one vertex)."""
    phi = np.linspace(0.0, 2 * np.pi, SEGMENTS, endpoint=False)
    vertices: list[np.ndarray] = []
    rings: list[np.ndarray] = []
    count = 0
    for r, z in profile:
        ring = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(SEGMENTS, z)], 1) if r > 1e-12 else [[0, 0, z]]
        vertices.append(np.asarray(ring, float))
        rings.append(count + np.arange(len(ring)))
        count += len(ring)
    faces = []
    j = np.arange(SEGMENTS)
    k = (j + 1) % SEGMENTS
    for a, b in itertools.pairwise(rings):
        if len(a) == 1:
            faces.append(np.stack([np.full(SEGMENTS, a[0]), b[j], b[k]], 1))
        elif len(b) == 1:
            faces.append(np.stack([a[j], np.full(SEGMENTS, b[0]), a[k]], 1))
        else:
            faces += [np.stack([a[j], b[j], b[k]], 1), np.stack([a[j], b[k], a[k]], 1)]
    return np.concatenate(vertices), np.concatenate(faces)


def _box(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return corners, np.array(faces)
