"""Generated textures are the mechanism's, not the recording's: two recordings of one MJCF with different seeds
show it with the same texture (a model learned from one follows its keypoints in the other), and two MJCFs get
different ones."""

import cv2
import mujoco
import numpy as np

from services.sim import textures as sim_textures
from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.scene import build_scene, zoo_mjcf
from services.sim.simulator import SimConfig, Simulation


def textures(name: str, seed: int) -> np.ndarray:
    sim = Simulation.prepare(SimConfig(mjcf=zoo_mjcf(name), frames=4, seed=seed, width=64, height=48))
    return sim.scene.model.tex_data.copy()


def test_a_mechanism_looks_the_same_in_every_recording():
    first = textures("planar2r", 1)
    assert len(first) > 0
    np.testing.assert_array_equal(first, textures("planar2r", 2))


def test_two_mechanisms_look_different():
    a, b = textures("planar2r", 1), textures("tiny", 1)
    assert a.shape != b.shape or not np.array_equal(a, b)


MESH_MJCF = """<mujoco>
  <compiler meshdir="{dir}"/>
  <default><default class="visual"><geom type="mesh" contype="0" conaffinity="0"/></default></default>
  <asset>
    <mesh name="arm" file="arm.stl" scale="1 1 1.5"/>
    <material name="white" rgba="0.9 0.9 0.9 1"/>
  </asset>
  <worldbody>
    <light pos="0 -1 2" dir="0 0.5 -1"/>
    <camera name="front" pos="0 -0.6 0.15" xyaxes="1 0 0 0 0 1"/>
    <body name="link" pos="0 0 0.05">
      <joint name="j" axis="0 0 1"/>
      <geom class="visual" mesh="arm" material="white"/>
    </body>
  </worldbody>
</mujoco>"""


def _mesh_scene(tmp_path, texture: bool):
    import trimesh

    capsule = trimesh.creation.capsule(0.12, 0.03, count=[24, 24])
    capsule.apply_translation((0.01, 0.0, 0.07))  # off its centre of mass: MuJoCo recentres file meshes
    capsule.export(tmp_path / "arm.stl")
    (tmp_path / "m.xml").write_text(MESH_MJCF.format(dir=tmp_path))
    return build_scene(tmp_path / "m.xml", None, texture=texture, rng=np.random.default_rng(0))


def _geom_vertices_world(scene) -> np.ndarray:
    m, d = scene.model, scene.data
    scene.set_qpos(np.array([0.3]))
    a, n = m.mesh_vertadr[0], m.mesh_vertnum[0]
    return m.mesh_vert[a : a + n] @ d.geom_xmat[0].reshape(3, 3).T + d.geom_xpos[0]


def test_meshes_get_texture_coordinates_and_keep_their_shape_and_place(tmp_path):
    plain, textured = _mesh_scene(tmp_path, False), _mesh_scene(tmp_path, True)
    assert plain.model.mesh_texcoordnum[0] == 0 and textured.model.mesh_texcoordnum[0] > 0
    before, after = _geom_vertices_world(plain), _geom_vertices_world(textured)
    # the same surface in the world (vertex order may differ): every vertex has its twin within a micron
    gap = np.linalg.norm(before[:, None] - after[None], axis=-1)
    assert gap.min(1).max() < 1e-6 and gap.min(0).max() < 1e-6
    assert textured.model.tex_type[textured.model.mat_texid[textured.model.geom_matid[0], 1]] == 0  # 2D


def _two_dimensional_share(scene) -> float:
    """Of the capsule's textured pixels (strong gradients), the share whose gradients point in two directions
    (structure tensor eigenvalue ratio over 0.2 in a 9 px window): corners, not streaks."""
    scene.set_qpos(np.zeros(1))
    renderer = mujoco.Renderer(scene.model, 240, 320)
    renderer.update_scene(scene.data, camera="front")
    grey = cv2.cvtColor(renderer.render(), cv2.COLOR_RGB2GRAY).astype(np.float32)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(scene.data, camera="front")
    on = renderer.render()[..., 0] == 0  # the capsule's geom id
    renderer.close()
    eig = cv2.cornerEigenValsAndVecs(grey, 9, 3)
    lo, hi = np.minimum(eig[..., 0], eig[..., 1]), np.maximum(eig[..., 0], eig[..., 1])
    textured = on & (hi > np.percentile(hi[on], 50))
    return float(np.mean(lo[textured] / hi[textured] > 0.2))


def test_a_textured_mesh_shows_corners_not_streaks(tmp_path, monkeypatch):
    """Projected from the mesh's centre (MuJoCo's mapping of a cube texture without texture coordinates), the
    random dots streak along the capsule's side; box-projected, they stay round."""
    mapped = _two_dimensional_share(_mesh_scene(tmp_path, True))
    monkeypatch.setattr(sim_textures, "add_texture_coordinates", lambda spec, names, dot, model: None)
    streaked = _two_dimensional_share(_mesh_scene(tmp_path, True))
    assert mapped > 0.2 and mapped > 2 * streaked, (mapped, streaked)  # measured 0.27 and 0.08


def test_a_recording_of_a_mesh_mjcf_keeps_its_scene_loadable(tmp_path, monkeypatch):
    """A user MJCF's meshes are files beside it (``meshdir`` relative to the MJCF): the ``scene.xml`` written into
    the recording must still find them, or its ground truth cannot be read (an untextured collision mesh stays
    a file reference)."""
    _mesh_scene(tmp_path, False)  # writes arm.stl and m.xml
    xml = (tmp_path / "m.xml").read_text().replace(f'meshdir="{tmp_path}"', 'meshdir="."')
    xml = xml.replace("</worldbody>", '<geom type="mesh" mesh="arm" pos="0.3 0 0" group="3"/></worldbody>')
    (tmp_path / "m.xml").write_text(xml)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sim = Simulation.prepare(SimConfig(mjcf=tmp_path / "m.xml", frames=2, width=64, height=48))
    root = record(sim, tmp_path / "rec")
    gt = GroundTruth.load(root)
    assert gt.link_names == ["world", "link"]


PRIMITIVE_MJCF = """<mujoco>
  <worldbody>
    <light pos="0 -1 2" dir="0 0.5 -1"/>
    <camera name="front" pos="0 -0.6 0.15" xyaxes="1 0 0 0 0 1"/>
    <body name="link" pos="0 0 0.05">
      <joint name="j" axis="0 0 1"/>
      <geom type="capsule" fromto="0.01 0 0.02 0.01 0 0.22" size="0.03" rgba="0.9 0.9 0.9 1"/>
    </body>
  </worldbody>
</mujoco>"""


def test_a_round_primitive_becomes_a_mesh_of_its_surface_and_shows_corners_not_streaks(tmp_path, monkeypatch):
    """MuJoCo maps a cube texture onto a capsule by direction from its centre: the dots streak along its side.
    Made a mesh of the same surface (``fromto`` resolved) with a box projection, they stay round."""
    (tmp_path / "p.xml").write_text(PRIMITIVE_MJCF)
    scene = build_scene(tmp_path / "p.xml", None, texture=True, rng=np.random.default_rng(0))
    m = scene.model
    assert m.geom_type[0] == mujoco.mjtGeom.mjGEOM_MESH and m.mesh_texcoordnum[0] > 0
    scene.set_qpos(np.zeros(1))
    lo = scene.data.geom_xpos[0] + scene.data.geom_xmat[0].reshape(3, 3) @ m.mesh_vert[: m.mesh_vertnum[0]].T.min(1)
    hi = scene.data.geom_xpos[0] + scene.data.geom_xmat[0].reshape(3, 3) @ m.mesh_vert[: m.mesh_vertnum[0]].T.max(1)
    np.testing.assert_allclose(sorted(np.abs(hi - lo)), [0.06, 0.06, 0.26], atol=2e-3)  # where the capsule was
    mapped = _two_dimensional_share(scene)
    monkeypatch.setattr(sim_textures, "mesh_primitives", lambda spec, geoms, model, dot: None)
    streaked = _two_dimensional_share(build_scene(tmp_path / "p.xml", None, texture=True, rng=np.random.default_rng(0)))
    assert mapped > 0.15 and mapped > 5 * streaked, (mapped, streaked)  # measured 0.19 and 0.008


FRAMED_MJCF = """<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="link" pos="0 0 0.05">
      <joint name="j" axis="0 0 1"/>
      <geom name="plain" type="box" size="0.03 0.02 0.01" pos="0.1 0 0" axisangle="0 0 1 0.5"/>
      <frame pos="0.1 0 0" euler="0 0.4 0">
        <geom name="framed" type="box" size="0.05 0.02 0.02" pos="0 0.05 0" zaxis="1 1 0"/>
        <frame pos="0 0 0.1">
          <geom name="nested_fromto" type="capsule" fromto="0 0 0 0.2 0 0.05" size="0.02"/>
          <geom name="box_fromto" type="box" fromto="0 0.1 0 0 0.1 0.08" size="0.02 0.01"/>
        </frame>
      </frame>
    </body>
  </worldbody>
</mujoco>"""


def _surfaces_world(scene) -> list[np.ndarray]:
    """Each geom's surface points in the world: its mesh's vertices, or its primitive's."""
    from services.sim.shapes import primitive_mesh

    m, d = scene.model, scene.data
    scene.set_qpos(np.array([0.3]))
    out = []
    for g in range(m.ngeom):
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            k = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[k] : m.mesh_vertadr[k] + m.mesh_vertnum[k]]
        else:
            v = primitive_mesh(mujoco.mjtGeom(m.geom_type[g]), m.geom_size[g])[0]
        out.append(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
    return out


def test_geoms_in_frames_keep_their_place_when_textured(tmp_path):
    """Menagerie places geoms in ``<frame>`` elements: a primitive made a mesh keeps the place it is written at
    (in its frame), not its body's compiled pose, which the frame would move a second time (a box 10 cm off);
    ``fromto`` resolved in the frame, orientations by ``axisangle`` and ``zaxis`` kept."""
    (tmp_path / "f.xml").write_text(FRAMED_MJCF)
    plain = _surfaces_world(build_scene(tmp_path / "f.xml", None, texture=False, rng=np.random.default_rng(0)))
    textured = build_scene(tmp_path / "f.xml", None, texture=True, rng=np.random.default_rng(0))
    assert (textured.model.geom_type == mujoco.mjtGeom.mjGEOM_MESH).all()
    for before, after in zip(plain, _surfaces_world(textured), strict=True):
        np.testing.assert_allclose(after.min(0), before.min(0), atol=1e-4)
        np.testing.assert_allclose(after.max(0), before.max(0), atol=1e-4)


def test_every_generated_texture_shows_its_dots_in_grey():
    """The tracker sees grey: each generated texture's dots differ from its ground there by at least a third of
    the range, whatever the random colour (channels shifted each its own way had cancelled to 0.08)."""
    model = build_scene(zoo_mjcf("tree"), None, texture=True, rng=np.random.default_rng(3)).model
    generated = [k for k in range(model.ntex) if model.texture(k).name.startswith("obik_tex_")]
    assert len(generated) >= 8
    for k in generated:
        start, size = model.tex_adr[k], model.tex_height[k] * model.tex_width[k] * model.tex_nchannel[k]
        texels = model.tex_data[start : start + size].reshape(-1, model.tex_nchannel[k])[:, :3] / 255.0
        grey = np.unique(np.round(texels @ sim_textures.GREY_WEIGHTS, 3))
        assert grey.max() - grey.min() >= 0.33, model.texture(k).name
