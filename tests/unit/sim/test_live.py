"""The live mechanism: joint commands checked before anything moves, kinematic joints moved at their speed limit,
position actuators followed through MuJoCo's dynamics, a trajectory until the first command; never outside a
joint's range."""

import math

import numpy as np
import pytest

from services.sim.live import CommandRefused, Mechanism, Speeds, check_command
from services.sim.live_service import LearningRuns
from services.sim.scene import build_scene, zoo_mjcf
from shared.messages import RunStatus

ACTUATED = """
<mujoco>
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81" timestep="0.002"/>
  <worldbody>
    <body name="arm" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" range="-1 1" damping="0.5"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
      <body name="slider" pos="0.3 0 0">
        <joint name="slide" type="slide" axis="1 0 0" range="0 0.1"/>
        <geom type="box" size="0.02 0.02 0.02"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position joint="hinge" kp="200" kv="10"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def planar():
    return build_scene(zoo_mjcf("planar2r"), None, texture=False, rng=np.random.default_rng(0))


@pytest.mark.parametrize(
    ("positions", "why"),
    [
        ({"wrist": 0.1}, "unknown joint 'wrist'"),
        ({"shoulder": math.nan}, "must be finite"),
        ({"shoulder": math.inf}, "must be finite"),
        ({"elbow": 3.0}, "outside its range"),
        ({"elbow": -2.5}, "outside its range"),
        ({"shoulder": True}, "must be a number, got bool"),
        ({"shoulder": "0.1"}, "must be a number, got str"),
        ({"shoulder": [0.1]}, "must be a number, got list"),
    ],
)
def test_bad_commands_are_refused_naming_the_problem(planar, positions, why):
    with pytest.raises(CommandRefused, match=why):
        check_command(positions, planar.joints)


def test_a_command_with_one_bad_target_moves_nothing(planar):
    m = Mechanism(planar)
    before = m.targets.copy()
    with pytest.raises(CommandRefused):
        m.command(check_command({"shoulder": 0.2, "elbow": 9.0}, planar.joints))
    np.testing.assert_array_equal(m.targets, before)


def test_kinematic_joints_move_to_their_targets_at_the_speed_limit(planar):
    m = Mechanism(planar, speeds=Speeds(revolute=0.5))
    start = m.positions.copy()
    m.command(check_command({"shoulder": start[0] - 0.3, "elbow": -2.4}, planar.joints))  # elbow range +-140 deg
    q = m.advance(0.1)
    np.testing.assert_allclose(np.abs(q - start), [0.05, 0.05], atol=1e-12)
    path = [m.advance(0.1) for _ in range(100)]
    np.testing.assert_allclose(path[-1], [start[0] - 0.3, -2.4], atol=1e-12)
    assert all((p >= m.lo).all() and (p <= m.hi).all() for p in path)
    np.testing.assert_allclose(planar.data.qpos[[j.qpos_index for j in planar.joints]], path[-1])


def test_a_trajectory_plays_back_and_forth_until_the_first_command(planar):
    trajectory = np.linspace([0.0, 0.0], [0.3, -0.3], 4)
    m = Mechanism(planar, trajectory, fps=10.0)
    assert m.mode == "trajectory"
    seen = [m.advance(0.1) for _ in range(7)]
    np.testing.assert_allclose([s[0] for s in seen], [0.1, 0.2, 0.3, 0.2, 0.1, 0.0, 0.1], atol=1e-12)
    m.command({})
    assert m.mode == "commanded"
    np.testing.assert_allclose(m.advance(0.1), seen[-1])  # it stands where the trajectory left it


def test_position_actuators_drive_their_joints_and_the_rest_stays_kinematic(tmp_path):
    path = tmp_path / "actuated.xml"
    path.write_text(ACTUATED)
    scene = build_scene(path, None, texture=False, rng=np.random.default_rng(0))
    m = Mechanism(scene, speeds=Speeds(prismatic=0.1))
    assert m.driven == ["actuator", "kinematic"]
    m.command(check_command({"hinge": 0.5, "slide": 0.05}, scene.joints))
    q = [m.advance(0.05) for _ in range(40)]
    assert q[0][0] < 0.4  # the servo takes time: the hinge does not jump ...
    assert q[-1][0] == pytest.approx(0.5, abs=0.02)  # ... and arrives, held against gravity by its gain
    assert q[-1][1] == pytest.approx(0.05, abs=1e-12)
    assert all(-1 <= x[0] <= 1 and 0 <= x[1] <= 0.1 for x in q)


def test_live_rendering_pauses_while_a_learning_run_is_under_way():
    runs = LearningRuns(quiet_s=60.0)
    assert not runs.active(0.0)
    runs.take(RunStatus("r1", "sim", "running", "sim", "recording"), 1.0)
    runs.take(RunStatus("r1", "sim", "done", "sim"), 2.0)
    assert runs.active(3.0)  # the tracker and the structure service still work on it
    runs.take(RunStatus("r1", "structure", "done", "structure"), 4.0)
    assert not runs.active(5.0)
    runs.take(RunStatus("r2", "tracker", "running", "tracker"), 10.0)
    runs.take(RunStatus("r3", "api", "running", "requested"), 10.0)
    runs.take(RunStatus("r2", "tracker", "failed", "tracker", "lost frames"), 11.0)
    assert runs.active(12.0)  # r3
    assert not runs.active(71.0)  # r3 not heard of for a minute: its services are gone
