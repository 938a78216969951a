"""The default rig fits the mechanism: every moving body inside every image over the whole excitation, the
mechanism filling the images, views spread around it, light where the MJCF has none. Projection only."""

import mujoco
import numpy as np
import pytest

from services.sim import rigs
from services.sim.scene import build_scene, load_spec
from services.sim.simulator import SimConfig, Simulation
from tests.unit.sim import mechanisms

W, H = 320, 240
NAMES = ["ur5", "tiny", "wide"]


@pytest.fixture(scope="module")
def sims(tmp_path_factory):
    """(name, seed) -> a prepared simulation; seeds 0 and 7 (7 is not among the rig's envelope seeds)."""
    root = tmp_path_factory.mktemp("mechanisms")
    out = {}
    for name in NAMES:
        mjcf = mechanisms.write(root, name)
        for seed in (0, 7):
            out[name, seed] = Simulation.prepare(SimConfig(mjcf=mjcf, frames=90, seed=seed, width=W, height=H))
    return out


def _moving_points(sim, q):
    sim.scene.set_qpos(q)
    return rigs.geom_corners(sim.scene, rigs.moving_geoms(sim.scene))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 7])
def test_every_moving_body_is_inside_every_image_in_every_frame(sims, name, seed):
    sim = sims[name, seed]
    for q in sim.qpos:
        points = _moving_points(sim, q)
        for cam in sim.cameras:
            lo, hi, zmin = rigs.image_extent(cam, points)
            assert zmin > 0, (cam.id, "behind the camera")
            assert np.all(lo >= -0.5) and np.all(hi <= [W - 0.5, H - 0.5]), (cam.id, lo, hi)


@pytest.mark.parametrize("name", NAMES)
def test_the_mechanism_fills_most_of_every_image(sims, name):
    sim = sims[name, 0]
    volume = np.concatenate([_moving_points(sim, q) for q in sim.qpos])
    for cam in sim.cameras:
        lo, hi, _ = rigs.image_extent(cam, volume)
        width, height = (hi - lo) / [W, H]
        assert max(width, height) >= 0.6, (cam.id, width, height)


@pytest.mark.parametrize("name", NAMES)
def test_views_are_spread_in_azimuth_and_elevation(sims, name):
    cams = sims[name, 0].cameras
    assert len(cams) == 3
    forward = np.array([c.T_world_cam[:3, 2] for c in cams])  # OpenCV +z: the viewing direction
    azimuth = np.degrees(np.arctan2(forward[:, 1], forward[:, 0]))
    elevation = np.degrees(np.arcsin(-forward[:, 2]))
    for i in range(3):
        for j in range(i + 1, 3):
            gap = abs((azimuth[i] - azimuth[j] + 180) % 360 - 180)
            assert gap > 60, (i, j, azimuth)
    assert np.all(elevation > 10) and np.ptp(elevation) >= 10, elevation


@pytest.mark.parametrize("name", NAMES)
def test_the_rig_depends_on_the_scene_and_image_size_only(sims, name):
    a, b = sims[name, 0].cameras, sims[name, 7].cameras
    for ca, cb in zip(a, b, strict=True):
        np.testing.assert_allclose(ca.T_world_cam, cb.T_world_cam)
        np.testing.assert_allclose(ca.K, cb.K)


def test_a_small_mechanism_is_seen_close_up_with_a_narrower_view(sims):
    sim = sims["tiny", 0]
    for cam in sim.cameras:
        distance = np.linalg.norm(cam.T_world_cam[:3, 3])  # the mechanism stands at the origin
        assert distance < 0.5
        fovy = 2 * np.arctan(H / 2 / cam.K[1, 1])
        assert fovy < rigs.DEFAULT_FOVY + 1e-9


def test_an_mjcf_without_lights_gets_lights(sims, tmp_path):
    bare = load_spec(mechanisms.write(tmp_path, "wide"))
    assert len(bare.lights) == 0
    rendered = sims["wide", 0].scene.model
    assert rendered.nlight >= 1
    assert np.all(rendered.vis.headlight.ambient > 0.2)
    assert rendered.vis.headlight.specular.max() == 0.0


def test_an_mjcf_with_lights_keeps_its_own():
    spec = load_spec(None)
    before = len(spec.lights), np.array(spec.visual.headlight.diffuse)
    assert not rigs.add_lights(spec)
    assert (len(spec.lights), np.array(spec.visual.headlight.diffuse)).__repr__() == before.__repr__()


def test_base_geoms_leave_the_floor_out():
    scene = build_scene(None, None, texture=False, rng=np.random.default_rng(0))
    scene.set_qpos(scene.home)
    base = rigs.base_geoms(scene, rigs.geom_corners(scene, rigs.moving_geoms(scene)))
    types = {int(scene.model.geom_type[g]) for g in base}
    assert base and int(mujoco.mjtGeom.mjGEOM_PLANE) not in types


def test_cameras_look_past_a_ceiling_the_mechanism_hangs_from(tmp_path):
    """An arm hung from a ceiling slab: the rig's usual directions look down from above it, so two cameras saw
    only its top and one stood inside it; each camera now sees every link (rendered, first frame)."""
    sim = Simulation.prepare(
        SimConfig(mjcf=mechanisms.write(tmp_path, "ceiling"), frames=30, seed=0, width=W, height=H)
    )
    renderer = sim.renderer()
    try:
        sim.scene.set_qpos(sim.qpos[0])
        body = renderer.render(segmentation=True, depth=False).body
    finally:
        renderer.close()
    assert body is not None
    for cam, seen in zip(sim.cameras, body, strict=True):
        assert cam.T_world_cam[2, 3] < 1.95, (cam.id, "above or in the ceiling")
        for link in ("link1", "link2"):
            assert (seen == sim.scene.model.body(link).id).sum() > 100, (cam.id, link)
    sights = rigs.sight_points(sim.scene, sim.qpos)
    assert all(rigs.sight(sim.scene, c.T_world_cam[:3, 3], sights) >= rigs.CLEAR for c in sim.cameras)
