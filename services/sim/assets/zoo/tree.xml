<!-- A tree: a four-joint arm (yaw, shoulder, elbow, wrist roll) ending in a palm that carries two fingers of a
     parallel gripper, each on its own slide (the palm has two children). The turret sits in the base (their
     geoms overlap at home); the fingers are thin plates a few millimetres thick. A checker-textured base,
     plain-colour materials on the arm, plain rgba fingers. -->
<mujoco model="tree">
  <compiler angle="radian" autolimits="true"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="base" type="cube" builtin="checker" rgb1="0.2 0.2 0.22" rgb2="0.6 0.6 0.62" width="32" height="32"/>
    <material name="base" texture="base" texrepeat="2 2"/>
    <material name="arm" rgba="0.2 0.45 0.8 1"/>
    <material name="joint" rgba="0.25 0.25 0.28 1"/>
    <material name="palm" rgba="0.85 0.85 0.82 1"/>
  </asset>

  <default>
    <joint type="hinge" damping="0.5"/>
    <geom contype="1" conaffinity="1"/>
    <default class="finger">
      <joint type="slide" range="0 0.035"/>
      <geom type="box" size="0.025 0.004 0.012" pos="0.02 0 0" rgba="0.9 0.6 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0.6 -0.6 1.8" dir="-0.3 0.3 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.7 0.72 0.7 1"/>

    <body name="base">
      <geom name="base" type="cylinder" size="0.08 0.05" pos="0 0 0.05" material="base"/>
      <body name="turret" pos="0 0 0.1">
        <joint name="yaw" axis="0 0 1" range="-2.5 2.5"/>
        <geom name="turret" type="cylinder" size="0.065 0.05" pos="0 0 0.045" material="joint"/>
        <body name="upper_arm" pos="0 0 0.12">
          <joint name="shoulder" axis="0 1 0" range="-1.2 1.5"/>
          <geom name="shoulder_hub" type="cylinder" size="0.05 0.05" euler="1.5708 0 0" material="joint"/>
          <geom name="upper_arm" type="capsule" size="0.035" fromto="0 0 0.04 0 0 0.33" material="arm"/>
          <body name="forearm" pos="0 0 0.35">
            <joint name="elbow" axis="0 1 0" range="-0.5 2.2"/>
            <geom name="elbow_hub" type="cylinder" size="0.04 0.045" euler="1.5708 0 0" material="joint"/>
            <geom name="forearm" type="capsule" size="0.028" fromto="0.03 0 0 0.28 0 0" material="arm"/>
            <body name="palm" pos="0.32 0 0">
              <joint name="wrist" axis="1 0 0" range="-2.8 2.8"/>
              <geom name="wrist" type="cylinder" size="0.03 0.025" euler="0 1.5708 0" material="joint"/>
              <geom name="palm" type="box" size="0.015 0.05 0.025" pos="0.04 0 0" material="palm"/>
              <body name="finger_left" pos="0.055 0.012 0" childclass="finger">
                <joint name="finger_left" axis="0 1 0"/>
                <geom name="finger_left"/>
              </body>
              <body name="finger_right" pos="0.055 -0.012 0" childclass="finger">
                <joint name="finger_right" axis="0 -1 0"/>
                <geom name="finger_right"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0.3 0.6 0 0.015 0.015"/>
  </keyframe>
</mujoco>
