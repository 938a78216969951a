"""Excitation that makes every joint observable: each joint moves the bodies it moves by the target pixels in
the rig's images over its sweep around home (or goes to its limit trying), stays in range, and the record command reports it. Projection only,
but for the command's test (two tiny frames)."""

import numpy as np
import pytest

from services.cli import main
from services.sim import excitation, rigs, trajectories
from services.sim.scene import build_scene
from services.sim.simulator import SimConfig, Simulation
from tests.unit.sim import mechanisms

W, H = 320, 240
NAMES = ["ur5", "tiny", "wide"]


@pytest.fixture(scope="module")
def sims(tmp_path_factory):
    root = tmp_path_factory.mktemp("mechanisms")
    return {
        name: Simulation.prepare(SimConfig(mjcf=mechanisms.write(root, name), frames=90, seed=3, width=W, height=H))
        for name in NAMES
    }


def _pixel_travel(sim, joint, low, high):
    """Median over cameras of the median pixel displacement of the moved bodies' box corners, the joint going
    from ``low`` to ``high`` with the others at home (computed here, not by the module under test)."""
    scene = sim.scene
    geoms = excitation.moved_geoms(scene, joint)
    ends = []
    for value in (low, high):
        q = scene.home.copy()
        q[joint] = value
        scene.set_qpos(q)
        ends.append(rigs.geom_corners(scene, geoms))
    per_camera = []
    for cam in sim.cameras:
        R, t = cam.T_world_cam[:3, :3], cam.T_world_cam[:3, 3]
        uv = []
        for p in ends:
            c = (p - t) @ R
            uv.append(c[:, :2] / c[:, 2:] * [cam.K[0, 0], cam.K[1, 1]])
        per_camera.append(np.median(np.linalg.norm(uv[1] - uv[0], axis=1)))
    return float(np.median(per_camera))


@pytest.mark.parametrize("name", NAMES)
def test_every_joint_moves_its_bodies_by_the_target_pixels_or_to_its_limit(sims, name):
    sim = sims[name]
    target = excitation.TARGET_PX * H / 480
    limit = excitation.amplitude_limits(sim.scene)
    home = sim.scene.home
    amplitude = np.abs(sim.qpos - home).max(0)
    for j, joint in enumerate(sim.scene.joints):
        travel = _pixel_travel(sim, j, home[j] - amplitude[j], home[j] + amplitude[j])
        assert travel >= 0.95 * target or amplitude[j] >= 0.99 * limit[j], (joint.name, travel, amplitude[j])
        low, high = sim.qpos[:, j].min(), sim.qpos[:, j].max()
        assert sim.motions[j].travel_px == pytest.approx(_pixel_travel(sim, j, low, high), rel=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_joints_stay_in_range_and_start_at_home(sims, name):
    sim = sims[name]
    lo = np.array([j.range[0] for j in sim.scene.joints])
    hi = np.array([j.range[1] for j in sim.scene.joints])
    assert np.all(sim.qpos >= lo - 1e-12) and np.all(sim.qpos <= hi + 1e-12)
    np.testing.assert_allclose(sim.qpos[0], sim.scene.home, atol=1e-12)


def test_a_short_prismatic_stroke_gets_more_than_the_default_amplitude(sims):
    sim = sims["wide"]
    z = [j.name for j in sim.scene.joints].index("z")
    default = excitation.default_amplitudes(sim.scene)[z]
    assert np.abs(sim.qpos[:, z] - sim.scene.home[z]).max() > 1.5 * default


def test_joints_that_already_move_far_keep_the_default_amplitude(sims):
    sim = sims["ur5"]
    lift = [j.name for j in sim.scene.joints].index("shoulder_lift")
    amplitude = np.abs(sim.qpos[:, lift] - sim.scene.home[lift]).max()
    assert amplitude == pytest.approx(trajectories.REVOLUTE_AMPLITUDE)


@pytest.mark.parametrize("seed", range(6))
def test_unit_shapes_start_at_zero_and_reach_one(seed):
    scene = build_scene(None, None, texture=False, rng=np.random.default_rng(0))
    spec = trajectories.TrajectorySpec("multisine")
    shape = excitation.unit_shape(scene, spec, 150, np.random.default_rng(seed))
    np.testing.assert_allclose(shape[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(shape).max(0), 1.0)


def test_a_joint_far_from_the_cameras_is_reported_weak(sims):
    sim = sims["ur5"]
    far = []
    for cam in sim.cameras:
        T = cam.T_world_cam.copy()
        T[:3, 3] -= 30.0 * T[:3, 2]  # 30 m further back along the viewing direction
        far.append(type(cam).create(cam.id, cam.width, cam.height, cam.K, T))
    weak = excitation.motions(sim.scene, far, sim.qpos)
    assert all(m.weak for m in weak)
    assert "WARNING" in weak[-1].describe()
    assert not any(m.weak for m in sim.motions)
    assert "WARNING" not in sim.motions[0].describe()


def test_record_reports_each_joint_on_stderr_and_only_the_path_on_stdout(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["sim", "record", "--out", str(out), "--frames", "3", "--width", "64", "--height", "48"]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(out)
    lines = [line for line in captured.err.splitlines() if line.startswith("excitation: ")]
    names = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
    assert [line.split()[1] for line in lines] == names
    assert all(" rad (range " in line and line.rstrip().endswith(("px", "may not be found")) for line in lines)


AT_THE_STOPS = """<mujoco>
  <worldbody>
    <light pos="0 -1 2" dir="0 0.5 -1"/>
    <geom type="box" size="0.1 0.1 0.02"/>
    <body name="arm" pos="0 0 0.1">
      <joint name="shoulder" axis="0 1 0" range="-90 90"/>
      <geom type="box" size="0.02 0.02 0.1" pos="0 0 0.1"/>
      <body name="shin" pos="0 0 0.2">
        <joint name="knee" axis="0 1 0" range="-150 0"/>
        <geom type="box" size="0.015 0.015 0.08" pos="0 0 0.08"/>
        <body name="finger" pos="0 0 0.16">
          <joint name="finger" type="slide" axis="1 0 0" range="0 0.04"/>
          <geom type="box" size="0.01 0.01 0.02"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_joints_at_a_stop_at_home_move_into_their_range(tmp_path):
    """A gripper's slide closed at 0 of 0..4 cm and a knee straight at its stop (Menagerie and dm_control write
    them so, without a keyframe) have no room about home: each moves one way, into its range, as far as a joint
    moving both ways travels, and is not reported weak."""
    (tmp_path / "stops.xml").write_text(AT_THE_STOPS)
    sim = Simulation.prepare(SimConfig(mjcf=tmp_path / "stops.xml", frames=90, seed=3, width=W, height=H))
    np.testing.assert_array_equal(trajectories.sides(sim.scene), [0, -1, 1])
    knee, finger = sim.motions[1], sim.motions[2]
    assert knee.high == pytest.approx(0.0, abs=1e-9) and knee.low < -1.0  # radians bent, from straight
    assert finger.low == pytest.approx(0.0, abs=1e-9) and finger.high > 0.02  # metres open, from closed
    assert not knee.weak and not finger.weak
    lo, hi = np.array([j.range for j in sim.scene.joints]).T
    assert np.all(sim.qpos >= lo - 1e-12) and np.all(sim.qpos <= hi + 1e-12)
