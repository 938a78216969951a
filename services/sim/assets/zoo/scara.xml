<!-- A SCARA (R R P R): a column, an inner arm and an outer arm turning about vertical axes, a quill sliding
     vertically through the outer arm's tip and a tool flange turning on the quill. The inner arm rests on the
     column (their geoms overlap at home), the outer arm on the inner one, the quill passes through the outer
     arm. Gradient and checker textures on the arms, plain rgba geoms on the quill and the tool. -->
<mujoco model="scara">
  <compiler angle="degree" autolimits="true"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.7 0.7 0.68" rgb2="0.5 0.5 0.48" width="128" height="128"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <texture name="column" type="cube" builtin="gradient" rgb1="0.9 0.9 0.92" rgb2="0.3 0.3 0.35" width="64" height="64"/>
    <material name="column" texture="column"/>
    <texture name="inner" type="cube" builtin="checker" rgb1="0.1 0.35 0.75" rgb2="0.9 0.9 0.95" mark="edge"
             markrgb="0.1 0.1 0.1" width="32" height="32"/>
    <material name="inner" texture="inner" texrepeat="3 1"/>
    <texture name="outer" type="cube" builtin="checker" rgb1="0.95 0.55 0.1" rgb2="0.2 0.2 0.2" width="32" height="32"/>
    <material name="outer" texture="outer" texrepeat="3 1"/>
  </asset>

  <default>
    <joint type="hinge" axis="0 0 1" damping="0.5"/>
    <geom contype="1" conaffinity="1"/>
  </default>

  <worldbody>
    <light name="key" pos="0.5 -0.8 2" dir="-0.3 0.5 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="floor"/>

    <body name="column">
      <geom name="foot" type="box" size="0.12 0.12 0.015" pos="0 0 0.015" material="column"/>
      <geom name="column" type="cylinder" size="0.07 0.2" pos="0 0 0.22" material="column"/>
      <body name="inner_arm" pos="0 0 0.455">
        <joint name="j1" range="-130 130"/>
        <geom name="inner_hub" type="cylinder" size="0.075 0.036" material="inner"/>
        <geom name="inner_beam" type="box" size="0.16 0.05 0.03" pos="0.16 0 0" material="inner"/>
        <body name="outer_arm" pos="0.32 0 0.065">
          <joint name="j2" range="-145 145"/>
          <geom name="outer_hub" type="cylinder" size="0.06 0.032" material="outer"/>
          <geom name="outer_beam" type="box" size="0.13 0.045 0.025" pos="0.13 0 0" material="outer"/>
          <geom name="outer_head" type="cylinder" size="0.05 0.04" pos="0.26 0 0.01" material="outer"/>
          <body name="quill" pos="0.26 0 0">
            <joint name="j3" type="slide" range="-0.18 0.02"/>
            <geom name="quill" type="cylinder" size="0.012 0.15" pos="0 0 0" rgba="0.75 0.75 0.78 1"/>
            <body name="tool" pos="0 0 -0.16">
              <joint name="j4" range="-360 360"/>
              <geom name="flange" type="cylinder" size="0.025 0.008" rgba="0.25 0.25 0.3 1"/>
              <geom name="tool_bar" type="box" size="0.045 0.01 0.01" pos="0 0 -0.018" rgba="0.8 0.2 0.2 1"/>
              <geom name="tool_pin" type="cylinder" size="0.006 0.02" pos="0.035 0 -0.04" rgba="0.9 0.9 0.2 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0.3 -1.0 -0.06 0"/>
  </keyframe>
</mujoco>
