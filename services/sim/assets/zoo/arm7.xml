<!-- A 7-DoF arm with the proportions of a Franka Panda (d1 = 0.333, d3 = 0.316, a4 = 0.0825, d5 = 0.384,
     a7 = 0.088, flange 0.107 m), built from primitives. Written the way menagerie models are: a visual class
     (no contacts, plain-colour materials) and a collision class (group 3, not rendered), world-aligned body
     frames at the zero configuration, and a "home" keyframe in a bent working pose. -->
<mujoco model="arm7">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 -9.81" timestep="0.002"/>
  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <map znear="0.02"/>
  </visual>

  <asset>
    <material name="white" rgba="0.92 0.92 0.9 1"/>
    <material name="off_white" rgba="0.85 0.86 0.88 1" specular="0.2"/>
    <material name="dark" rgba="0.18 0.18 0.2 1"/>
    <material name="floor" rgba="0.6 0.62 0.6 1"/>
  </asset>

  <default>
    <default class="arm7">
      <joint type="hinge" armature="0.1" damping="1"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" material="white"/>
      </default>
      <default class="collision">
        <geom group="3" type="capsule"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="1 -1 2.5" dir="-0.4 0.4 -1" diffuse="0.6 0.6 0.6"/>
    <light name="fill" pos="-1.5 1 2" dir="0.6 -0.4 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="floor"/>

    <body name="link0" childclass="arm7">
      <geom name="link0_v" class="visual" type="cylinder" size="0.075 0.07" pos="0 0 0.07" material="dark"/>
      <geom name="link0_c" class="collision" type="cylinder" size="0.075 0.07" pos="0 0 0.07"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom name="link1_v" class="visual" type="cylinder" size="0.06 0.105" pos="0 0 -0.09"/>
        <geom name="link1_c" class="collision" size="0.06" fromto="0 0 -0.2 0 0 -0.02"/>
        <body name="link2">
          <joint name="joint2" axis="0 1 0" range="-1.7628 1.7628"/>
          <geom name="link2_hub" class="visual" type="cylinder" size="0.06 0.065" euler="1.5708 0 0"/>
          <geom name="link2_v" class="visual" type="capsule" size="0.055" fromto="0 0 0.02 0 0 0.2"/>
          <geom name="link2_c" class="collision" size="0.06" fromto="0 0 0 0 0 0.2"/>
          <body name="link3" pos="0 0 0.316">
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom name="link3_v" class="visual" type="cylinder" size="0.055 0.06" pos="0 0 -0.06" material="off_white"/>
            <geom name="link3_c" class="collision" size="0.055" fromto="0 0 -0.1 0 0 0"/>
            <body name="link4" pos="0.0825 0 0">
              <joint name="joint4" axis="0 -1 0" range="-3.0718 -0.0698"/>
              <geom name="link4_hub" class="visual" type="cylinder" size="0.055 0.06" euler="1.5708 0 0" material="dark"/>
              <geom name="link4_v" class="visual" type="capsule" size="0.05" fromto="0 0 0.03 -0.0825 0 0.16"/>
              <geom name="link4_c" class="collision" size="0.05" fromto="0 0 0 -0.0825 0 0.16"/>
              <body name="link5" pos="-0.0825 0 0.384">
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                <geom name="link5_v" class="visual" type="capsule" size="0.045" fromto="0 0 -0.2 0 0 -0.03" material="off_white"/>
                <geom name="link5_rib" class="visual" type="box" size="0.012 0.03 0.06" pos="0 0.045 -0.12" material="dark"/>
                <geom name="link5_c" class="collision" size="0.045" fromto="0 0 -0.2 0 0 -0.03"/>
                <body name="link6">
                  <joint name="joint6" axis="0 -1 0" range="-0.0175 3.7525"/>
                  <geom name="link6_hub" class="visual" type="cylinder" size="0.045 0.05" euler="1.5708 0 0"/>
                  <geom name="link6_arm" class="visual" type="box" size="0.045 0.035 0.03" pos="0.05 0 0"/>
                  <geom name="link6_c" class="collision" size="0.045" fromto="0 0 0 0.06 0 0"/>
                  <body name="link7" pos="0.088 0 0">
                    <joint name="joint7" axis="0 0 -1" range="-2.8973 2.8973"/>
                    <geom name="link7_v" class="visual" type="cylinder" size="0.038 0.03" pos="0 0 -0.04" material="dark"/>
                    <geom name="flange" class="visual" type="cylinder" size="0.03 0.006" pos="0 0 -0.076"/>
                    <geom name="hand" class="visual" type="box" size="0.025 0.09 0.025" pos="0 0 -0.107"/>
                    <geom name="hand_c" class="collision" type="box" size="0.025 0.09 0.025" pos="0 0 -0.107"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0.3 0 -2.0 0 2.3 0.785"/>
  </keyframe>
</mujoco>
