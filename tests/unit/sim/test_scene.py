"""Scene loading, rigs and trajectories: no rendering."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from services.sim import rigs, trajectories
from services.sim.scene import SceneError, build_scene
from services.sim.simulator import SimConfig, Simulation
from shared.rig import RigError, load_rig

FIXTURES = Path(__file__).parents[2] / "fixtures"
UR5_JOINTS = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
UR5_DH = {"d1": 0.089159, "a2": 0.425, "a3": 0.39225, "d4": 0.10915, "d5": 0.09465, "d6": 0.0823}


@pytest.fixture(scope="module")
def ur5():
    return build_scene(None, None, texture=False, rng=np.random.default_rng(0))


def test_builtin_arm_has_the_ur5_joints_and_dimensions(ur5):
    assert [j.name for j in ur5.joints] == UR5_JOINTS
    assert all(j.type == "revolute" for j in ur5.joints)
    ur5.set_qpos(np.zeros(6))  # straight up: the DH offsets appear directly between joint anchors
    _, anchors = ur5.joint_axes_world()
    assert anchors[1, 2] == pytest.approx(UR5_DH["d1"])
    assert anchors[2, 2] - anchors[1, 2] == pytest.approx(UR5_DH["a2"])
    assert anchors[3, 2] - anchors[2, 2] == pytest.approx(UR5_DH["a3"])
    assert anchors[4, 1] - anchors[0, 1] == pytest.approx(UR5_DH["d4"])
    assert anchors[5, 2] - anchors[4, 2] == pytest.approx(UR5_DH["d5"])
    body = ur5.body_poses()[ur5.body_names.index("wrist_3_link")]
    flange = ur5.data.geom_xpos[ur5.model.geom("flange").id]
    assert flange[1] - body[1, 3] == pytest.approx(UR5_DH["d6"])
    assert ur5.link_names == [
        "world",
        *[f"{n}_link" for n in ["shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3"]],
    ]


@pytest.mark.parametrize(
    ("xml", "match"),
    [
        (None, "does not exist"),
        ("<mujoco><worldbody><body><geom size='.1'/></body>", "invalid MJCF"),
        (
            "<mujoco><worldbody><body name='b'><joint name='j' type='ball'/><geom size='.1'/></body></worldbody></mujoco>",
            r"no hinge or slide joint to move \(held at their initial pose: j \(ball\)\)",
        ),
        ("<mujoco><worldbody><body name='b'><geom size='.1'/></body></worldbody></mujoco>", "no hinge or slide"),
        (  # MuJoCo's second line names the element and the line
            "<mujoco><worldbody><body name='arm'><joint name='j' limited='true'/><geom size='.1'/></body></worldbody>"
            "</mujoco>",
            r"range\[0\] should be smaller than range\[1\] in joint; Element name 'j', id 0, line 1",
        ),
    ],
)
def test_bad_mjcf_is_refused_with_a_clear_message(tmp_path, xml, match):
    path = tmp_path / "m.xml"
    if xml is not None:
        path.write_text(xml)
    with pytest.raises(SceneError, match=match):
        build_scene(path, None, texture=True, rng=np.random.default_rng(0))


FREE_OBJECT = """<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 .01"/>
    <body name="box" pos="0.4 0 0.05"><freejoint name="loose"/><geom type="box" size=".05 .05 .05"/></body>
    <body name="link" pos="0 0 0.1">
      <joint name="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size=".02"/>
      <body name="ball_end" pos="0.2 0 0"><joint name="wobble" type="ball"/><geom size=".03"/></body>
    </body>
  </worldbody>
  <keyframe><key name="home" qpos="0.4 0 0.05 1 0 0 0  0.3  0.9239 0.3827 0 0"/></keyframe>
</mujoco>"""


def test_free_and_ball_joints_are_held_at_their_initial_pose(tmp_path):
    """A scene with a loose object on a free joint and a ball joint at the arm's end (dm_control's and Menagerie's
    MJCFs have both): the hinge moves, the free and ball joints stay at the home keyframe, and bodies on them
    belong to the link they are held to."""
    (tmp_path / "m.xml").write_text(FREE_OBJECT)
    scene = build_scene(tmp_path / "m.xml", None, texture=True, rng=np.random.default_rng(0))
    assert [(j.name, j.type) for j in scene.joints] == [("hinge", "revolute")]
    assert scene.held == ["loose (free)", "wobble (ball)"]
    assert scene.link_names == ["world", "link"]
    assert scene.links[scene.body_names.index("box")] == "world"
    assert scene.links[scene.body_names.index("ball_end")] == "link"
    assert scene.home.tolist() == [0.3]
    for q in (0.3, -1.0):
        scene.set_qpos(np.array([q]))
        box = scene.body_poses()[scene.body_names.index("box")]
        np.testing.assert_allclose(box[:3, 3], [0.4, 0.0, 0.05])
        end = scene.body_poses()[scene.body_names.index("ball_end")]
        link = scene.body_poses()[scene.body_names.index("link")]
        tilt = np.degrees(np.arccos(np.clip((np.trace(link[:3, :3].T @ end[:3, :3]) - 1) / 2, -1, 1)))
        assert tilt == pytest.approx(45.0, abs=0.01)
    axes, _ = scene.joint_axes_world()
    np.testing.assert_allclose(axes, [[0.0, 0.0, 1.0]])


def test_user_mjcf_gets_generated_textures():
    scene = build_scene(FIXTURES / "gantry.xml", None, texture=True, rng=np.random.default_rng(0))
    assert all(scene.model.geom_matid >= 0)
    assert [(j.name, j.type) for j in scene.joints] == [("x", "prismatic"), ("y", "prismatic"), ("spin", "revolute")]


@pytest.mark.parametrize("kind", ["static", "single:elbow", "sequential", "multisine"])
def test_trajectories_stay_in_range_and_free_of_collisions(ur5, kind):
    spec = trajectories.TrajectorySpec.parse(kind, UR5_JOINTS)
    q = trajectories.generate(ur5, spec, 60, np.random.default_rng(3))
    lo = np.array([j.range[0] for j in ur5.joints])
    hi = np.array([j.range[1] for j in ur5.joints])
    assert q.shape == (60, 6)
    assert np.all(q >= lo) and np.all(q <= hi)
    np.testing.assert_allclose(q[0], ur5.home, atol=1e-9)
    for qk in q:
        ur5.set_qpos(qk)
        assert ur5.penetrating_contacts() == []
    moving = np.ptp(q, axis=0) > 1e-6
    expected = {"static": [], "single:elbow": [2], "sequential": range(6), "multisine": range(6)}[kind]
    assert list(np.flatnonzero(moving)) == list(expected)


def test_single_joint_sweep_uses_a_real_excursion(ur5):
    q = trajectories.generate(
        ur5, trajectories.TrajectorySpec("single", "shoulder_lift"), 100, np.random.default_rng(0)
    )
    assert np.ptp(q[:, 1]) > 0.5


def test_same_seed_same_trajectory_other_seed_differs(ur5):
    spec = trajectories.TrajectorySpec("multisine")
    a = trajectories.generate(ur5, spec, 50, np.random.default_rng(7))
    b = trajectories.generate(ur5, spec, 50, np.random.default_rng(7))
    c = trajectories.generate(ur5, spec, 50, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_colliding_trajectories_are_shrunk_until_free():
    xml = """<mujoco><compiler angle='radian'/><worldbody><geom name='wall' type='box' size='.05 .5 .5' pos='.45 0 .5'/>
      <body name='arm' pos='0 0 .5'><joint name='j' axis='0 0 1' range='-1.5 1.5' limited='true'/>
      <geom type='capsule' fromto='0 0 0 .5 0 0' size='.04'/></body></worldbody>
      <keyframe><key name='home' qpos='1.2'/></keyframe></mujoco>"""
    import mujoco

    from services.sim.scene import Scene

    scene = Scene(mujoco.MjSpec.from_string(xml))
    q = trajectories.generate(scene, trajectories.TrajectorySpec("single", "j"), 80, np.random.default_rng(0))
    for qk in q:
        scene.set_qpos(qk)
        assert scene.penetrating_contacts() == []
    assert np.ptp(q) > 0.1


@pytest.mark.parametrize(
    ("text", "match"),
    [("single:nope", "unknown joint 'nope'"), ("zigzag", "unknown trajectory"), ("static:x", "unknown")],
)
def test_bad_trajectory_names(text, match):
    with pytest.raises(trajectories.TrajectoryError, match=match):
        trajectories.TrajectorySpec.parse(text, UR5_JOINTS)


def test_default_rig_sees_every_link_over_the_trajectory(ur5):
    q = trajectories.generate(ur5, trajectories.TrajectorySpec("multisine"), 60, np.random.default_rng(0))
    cams = rigs.default_rig(ur5, q, 640, 480)
    assert len(cams) == 3
    for qk in q:
        ur5.set_qpos(qk)
        assert rigs.links_in_view(ur5, cams)


def _rig_file(tmp_path, **override):
    cam = {
        "id": "c0",
        "width": 64,
        "height": 48,
        "K": [50, 0, 31.5, 0, 50, 23.5, 0, 0, 1],
        "T_world_cam": np.eye(4).ravel().tolist(),
    }
    cam.update(override)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump({"cameras": [cam]}))
    return path


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"K": [1, 2, 3, 4]}, "K must be 3x3"),
        ({"K": [-50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]}, "focal lengths must be positive"),
        ({"T_world_cam": [1, 2, 3]}, "T_world_cam must be 4x4"),
        ({"width": 0}, "image size"),
    ],
)
def test_bad_rig_files_name_the_problem(tmp_path, override, match):
    with pytest.raises(RigError, match=match):
        load_rig(_rig_file(tmp_path, **override))


def test_simulation_refuses_zero_frames():
    with pytest.raises(ValueError, match="frames must be > 0"):
        Simulation.prepare(SimConfig(frames=0))
