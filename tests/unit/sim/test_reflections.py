"""A reflective floor (dm_control's and Menagerie's scenes give theirs reflectance 0.2) mirrors the moving links:
rendered so, its keypoints move with them on the floor's depth, phantom bodies to learn. Recordings leave the
mirror out unless asked."""

import numpy as np
import pytest

from services.sim.simulator import SimConfig, Simulation

MIRROR = """
<mujoco model="mirror">
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4" width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="4 4" reflectance="0.3"/>
  </asset>
  <worldbody>
    <light pos="0 0 3"/>
    <geom name="floor" type="plane" size="1 1 0.1" material="grid"/>
    <body name="arm" pos="0 0 0.1">
      <joint name="yaw" axis="0 0 1" range="-2 2"/>
      <geom name="arm" type="box" size="0.3 0.04 0.04" pos="0.3 0 0" rgba="1 0.9 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize(("reflections", "mirrored"), [(False, False), (True, True)])
def test_the_floor_mirrors_the_arm_only_when_asked(tmp_path, reflections, mirrored):
    path = tmp_path / "mirror.xml"
    path.write_text(MIRROR)
    config = SimConfig(mjcf=path, frames=2, width=160, height=120, texture=False, reflections=reflections)
    sim = Simulation.prepare(config)
    renderer = sim.renderer()
    try:
        views = []
        for yaw in (-1.0, 1.0):  # the arm on either side
            sim.scene.set_qpos(np.array([yaw]))
            views.append(renderer.render(segmentation=True))
    finally:
        renderer.close()
    floor = (views[0].body == 0) & (views[1].body == 0)  # the floor's own pixels in both (the arm on neither)
    change = np.abs(views[0].rgb.astype(int) - views[1].rgb.astype(int)).max(-1)[floor]
    assert floor.sum() > 1000
    assert ((change > 20).mean() > 0.01) == mirrored, (change > 20).mean()
