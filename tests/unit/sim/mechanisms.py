"""Inline MJCFs for the rig and excitation tests: a tiny arm (links of a few centimetres) and a wide gantry (a
3 m bridge stroke carrying a short hoist and a small turning tool), both without lights of their own, and an arm
hung from a ceiling slab."""

from pathlib import Path

TINY = """
<mujoco model="tiny_test">
  <compiler angle="radian"/>
  <worldbody>
    <geom name="floor" type="plane" size="0.3 0.3 0.01"/>
    <geom name="base" type="cylinder" size="0.012 0.006" pos="0 0 0.006"/>
    <body name="turret" pos="0 0 0.014">
      <joint name="yaw" type="hinge" axis="0 0 1" range="-2 2"/>
      <geom name="turret" type="box" size="0.008 0.008 0.006" pos="0 0 0.004"/>
      <body name="link1" pos="0 0 0.012">
        <joint name="pitch" type="hinge" axis="0 1 0" range="-1 1"/>
        <geom name="link1" type="box" size="0.004 0.004 0.018" pos="0 0 0.02"/>
        <body name="tip" pos="0 0 0.04">
          <joint name="slide" type="slide" axis="0 0 1" range="-0.004 0.004"/>
          <geom name="tip" type="box" size="0.003 0.003 0.008" pos="0 0 0.01"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

WIDE = """
<mujoco model="wide_test">
  <compiler angle="radian"/>
  <worldbody>
    <geom name="floor" type="plane" size="4 4 0.05"/>
    <geom name="rail_a" type="box" size="1.6 0.05 0.05" pos="0 -0.5 1.0"/>
    <geom name="rail_b" type="box" size="1.6 0.05 0.05" pos="0 0.5 1.0"/>
    <body name="bridge" pos="0 0 1.12">
      <joint name="x" type="slide" axis="1 0 0" range="-1.4 1.4"/>
      <geom name="beam" type="box" size="0.06 0.56 0.05"/>
      <body name="trolley" pos="0 0 -0.12">
        <joint name="z" type="slide" axis="0 0 1" range="-0.05 0.05"/>
        <geom name="hoist" type="box" size="0.05 0.05 0.05"/>
        <body name="tool" pos="0 0 -0.12">
          <joint name="yaw" type="hinge" axis="0 0 1" range="-3 3"/>
          <geom name="tool" type="box" size="0.025 0.08 0.03"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

CEILING = """
<mujoco>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom type="plane" size="3 3 0.1"/>
    <geom name="ceiling" type="box" size="1.5 1.5 0.05" pos="0 0 2.0"/>
    <body name="link1" pos="0 0 1.95">
      <joint name="j1" axis="0 0 1" range="-2 2"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.04"/>
      <body name="link2" pos="0 0 -0.3">
        <joint name="j2" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.035"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def write(directory: Path, name: str) -> Path | None:
    """The MJCF ``name`` ("ur5": None, the built-in arm; "tiny"; "wide"; "ceiling") written under ``directory``."""
    if name == "ur5":
        return None
    path = directory / f"{name}.xml"
    path.write_text({"tiny": TINY, "wide": WIDE, "ceiling": CEILING}[name])
    return path
