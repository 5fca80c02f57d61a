<!--
  Sagittal quadruped (planner/robots/quadruped.py): every number of the robot lives here
  alone. The planner reads its joints, ranges, armature, motors, masses, inertias, sites
  (its named points), the feet's lowest points and contact rows and the standing keyframe
  from this tree; `ciddp check-robot quadruped` holds that model against MuJoCo's to 1e-9.

  Each hip and knee carries 0.01 kg m^2 of armature, the motors' reflected rotor inertia:
  a rotor of ~1e-4 kg m^2 (a 60-80 mm brushless motor sized for a few N m) behind a ~7:1
  gear reflects 1e-4 * 7^2 = 0.005 kg m^2, and a lumped leg is a left/right pair, two
  motors per joint. The links alone make an unloaded leg very light for its torque limits
  (a shank about its knee ~0.0013 kg m^2 against 30 N m): without the rotors a swinging
  shank reaches 180 rad/s within 50 ms in the planner's rollouts, and the bound and the
  pronk diverge within 2 s even with the planner's own model as the plant. Real leg
  actuators carry this inertia; leaving it out would model a robot that cannot be built.

  Coordinates (qpos = the planner's q, no offsets, no sign flips):
    x, z       slide joints of the trunk: its centre of mass (the trunk body's origin)
    pitch      hinge about -y through the trunk's COM, so pitch > 0 raises the front
    hip_*      hinge about -y at the hip, 0 = thigh along the trunk's downward normal
    knee_*     hinge about -y at the knee, relative to the thigh (negative: folded back)
  Each leg's shank ends in the foot sphere's centre (site "<leg>_foot").
-->
<mujoco model="quadruped">
  <compiler angle="radian" autolimits="true"/>

  <!-- The same solver options as mjcf/hopper.xml, for the same reasons (see there):
       semi-implicit Euler like the planner, the elliptic cone (the planner's planar
       friction cone), impratio 10 against creep, no silent reset on divergence. -->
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
    <texture name="sky" type="skybox" builtin="gradient" width="256" height="256"
             rgb1="0.6 0.75 0.9" rgb2="0.95 0.95 1"/>
    <material name="body" rgba="0.2 0.35 0.7 1"/>
    <material name="leg" rgba="0.75 0.75 0.78 1"/>
    <material name="foot" rgba="0.9 0.3 0.2 1"/>
  </asset>

  <default>
    <!-- No damping/friction: the planner has none. The trunk's slides and pitch have no
         armature; each hip and knee carries its motors' reflected rotor inertia
         (see the header, set on those joints below). Joint limits are
         stiff hard stops. -->
    <joint damping="0" armature="0" frictionloss="0"
           solreflimit="0.002 1" solimplimit="0.99 0.999 0.001 0.5 2"/>
    <motor gear="1" ctrllimited="true"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <!-- Foot-ground contact as in mjcf/hopper.xml: 2 ms critically damped, nearly hard
         impedance, the planner's mu; the feet have priority so that the plant's friction
         override acts on them alone. conaffinity="0" on the feet: they touch the floor,
         never each other. -->
    <default class="contact">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0 0"
            solref="0.002 1" solimp="0.99 0.999 0.001 0.5 2" margin="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 -1 4" dir="0 0.25 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" class="contact" type="plane" size="0 0 0.05" material="grid"/>

    <body name="trunk" pos="0 0 0">
      <camera name="track" mode="trackcom" pos="0 -1.6 0.3" xyaxes="1 0 0 0 0.2 1" fovy="45"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 -1 0"/>
      <!-- trunk: 5.0 kg, 0.07 kg m^2 about y at its COM (x and z are unused in the plane). -->
      <inertial pos="0 0 0" mass="5.0" diaginertia="0.02 0.07 0.07"/>
      <geom name="trunk" class="visual" type="box" size="0.22 0.06 0.04" material="body"/>
      <!-- Sites: the planner's named points (the robot file's drawing and base point name them). -->
      <site name="base" pos="0 0 0" size="0.005"/>

      <body name="front_thigh" pos="0.2 0 0">
        <joint name="hip_front" type="hinge" axis="0 -1 0" range="-1.6 1.6" armature="0.01"/>
        <!-- thigh: 0.4 kg, COM at mid-length (0.1 m), 0.0013 kg m^2 about y at its COM. -->
        <inertial pos="0 0 -0.1" mass="0.4" diaginertia="0.0013 0.0013 0.0001"/>
        <site name="front_hip" pos="0 0 0" size="0.005"/>
        <site name="front_thigh_com" pos="0 0 -0.1" size="0.004"/>
        <geom name="front_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.2" size="0.018"
              material="body"/>

        <body name="front_shank" pos="0 0 -0.2">
          <joint name="knee_front" type="hinge" axis="0 -1 0" range="-2.6 -0.1" armature="0.01"/>
          <!-- shank: 0.1 kg, COM at mid-length (0.1 m), 0.0003 kg m^2; the foot is massless. -->
          <inertial pos="0 0 -0.1" mass="0.1" diaginertia="0.0003 0.0003 0.00002"/>
          <site name="front_knee" pos="0 0 0" size="0.005"/>
          <site name="front_shank_com" pos="0 0 -0.1" size="0.004"/>
          <geom name="front_shank" class="visual" type="capsule" fromto="0 0 0  0 0 -0.18" size="0.01"
                material="leg"/>
          <!-- Foot sphere at the shank's end: its lowest point is the planner's contact point. -->
          <geom name="front_foot" class="contact" type="sphere" pos="0 0 -0.2" size="0.02"
                priority="1" conaffinity="0" material="foot"/>
          <site name="front_foot" pos="0 0 -0.2" size="0.004"/>
        </body>
      </body>

      <body name="hind_thigh" pos="-0.2 0 0">
        <joint name="hip_hind" type="hinge" axis="0 -1 0" range="-1.6 1.6" armature="0.01"/>
        <inertial pos="0 0 -0.1" mass="0.4" diaginertia="0.0013 0.0013 0.0001"/>
        <site name="hind_hip" pos="0 0 0" size="0.005"/>
        <site name="hind_thigh_com" pos="0 0 -0.1" size="0.004"/>
        <geom name="hind_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.2" size="0.018"
              material="body"/>

        <body name="hind_shank" pos="0 0 -0.2">
          <joint name="knee_hind" type="hinge" axis="0 -1 0" range="-2.6 -0.1" armature="0.01"/>
          <inertial pos="0 0 -0.1" mass="0.1" diaginertia="0.0003 0.0003 0.00002"/>
          <site name="hind_knee" pos="0 0 0" size="0.005"/>
          <site name="hind_shank_com" pos="0 0 -0.1" size="0.004"/>
          <geom name="hind_shank" class="visual" type="capsule" fromto="0 0 0  0 0 -0.18" size="0.01"
                material="leg"/>
          <geom name="hind_foot" class="contact" type="sphere" pos="0 0 -0.2" size="0.02"
                priority="1" conaffinity="0" material="foot"/>
          <site name="hind_foot" pos="0 0 -0.2" size="0.004"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="hip_front" joint="hip_front" ctrlrange="-20 20"/>
    <motor name="knee_front" joint="knee_front" ctrlrange="-30 30"/>
    <motor name="hip_hind" joint="hip_hind" ctrlrange="-20 20"/>
    <motor name="knee_hind" joint="knee_hind" ctrlrange="-30 30"/>
  </actuator>

  <keyframe>
    <!-- Standing: hips 0.7, knees -1.4, trunk COM at 0.4 cos(0.7) + 0.02 m. -->
    <key name="stand" qpos="0 0.325936874913795 0 0.7 -1.4 0.7 -1.4"/>
  </keyframe>
</mujoco>
