<!-- A tiny 3R mechanism, links of a few centimetres (a desk-top micro manipulator): a 2 cm base, a turret turning
     about z, two thin pitch links of 4 and 3 cm and a 6 mm probe tip. Each link has its own MJCF random-dot
     texture; the tip is a plain rgba geom. -->
<mujoco model="tiny">
  <compiler angle="degree" autolimits="true"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <map znear="0.005"/>
  </visual>

  <asset>
    <texture name="t_base" type="cube" builtin="flat" rgb1="0.3 0.3 0.32" mark="random" random="0.3" markrgb="0.9 0.9 0.8" width="16" height="16"/>
    <texture name="t_turret" type="cube" builtin="flat" rgb1="0.7 0.25 0.2" mark="random" random="0.3" markrgb="1 0.9 0.6" width="16" height="16"/>
    <texture name="t_link1" type="cube" builtin="flat" rgb1="0.2 0.4 0.7" mark="random" random="0.3" markrgb="1 1 0.7" width="16" height="16"/>
    <texture name="t_link2" type="cube" builtin="flat" rgb1="0.25 0.6 0.3" mark="random" random="0.3" markrgb="0.95 0.9 0.95" width="16" height="16"/>
    <material name="base" texture="t_base"/>
    <material name="turret" texture="t_turret"/>
    <material name="link1" texture="t_link1"/>
    <material name="link2" texture="t_link2"/>
  </asset>

  <default>
    <joint type="hinge" damping="0.01"/>
    <geom contype="1" conaffinity="1"/>
  </default>

  <worldbody>
    <light name="key" pos="0.1 -0.1 0.5" dir="-0.2 0.2 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="0.5 0.5 0.01" rgba="0.8 0.8 0.78 1"/>

    <body name="base">
      <geom name="base" type="box" size="0.01 0.01 0.006" pos="0 0 0.006" material="base"/>
      <body name="turret" pos="0 0 0.012">
        <joint name="yaw" axis="0 0 1" range="-160 160"/>
        <geom name="turret" type="cylinder" size="0.008 0.008" pos="0 0 0.008" material="turret"/>
        <body name="link1" pos="0 0 0.02">
          <joint name="pitch1" axis="0 1 0" range="-80 80"/>
          <geom name="link1" type="box" size="0.004 0.003 0.02" pos="0 0 0.018" material="link1"/>
          <body name="link2" pos="0 0.006 0.04">
            <joint name="pitch2" axis="0 1 0" range="-135 135"/>
            <geom name="link2" type="box" size="0.015 0.0025 0.003" pos="0.013 0 0" material="link2"/>
            <geom name="tip" type="sphere" size="0.003" pos="0.03 0 0" rgba="0.95 0.85 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0.3 0.6"/>
  </keyframe>
</mujoco>
