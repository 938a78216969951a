"""`obik sim record` bad input: one clear line and exit 2."""

import numpy as np
import pytest
import yaml

from services.cli import main

BALL = "<mujoco><worldbody><body name='b'><joint name='j' type='ball'/><geom size='.1'/></body></worldbody></mujoco>"


def _rig(tmp_path, K):
    path = tmp_path / "rig.yaml"
    cam = {"id": "c0", "width": 64, "height": 48, "K": K, "T_world_cam": np.eye(4).ravel().tolist()}
    path.write_text(yaml.safe_dump({"cameras": [cam]}))
    return str(path)


@pytest.mark.parametrize(
    ("make_args", "message"),
    [
        (lambda p: ["--mjcf", str(p / "missing.xml")], "does not exist"),
        (lambda p: ["--mjcf", str(_write(p / "bad.xml", "<mujoco><worldbody>"))], "invalid MJCF"),
        (
            lambda p: ["--mjcf", str(_write(p / "ball.xml", BALL))],
            "no hinge or slide joint to move (held at their initial pose: j (ball))",
        ),
        (lambda p: ["--rig", _rig(p, [1, 2, 3])], "K must be 3x3"),
        (lambda p: ["--rig", _rig(p, [0, 0, 31.5, 0, 50, 23.5, 0, 0, 1])], "focal lengths must be positive"),
        (lambda p: ["--trajectory", "single:knee"], "unknown joint 'knee'"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys, make_args, message):
    code = main(["sim", "record", "--out", str(tmp_path / "out"), "--frames", "2", *make_args(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert err.strip().count("\n") == 0


@pytest.mark.parametrize("frames", ["0", "-3", "many"])
def test_non_positive_frames_is_a_usage_error(tmp_path, capsys, frames):
    with pytest.raises(SystemExit) as exc:
        main(["sim", "record", "--out", str(tmp_path), "--frames", frames])
    assert exc.value.code == 2
    assert "--frames" in capsys.readouterr().err


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("precious")
    assert main(["sim", "record", "--out", str(tmp_path), "--frames", "1", "--width", "32", "--height", "24"]) == 2
    assert "not an empty directory" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "precious"


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("made_by_the_user", [False, True])
def test_a_recording_that_fails_says_why_and_leaves_no_output_in_the_way(
    tmp_path, monkeypatch, capsys, made_by_the_user
):
    """Where a frame cannot be written (a full disk, say), one line says so and what the run wrote is removed:
    the same command can run again. An empty folder the user gave stays (emptied)."""
    from services.sim import recorder

    def full(path, image):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder, "write_depth", full)
    out = tmp_path / "out"
    if made_by_the_user:
        out.mkdir()
    assert main(["sim", "record", "--out", str(out), "--frames", "2", "--width", "32", "--height", "24"]) == 2
    assert f"cannot write the recording {out}: No space left on device" in capsys.readouterr().err
    assert out.exists() == made_by_the_user and (not out.exists() or not any(out.iterdir()))


def test_record_says_which_bodies_move_with_more_than_one_joint(tmp_path, capsys):
    """dm_control's walker moves its torso on two slides and a hinge from the world: obik learns one joint
    between two links, and says before recording that it will report the torso as moving more freely."""
    walker = "tests/fixtures/styles/walker.xml"
    args = ["sim", "record", "--mjcf", walker, "--out", str(tmp_path / "w"), "--frames", "2"]
    assert main([*args, "--width", "64", "--height", "48"]) == 0
    err = capsys.readouterr().err
    assert "body torso has 3 joints (rootz, rootx, rooty)" in err
    assert err.count("joints (") == 1  # the legs' bodies have one joint each


UNSEEN_LINKS = """<mujoco>
  <worldbody>
    <geom type="box" size="0.06 0.06 0.03" pos="0 0 0.03"/>
    <body name="arm" pos="0 0 0.06">
      <joint name="j1" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.25" size="0.03"/>
      <geom type="sphere" size="0.05" pos="0 0 0.3" group="3"/>
      <body name="virtual" pos="0 0 0.27">
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="wrist_x" axis="1 0 0" range="-60 60"/>
        <geom type="sphere" size="0.02" rgba="1 0 0 0"/>
        <body name="hand">
          <joint name="wrist_y" axis="0 1 0" range="-60 60"/>
          <geom type="box" size="0.03 0.03 0.06" pos="0 0 0.07"/>
          <body name="tcp" pos="0 0 0.15">
            <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
            <joint name="tcp_slide" type="slide" axis="0 0 1" range="-0.03 0.03"/>
            <site name="tcp" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_record_says_which_links_no_camera_can_see(tmp_path, capsys):
    """Menagerie's tool frames are sites and its universal wrists carry one hinge on a body without geoms (here
    one invisible, alpha 0): neither can be learned, and the record says so, and why, before it renders."""
    path = _write(tmp_path / "unseen.xml", UNSEEN_LINKS)
    args = ["sim", "record", "--mjcf", str(path), "--out", str(tmp_path / "u"), "--frames", "2"]
    assert main([*args, "--width", "64", "--height", "48"]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "has no visible geom" in line]
    assert len(said) == 2
    assert said[0].startswith("link tcp ") and "moves nothing the cameras see" in said[0]
    assert said[1].startswith("link virtual ") and "the joints on either side of it will be seen as one" in said[1]


def test_sites_are_not_rendered(tmp_path):
    """A site (a tool frame's marker) is no surface: the recording's depth is the same without it."""
    from services.sim.simulator import SimConfig, Simulation

    hand = '<geom type="box" size="0.03 0.03 0.06" pos="0 0 0.07"/>'
    depths = []
    for extra in ('<site name="marker" size="0.05" pos="0 0.06 0.07"/>', ""):
        path = _write(tmp_path / f"site{len(depths)}.xml", UNSEEN_LINKS.replace(hand, hand + extra))
        sim = Simulation.prepare(SimConfig(mjcf=path, frames=2, width=64, height=48, depth_noise="none"))
        depths.append(next(sim.frames()).depth_mm)
    np.testing.assert_array_equal(depths[0], depths[1])


SMALL_TIP = """<mujoco>
  <worldbody>
    <geom type="box" size="0.08 0.08 0.03" pos="0 0 0.03"/>
    <body name="arm" pos="0 0 0.06">
      <joint name="yaw" axis="0 0 1"/>
      <geom type="box" size="0.03 0.03 0.2" pos="0 0 0.2"/>
      <body name="tip" pos="0 0 0.42">
        <joint name="tip_slide" type="slide" axis="1 0 0" range="-0.02 0.02"/>
        <geom type="box" size="0.006 0.006 0.006"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_record_says_which_links_the_images_show_small(tmp_path, capsys):
    """A 12 mm tip on a 40 cm arm at 640x480: a few hundred pixels at most, so few keypoints and tracks off by a
    large share of it (the zoo tree's fingers, the gantry's tool); the record says so and what to change."""
    path = _write(tmp_path / "tip.xml", SMALL_TIP)
    assert main(["sim", "record", "--mjcf", str(path), "--out", str(tmp_path / "t"), "--frames", "2"]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "px in any camera's view" in line]
    assert len(said) == 1 and said[0].startswith("link tip shows at most ")
    assert int(said[0].split("at most ")[1].split()[0]) < 1000 and "--width/--height" in said[0]


TOWER_CRANE = """<mujoco>
  <worldbody>
    <geom type="box" size="0.4 0.4 3" pos="0 0 3"/>
    <body name="slew" pos="0 0 6.2">
      <joint name="slew" axis="0 0 1" range="-1.5 1.5"/>
      <geom type="box" size="3 0.25 0.25" pos="2.5 0 0.45"/>
      <body name="trolley" pos="2.5 0 0">
        <joint name="trolley" type="slide" axis="1 0 0" range="-1.5 2.5"/>
        <geom type="box" size="0.3 0.35 0.15"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_record_says_which_links_stand_too_far_for_the_depth_noise(tmp_path, capsys):
    """A 6 m jib: the rig that fits it stands so far off that the default depth noise at the trolley is several
    centimetres (a crane at this scale got no tracks on its trolley); the record says so, and not without the
    noise."""
    path = _write(tmp_path / "crane.xml", TOWER_CRANE)
    args = ["sim", "record", "--mjcf", str(path), "--frames", "2"]
    assert main([*args, "--out", str(tmp_path / "noisy")]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "the depth noise there" in line]
    assert said and any(line.startswith("link trolley is ") for line in said)
    metres = float(said[0].split(" is ")[1].split(" m ")[0])
    noise_mm = int(said[0].split("noise there is ")[1].split(" mm")[0])
    assert metres > 4 and noise_mm > 25 and "--rig" in said[0]
    assert main([*args, "--out", str(tmp_path / "clean"), "--depth-noise", "none"]) == 0
    assert "the depth noise there" not in capsys.readouterr().err
