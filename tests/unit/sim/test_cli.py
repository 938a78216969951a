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


def test_a_recording_that_fails_says_why_and_leaves_no_output_in_the_way(tmp_path, monkeypatch, capsys):
    """Where a frame cannot be written (a full disk, say), one line says so and the partial dataset is removed:
    the same command can run again."""
    from services.sim import recorder

    def full(path, image):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder, "write_depth", full)
    out = tmp_path / "out"
    assert main(["sim", "record", "--out", str(out), "--frames", "2", "--width", "32", "--height", "24"]) == 2
    assert f"cannot write the recording {out}: No space left on device" in capsys.readouterr().err
    assert not out.exists()


def test_record_says_which_bodies_move_with_more_than_one_joint(tmp_path, capsys):
    """dm_control's walker moves its torso on two slides and a hinge from the world: obik learns one joint
    between two links, and says before recording that it will report the torso as moving more freely."""
    walker = "tests/fixtures/styles/walker.xml"
    args = ["sim", "record", "--mjcf", walker, "--out", str(tmp_path / "w"), "--frames", "2"]
    assert main([*args, "--width", "64", "--height", "48"]) == 0
    err = capsys.readouterr().err
    assert "body torso has 3 joints (rootz, rootx, rooty)" in err
    assert err.count("joints (") == 1  # the legs' bodies have one joint each
