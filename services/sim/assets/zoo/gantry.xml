<!-- A gantry crane: a bridge rolling on two rails (x), a trolley crossing the bridge's two girders (y), a hoist
     lowering a hook block on a thin telescopic mast between the girders (z) and a rotating tool under it (yaw).
     The bridge's end trucks rest on the rails at home (their geoms overlap by 2 mm), the trolley sits on the
     girders, the mast passes through the trolley. Long strokes: the bridge travels 1.6 m, the hoist 0.5 m.
     The frame and the bridge carry MJCF checker textures, the trolley and the hoist are plain rgba geoms, the
     tool a plain-colour material. -->
<mujoco model="gantry">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 -9.81"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <map znear="0.05" zfar="20"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.3 0.32 0.35" rgb2="0.55 0.57 0.6" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
    <texture name="steel" type="cube" builtin="checker" rgb1="0.85 0.6 0.1" rgb2="0.25 0.2 0.1" mark="random"
             random="0.2" markrgb="1 1 1" width="64" height="64"/>
    <material name="steel" texture="steel" texrepeat="2 2"/>
    <texture name="girder" type="cube" builtin="checker" rgb1="0.15 0.3 0.6" rgb2="0.8 0.82 0.85" width="32" height="32"/>
    <material name="girder" texture="girder"/>
    <material name="hook" rgba="0.85 0.15 0.1 1"/>
  </asset>

  <default>
    <joint type="slide" damping="5"/>
    <geom contype="1" conaffinity="1"/>
    <default class="frame">
      <geom type="box" material="steel"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="grid"/>

    <body name="frame">
      <geom name="post_fl" class="frame" size="0.04 0.04 0.5" pos="1.1 -0.6 0.5"/>
      <geom name="post_fr" class="frame" size="0.04 0.04 0.5" pos="1.1 0.6 0.5"/>
      <geom name="post_bl" class="frame" size="0.04 0.04 0.5" pos="-1.1 -0.6 0.5"/>
      <geom name="post_br" class="frame" size="0.04 0.04 0.5" pos="-1.1 0.6 0.5"/>
      <geom name="rail_l" class="frame" size="1.2 0.04 0.03" pos="0 -0.6 1.03"/>
      <geom name="rail_r" class="frame" size="1.2 0.04 0.03" pos="0 0.6 1.03"/>
    </body>

    <!-- the end trucks sit on the rails, sunk 2 mm into them -->
    <body name="bridge" pos="0 0 1.098">
      <joint name="bridge_x" axis="1 0 0" range="-0.8 0.8"/>
      <geom name="truck_l" type="box" size="0.12 0.05 0.04" pos="0 -0.6 0" material="girder"/>
      <geom name="truck_r" type="box" size="0.12 0.05 0.04" pos="0 0.6 0" material="girder"/>
      <geom name="girder_front" type="box" size="0.03 0.66 0.05" pos="0.08 0 0.09" material="girder"/>
      <geom name="girder_back" type="box" size="0.03 0.66 0.05" pos="-0.08 0 0.09" material="girder"/>
      <body name="trolley" pos="0 0 0.19">
        <joint name="trolley_y" axis="0 1 0" range="-0.45 0.45"/>
        <geom name="trolley" type="box" size="0.13 0.08 0.05" rgba="0.2 0.6 0.3 1"/>
        <geom name="winch" type="cylinder" size="0.035 0.07" pos="0 0 0.07" euler="1.5708 0 0" rgba="0.25 0.25 0.25 1"/>
        <body name="hoist" pos="0 0 -0.45">
          <joint name="hoist_z" axis="0 0 1" range="-0.25 0.25"/>
          <geom name="mast" type="cylinder" size="0.006 0.3" pos="0 0 0.3" rgba="0.1 0.1 0.1 1"/>
          <geom name="block" type="box" size="0.05 0.04 0.035" rgba="0.9 0.75 0.1 1"/>
          <body name="tool" pos="0 0 -0.05">
            <joint name="tool_yaw" type="hinge" axis="0 0 1" range="-3 3"/>
            <geom name="swivel" type="cylinder" size="0.02 0.015" material="hook"/>
            <geom name="hook_bar" type="box" size="0.07 0.012 0.012" pos="0 0 -0.03" material="hook"/>
            <geom name="hook_tip" type="box" size="0.012 0.012 0.025" pos="0.06 0 -0.055" material="hook"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0 0 0"/>
  </keyframe>
</mujoco>
