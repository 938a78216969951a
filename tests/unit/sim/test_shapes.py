"""Primitive geoms as meshes (for texture coordinates of their own): the same surface, wound outwards."""

import mujoco
import numpy as np
import pytest

from services.sim.shapes import primitive_mesh

G = mujoco.mjtGeom
CASES = [
    (G.mjGEOM_BOX, (0.1, 0.02, 0.3), 8 * 0.1 * 0.02 * 0.3),
    (G.mjGEOM_SPHERE, (0.05, 0, 0), 4 / 3 * np.pi * 0.05**3),
    (G.mjGEOM_ELLIPSOID, (0.05, 0.1, 0.02), 4 / 3 * np.pi * 0.05 * 0.1 * 0.02),
    (G.mjGEOM_CAPSULE, (0.03, 0.2, 0), np.pi * 0.03**2 * 0.4 + 4 / 3 * np.pi * 0.03**3),
    (G.mjGEOM_CYLINDER, (0.04, 0.1, 0), np.pi * 0.04**2 * 0.2),
]


def _volume(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6  # positive when every face winds outwards


@pytest.mark.parametrize(("kind", "size", "volume"), CASES, ids=lambda c: getattr(c, "name", ""))
def test_a_primitive_mesh_encloses_the_primitive(kind, size, volume):
    vertices, faces = primitive_mesh(kind, np.array(size))
    assert _volume(vertices, faces) == pytest.approx(volume, rel=0.03)  # 32 segments: within 3 % of the volume
    half = np.ptp(vertices, 0) / 2
    expected = {
        G.mjGEOM_BOX: size,
        G.mjGEOM_SPHERE: (size[0],) * 3,
        G.mjGEOM_ELLIPSOID: size,
        G.mjGEOM_CAPSULE: (size[0], size[0], size[0] + size[1]),
        G.mjGEOM_CYLINDER: (size[0], size[0], size[1]),
    }[kind]
    np.testing.assert_allclose(half, expected, rtol=0.01)


def test_mujoco_compiles_the_meshes_with_the_primitive_s_volume():
    spec = mujoco.MjSpec()
    for i, (kind, size, _) in enumerate(CASES):
        v, f = primitive_mesh(kind, np.array(size))
        mesh = spec.add_mesh(name=f"m{i}")
        mesh.uservert, mesh.userface = v.ravel().tolist(), f.ravel().tolist()
        spec.worldbody.add_body(pos=[i, 0, 1]).add_geom(type=G.mjGEOM_MESH, meshname=f"m{i}")
    model = spec.compile()
    for i, (_, _, volume) in enumerate(CASES):
        assert model.body_mass[i + 1] == pytest.approx(1000 * volume, rel=0.03)  # MuJoCo's default density
