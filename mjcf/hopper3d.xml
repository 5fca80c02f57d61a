<!--
  3-D hopper (issue 24, the planned `hopper3d`): the planar hopper's base, thigh and
  shank on a floating base and a universal hip. No robot file uses it yet; it is the
  3-D case tests/test_tree.py holds planner.tree against MuJoCo on.

  Coordinates (qpos = q, no offsets):
    x, y, z            slide joints of the base along the world axes (the base's origin is its centre)
    yaw, pitch, roll   hinges of the base about z, then the turned y, then the turned x
                       (R = Rz(yaw) Ry(pitch) Rx(roll)): a floating base as six 1-DoF joints
    hip_roll, hip_pitch  the thigh's universal hip at the base's centre: roll about x, then
                       pitch about the rolled y, each within +-0.8 rad
    r                  the prismatic leg along the thigh's -z: qpos = hip-to-foot length,
                       0.15 to 0.45 m; the shank's body origin is the foot point (site "foot")
  Standing: base z 0.3, r 0.3, every angle 0 (keyframe "stand").
-->
<mujoco model="hopper3d">
  <compiler angle="radian" autolimits="true"/>

  <!-- The solver options of mjcf/hopper.xml, for the same reasons (see there). -->
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler" cone="elliptic"
          impratio="10" solver="Newton" iterations="100" tolerance="1e-10">
    <flag autoreset="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.85 0.85 0.85" rgb2="0.55 0.6 0.65"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="body" rgba="0.2 0.35 0.7 1"/>
    <material name="leg" rgba="0.75 0.75 0.78 1"/>
    <material name="foot" rgba="0.9 0.3 0.2 1"/>
  </asset>

  <default>
    <joint damping="0" armature="0" frictionloss="0"
           solreflimit="0.002 1" solimplimit="0.99 0.999 0.001 0.5 2"/>
    <motor gear="1" ctrllimited="true"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="contact">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0 0"
            solref="0.002 1" solimp="0.99 0.999 0.001 0.5 2" margin="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 -1 4" dir="0 0.25 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" class="contact" type="plane" size="0 0 0.05" material="grid"/>

    <body name="base" pos="0 0 0">
      <camera name="track" mode="trackcom" pos="0 -1.4 0.3" xyaxes="1 0 0 0 0.2 1" fovy="45"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <joint name="roll" type="hinge" axis="1 0 0"/>
      <!-- base: a 3.0 kg box 0.2 x 0.2 x 0.1 m, m (b^2 + c^2) / 12 about its centre. -->
      <inertial pos="0 0 0" mass="3.0" diaginertia="0.0125 0.0125 0.02"/>
      <geom name="base" class="visual" type="box" size="0.1 0.1 0.05" material="body"/>
      <site name="base" pos="0 0 0" size="0.004"/>

      <body name="thigh" pos="0 0 0">
        <joint name="hip_roll" type="hinge" axis="1 0 0" range="-0.8 0.8"/>
        <joint name="hip_pitch" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
        <!-- thigh: 0.3 kg, COM 0.10 m down the leg; 0.002 about both horizontal axes, 0.0002 about the leg. -->
        <inertial pos="0 0 -0.10" mass="0.3" diaginertia="0.002 0.002 0.0002"/>
        <site name="thigh_com" pos="0 0 -0.10" size="0.004"/>
        <geom name="thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.14" size="0.018" material="body"/>

        <body name="shank" pos="0 0 0">
          <joint name="r" type="slide" axis="0 0 -1" range="0.15 0.45"/>
          <!-- shank + foot: 0.2 kg with its COM at the foot point; 0.001 / 0.0001 kg m^2. -->
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.001 0.001 0.0001"/>
          <geom name="shank" class="visual" type="capsule" fromto="0 0 0.02  0 0 0.30" size="0.009" material="leg"/>
          <!-- Foot sphere: centre 0.02 m up the leg, so its lowest point is the foot point when the
               leg is vertical. -->
          <geom name="foot" class="contact" type="sphere" pos="0 0 0.02" size="0.02"
                priority="1" material="foot"/>
          <site name="foot" pos="0 0 0" size="0.004"/>
          <site name="foot_centre" pos="0 0 0.02" size="0.004"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="tau_roll" joint="hip_roll" ctrlrange="-10 10"/>
    <motor name="tau_pitch" joint="hip_pitch" ctrlrange="-10 10"/>
    <motor name="f" joint="r" ctrlrange="-80 80"/>
  </actuator>

  <keyframe>
    <key name="stand" qpos="0 0 0.3 0 0 0 0 0 0.3"/>
  </keyframe>
</mujoco>
