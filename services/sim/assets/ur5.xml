<!-- A UR5-class arm built from primitives with the UR5's published kinematic dimensions (DH, metres):
     d1 = 0.089159, a2 = 0.425, a3 = 0.39225, d4 = 0.10915 (= 0.13585 - 0.1197 + 0.093), d5 = 0.09465, d6 = 0.0823.
     Zero configuration: the arm points straight up; the keyframe "home" is a bent working pose.
     Each link carries its own random-dot material so that keypoint detectors find features. -->
<mujoco model="ur5">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <map znear="0.05" zfar="12"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.82 0.78 0.70" rgb2="0.35 0.33 0.30" mark="random"
             random="0.2" markrgb="0.05 0.05 0.05" width="64" height="64"/>
    <material name="floor" texture="floor" texrepeat="10 10"/>
    <texture name="t_base" type="cube" builtin="flat" rgb1="0.25 0.25 0.28" mark="random" random="0.35" markrgb="0.95 0.95 0.9" width="20" height="20"/>
    <texture name="t_shoulder" type="cube" builtin="flat" rgb1="0.15 0.35 0.65" mark="random" random="0.35" markrgb="1 0.95 0.6" width="20" height="20"/>
    <texture name="t_upper" type="cube" builtin="flat" rgb1="0.75 0.75 0.78" mark="random" random="0.35" markrgb="0.1 0.2 0.5" width="20" height="20"/>
    <texture name="t_fore" type="cube" builtin="flat" rgb1="0.70 0.45 0.20" mark="random" random="0.35" markrgb="0.05 0.1 0.15" width="20" height="20"/>
    <texture name="t_w1" type="cube" builtin="flat" rgb1="0.20 0.55 0.30" mark="random" random="0.35" markrgb="0.95 0.9 0.95" width="20" height="20"/>
    <texture name="t_w2" type="cube" builtin="flat" rgb1="0.60 0.20 0.25" mark="random" random="0.35" markrgb="0.9 0.95 0.7" width="20" height="20"/>
    <texture name="t_w3" type="cube" builtin="flat" rgb1="0.45 0.30 0.60" mark="random" random="0.35" markrgb="0.95 0.95 0.5" width="20" height="20"/>
    <material name="m_base" texture="t_base"/>
    <material name="m_shoulder" texture="t_shoulder"/>
    <material name="m_upper" texture="t_upper"/>
    <material name="m_fore" texture="t_fore"/>
    <material name="m_w1" texture="t_w1"/>
    <material name="m_w2" texture="t_w2"/>
    <material name="m_w3" texture="t_w3"/>
  </asset>
  <default>
    <joint type="hinge" range="-3.14159 3.14159"/>
    <geom contype="1" conaffinity="1"/>
  </default>
  <worldbody>
    <light name="key" pos="1.5 -1.5 3" dir="-0.5 0.5 -1" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <light name="fill" pos="-2 1 2.5" dir="1 -0.5 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" size="2.5 2.5 0.05" material="floor"/>
    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" size="0.08 0.0125" pos="0 0 0.0125" material="m_base"/>
      <body name="shoulder_link" pos="0 0 0.089159">
        <joint name="shoulder_pan" axis="0 0 1"/>
        <geom name="shoulder_col" type="cylinder" size="0.06 0.035" pos="0 0 0.01" material="m_shoulder"/>
        <geom name="shoulder_hub" type="cylinder" size="0.06 0.065" pos="0 0.07 0" euler="1.5708 0 0" material="m_shoulder"/>
        <body name="upper_arm_link" pos="0 0.13585 0">
          <joint name="shoulder_lift" axis="0 1 0"/>
          <geom name="upper_hub" type="cylinder" size="0.06 0.05" pos="0 0.01 0" euler="1.5708 0 0" material="m_upper"/>
          <geom name="upper_tube" type="capsule" fromto="0 0 0.09 0 0 0.36" size="0.05" material="m_upper"/>
          <body name="forearm_link" pos="0 -0.1197 0.425">
            <joint name="elbow" axis="0 1 0"/>
            <geom name="fore_hub" type="cylinder" size="0.05 0.05" pos="0 0 0" euler="1.5708 0 0" material="m_fore"/>
            <geom name="fore_tube" type="capsule" fromto="0 0 0.08 0 0 0.33" size="0.04" material="m_fore"/>
            <body name="wrist_1_link" pos="0 0 0.39225">
              <joint name="wrist_1" axis="0 1 0"/>
              <geom name="w1" type="cylinder" size="0.045 0.04" pos="0 0.03 0" euler="1.5708 0 0" material="m_w1"/>
              <body name="wrist_2_link" pos="0 0.093 0">
                <joint name="wrist_2" axis="0 0 1"/>
                <geom name="w2" type="cylinder" size="0.045 0.04" pos="0 0 0.06" material="m_w2"/>
                <body name="wrist_3_link" pos="0 0 0.09465">
                  <joint name="wrist_3" axis="0 1 0"/>
                  <geom name="w3" type="cylinder" size="0.045 0.03" pos="0 0.035 0" euler="1.5708 0 0" material="m_w3"/>
                  <geom name="flange" type="box" size="0.04 0.012 0.04" pos="0 0.0823 0" material="m_w3"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0.3 -0.7 1.4 -0.7 0.4 0"/>
  </keyframe>
</mujoco>
