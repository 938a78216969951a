"""A model written for rendering brings cameras of its own (dm_control's suite has a fixed one and one that follows
the mechanism): the recording's rig is fitted to the mechanism unless the user asks for the MJCF's fixed world
cameras, and it says which of those it left out."""

import re

import pytest
import yaml

from services.cli import main
from services.sim.simulator import SimConfig, Simulation
from shared.rig import RigError

CARTPOLE = """
<mujoco model="cart">
  <option><flag contact="disable"/></option>
  <worldbody>
    <light pos="0 0 4"/>
    <camera name="front" pos="0 -4 1" zaxis="0 -1 0"/>
    <camera name="follow" mode="targetbody" target="cart" pos="0 -2 2"/>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <geom name="rail" type="capsule" pos="0 0.08 1" zaxis="1 0 0" size="0.02 1.5"/>
    <body name="cart" pos="0 0 1">
      <joint name="slider" type="slide" axis="1 0 0" range="-1 1"/>
      <geom name="cart" type="box" size="0.18 0.12 0.08"/>
      <body name="pole">
        <joint name="hinge" axis="0 1 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.8" size="0.04"/>
        %s
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _mjcf(tmp_path, body_camera=""):
    path = tmp_path / "cart.xml"
    text = CARTPOLE % body_camera
    if body_camera:  # only cameras that move: the follower and one on the pole
        text = text.replace('<camera name="front" pos="0 -4 1" zaxis="0 -1 0"/>', "")
    path.write_text(text)
    return path


def test_without_a_rig_the_cameras_are_fitted_and_the_mjcfs_fixed_ones_named(tmp_path):
    sim = Simulation.prepare(SimConfig(mjcf=_mjcf(tmp_path), frames=4, width=64, height=48))
    assert len(sim.cameras) == 3 and "front" not in {c.id for c in sim.cameras}
    assert sim.unused_cameras == ("front",)  # the follower is no stationary camera: never a candidate


def test_the_mjcfs_fixed_world_cameras_on_request(tmp_path):
    sim = Simulation.prepare(SimConfig(mjcf=_mjcf(tmp_path), mjcf_cameras=True, frames=4, width=64, height=48))
    assert [c.id for c in sim.cameras] == ["front"] and sim.unused_cameras == ()


def test_asking_for_the_mjcfs_cameras_where_none_stands_still_names_them(tmp_path):
    mjcf = _mjcf(tmp_path, '<camera name="tip" pos="0 0 0.9"/>')
    with pytest.raises(RigError, match=re.escape("no fixed world camera (follow, tip: moving")):
        Simulation.prepare(SimConfig(mjcf=mjcf, mjcf_cameras=True, frames=4, width=64, height=48))


def test_sim_record_says_which_mjcf_cameras_it_left_out(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["sim", "record", "--mjcf", str(_mjcf(tmp_path)), "--out", str(out), "--frames", "2"]
    assert main([*args, "--width", "64", "--height", "48"]) == 0
    assert "the MJCF's cameras (front) are not used" in capsys.readouterr().err
    assert len(yaml.safe_load((out / "rig.yaml").read_text())["cameras"]) == 3


def test_an_unnamed_world_camera_is_named_and_rendered_at_a_size_beyond_the_mjcfs_buffer(tmp_path):
    """dm_control's models leave cameras unnamed and set an offscreen buffer of their own (``offwidth``): asked
    for, such a camera renders at the size asked, under the name it is listed by."""
    text = CARTPOLE.replace('<camera name="front"', "<camera") % ""
    text = text.replace("<option>", '<visual><global offwidth="32" offheight="24"/></visual><option>')
    (tmp_path / "cart.xml").write_text(text)
    sim = Simulation.prepare(SimConfig(mjcf=tmp_path / "cart.xml", mjcf_cameras=True, frames=2, width=64, height=48))
    assert [c.id for c in sim.cameras] == ["camera0"]
    frame = next(sim.frames())
    assert frame.rgb.shape == (1, 48, 64, 3) and (frame.depth_mm > 0).any()


def test_the_fitted_rig_takes_ids_the_mjcfs_cameras_leave_free(tmp_path):
    path = tmp_path / "cart.xml"
    path.write_text(CARTPOLE.replace('name="front"', 'name="cam0"') % "")
    sim = Simulation.prepare(SimConfig(mjcf=path, frames=2, width=64, height=48))
    assert [c.id for c in sim.cameras] == ["cam1", "cam2", "cam3"] and sim.unused_cameras == ("cam0",)
    assert next(sim.frames()).rgb.shape[0] == 3
