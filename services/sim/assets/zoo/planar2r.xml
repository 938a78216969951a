<!-- Planar 2R arm on a table, after the ICINCO OBIK set-up: two links turning about vertical axes.
     The first link's hub sits on the pedestal (the geoms touch at home), the second link lies on the first,
     their hubs overlapping at the elbow. Plain rgba geoms only: the simulator gives them generated textures. -->
<mujoco model="planar2r">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 0"/>
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 0 1" damping="0.1"/>
    <geom contype="1" conaffinity="1"/>
    <default class="link">
      <geom type="box" rgba="0.85 0.55 0.15 1"/>
    </default>
    <default class="hub">
      <geom type="cylinder" rgba="0.3 0.3 0.35 1"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0 2.5" dir="0 0 -1" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.75 0.75 0.72 1"/>
    <geom name="table" type="box" size="0.45 0.45 0.02" pos="0 0 0.38" rgba="0.55 0.45 0.35 1"/>
    <geom name="table_leg" type="cylinder" size="0.05 0.18" pos="0 0 0.18" rgba="0.3 0.3 0.3 1"/>

    <body name="pedestal" pos="-0.15 0 0.4">
      <geom name="pedestal" class="hub" size="0.06 0.04" pos="0 0 0.04"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="shoulder" range="-150 150"/>
        <geom name="link1_hub" class="hub" size="0.045 0.0205" rgba="0.2 0.4 0.7 1"/>
        <geom name="link1_bar" class="link" size="0.14 0.025 0.015" pos="0.14 0 0"/>
        <body name="link2" pos="0.28 0 0.035">
          <joint name="elbow" range="-140 140"/>
          <geom name="link2_hub" class="hub" size="0.035 0.02" rgba="0.2 0.6 0.4 1"/>
          <geom name="link2_bar" class="link" size="0.11 0.02 0.012" pos="0.11 0 0" rgba="0.8 0.25 0.3 1"/>
          <geom name="tip" type="sphere" size="0.02" pos="0.22 0 0" rgba="0.95 0.9 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0.4 1.2"/>
  </keyframe>
</mujoco>
