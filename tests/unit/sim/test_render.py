"""Rendering against the exported calibration: the renderer itself is the ground truth."""

import json
from pathlib import Path

import numpy as np
import pytest

from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.render import RigRenderer
from services.sim.scene import FLIP_YZ
from services.sim.simulator import SimConfig, Simulation
from shared.dataset import Dataset, frame_name, read_depth_mm
from shared.geometry import depth_to_world, make_transform, world_to_pixel

pytestmark = pytest.mark.slow
FIXTURES = Path(__file__).parents[2] / "fixtures"


@pytest.fixture(scope="module")
def sim():
    return Simulation.prepare(SimConfig(frames=20, width=320, height=240, depth_noise="none"))


def _views(sim, k):
    renderer = RigRenderer(sim.scene, sim.cameras)
    try:
        sim.scene.set_qpos(sim.qpos[k])
        return renderer.render(segmentation=True)
    finally:
        renderer.close()


def _hits(sim, views, cameras):
    m, d = sim.scene.model, sim.scene.data
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    hits = total = 0
    for c, cam in enumerate(cameras):
        uv, _z = world_to_pixel(cam.K, cam.T_world_cam, d.geom_xpos[geoms])
        for g, (u, v) in zip(geoms, np.rint(uv).astype(int), strict=True):
            if 0 <= u < cam.width and 0 <= v < cam.height:
                total += 1
                hits += views.body[c, v, u] == m.geom_bodyid[g]
    return hits, total


def test_projected_body_positions_land_on_their_own_pixels(sim):
    views = _views(sim, 10)
    hits, total = _hits(sim, views, sim.cameras)
    assert total >= 20
    assert hits / total >= 0.75  # the rest are geom centres hidden behind (or inside) other geoms
    # the same check with OpenGL axes (the classic mistake) fails: the test can tell conventions apart
    gl = [
        type(c)(
            c.id, c.width, c.height, c.K, c.D, make_transform(c.T_world_cam[:3, :3] @ FLIP_YZ, c.T_world_cam[:3, 3])
        )
        for c in sim.cameras
    ]
    wrong, _ = _hits(sim, views, gl)
    assert wrong / total < 0.2


def test_floor_pixels_back_project_to_z_zero(sim):
    views = _views(sim, 0)
    floor = sim.scene.model.geom("floor").id
    for c, cam in enumerate(sim.cameras):
        pts = depth_to_world(cam.K, cam.T_world_cam, views.depth[c])
        on_floor = (views.body[c] == sim.scene.model.geom_bodyid[floor]) & (views.depth[c] > 0)
        assert on_floor.sum() > 1000
        assert np.nanmax(np.abs(pts[on_floor][:, 2])) < 0.002


def test_background_depth_is_zero_and_depth_is_metres(sim):
    views = _views(sim, 0)
    assert (views.depth[views.body < 0] == 0).all()
    seen = views.depth[views.depth > 0]
    assert seen.min() > 0.3 and seen.max() < 12.0


def test_same_seed_same_dataset_and_ground_truth(tmp_path):
    config = SimConfig(frames=4, width=96, height=72, seed=5)
    a = record(Simulation.prepare(config), tmp_path / "a")
    b = record(Simulation.prepare(config), tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 3 + 3 * 2 * 4
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    c = record(Simulation.prepare(SimConfig(frames=4, width=96, height=72, seed=6)), tmp_path / "c")
    assert (a / "cam0/depth/000003.png").read_bytes() != (c / "cam0/depth/000003.png").read_bytes()


def test_recorded_frames_are_the_simulations_frames(tmp_path):
    """Rendering, noise and writing overlap in the recorder; the files still hold, frame for frame, what
    Simulation.frames gives (the same noise, drawn in frame order), as the dataset loader reads them."""
    sim = Simulation.prepare(SimConfig(frames=6, width=96, height=72, seed=3, rgb_noise=2.0))
    ds = Dataset.open(record(sim, tmp_path / "ds"))
    frames = list(sim.frames())
    assert ds.frames == len(frames) == 6
    for frame in frames:
        for c, cam in enumerate(ds.cameras):
            assert np.array_equal(ds.rgb(cam.id, frame.index), frame.rgb[c])
            assert np.array_equal(
                read_depth_mm(ds.root / cam.id / "depth" / frame_name(frame.index)), frame.depth_mm[c]
            )
    assert (frames[1].depth_mm > 0).any() and not np.array_equal(frames[1].rgb, frames[2].rgb)


def test_gantry_records_and_plays_back(tmp_path):
    out = record(
        Simulation.prepare(SimConfig(mjcf=FIXTURES / "gantry.xml", frames=12, width=160, height=120)), tmp_path / "g"
    )
    ds = Dataset.open(out)
    assert ds.frames == 12 and len(ds.cameras) == 3
    doc = json.loads((out / "ground_truth.json").read_text())
    assert [(j["name"], j["type"]) for j in doc["joints"]] == [
        ("x", "prismatic"),
        ("y", "prismatic"),
        ("spin", "revolute"),
    ]
    np.testing.assert_allclose(doc["joints"][0]["axis_world"], [1, 0, 0], atol=1e-12)
    gt = GroundTruth.load(out)  # reloads scene.xml: the recorded scene plays back
    np.testing.assert_allclose(gt.qpos, np.asarray(doc["qpos"]))
    poses = gt.body_poses()
    bridge = gt.scene.body_names.index("bridge")
    np.testing.assert_allclose(
        poses[:, bridge, 0, 3] - poses[0, bridge, 0, 3], gt.qpos[:, 0] - gt.qpos[0, 0], atol=1e-9
    )
    # the tool's centre: in the cameras that show it (the bridge or a rail may stand in front of it in one), its
    # ground-truth track is on the spindle and visible where it projects
    showing = []
    for cam in ds.cameras:
        uv, _ = world_to_pixel(cam.K, cam.T_world_cam, poses[0, gt.scene.body_names.index("spindle"), :3, 3][None])
        tracks = gt.point_tracks({cam.id: uv})[cam.id]
        if gt.link_names[tracks.link[0]] == "spindle":
            assert tracks.visible[0, 0]
            showing.append(cam.id)
    assert len(showing) >= 2, showing
