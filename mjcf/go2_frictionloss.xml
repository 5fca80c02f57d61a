<!--
  go2_frictionloss: the plant-mismatch variant of mjcf/go2.xml, that file with two changes only
  (the model's name, and frictionloss 0.2 N m on every leg joint: Coulomb friction in the joints,
  which the planner's model does not have). tests/test_go2_model.py holds the two files to that.
-->
<!--
  Go2-like quadruped (issue 25): a 3-D quadruped with Unitree Go2's published masses, inertias,
  lengths, joint ranges and motor limits, written from those numbers with primitive geoms only.
  planner/robots/go2.py is its robot file; tests/test_go2_model.py holds planner.tree against MuJoCo
  on it and controller/go2_probe.py measures its model's size and cost.

  Coordinates (qpos = q, no offsets; nq = nv = 18, nu = 12):
    x, y, z            slide joints of the trunk along the world axes (the trunk's origin, which
                       is 0.021 m behind its centre of mass)
    yaw, pitch, roll   hinges of the trunk about z, then the turned y, then the turned x
                       (R = Rz(yaw) Ry(pitch) Rx(roll)): a floating base as six 1-DoF joints
    <leg>_abduct       hip abduction about the trunk's x at (+-0.1934, +-0.0465, 0), +-1.047 rad
    <leg>_flex         hip flexion about y, 0.0955 m outboard of the abduction axis; 0 = thigh
                       straight down, positive swings the foot backwards
    <leg>_knee         knee about y at the thigh's end (0.213 m), relative to the thigh; always
                       negative (the calf folded forwards, the knee pointing backwards)
  Legs in the order FL, FR, RL, RR (front/rear, left/right; left is +y). Each calf ends in the
  foot sphere's centre, 0.213 m from the knee: the contact geom <leg> (radius 0.022 m, mu 0.8)
  and the site <leg>_foot.

  Masses: trunk 6.921, per leg hip 0.678 + thigh 1.152 + calf 0.241 kg, 15.205 kg in all; the feet
  are massless (every body has an explicit inertial, so the geoms add no mass). The hip link's
  centre of mass is not among the published numbers: it sits on the abduction axis here.

  Every leg joint has armature 0.01 kg m^2 (the motors' reflected rotor inertia) and damping
  2 N m s/rad; the floating base's six joints have neither (they are not physical joints).
  mjcf/go2_frictionloss.xml is this file with frictionloss 0.2 N m on every leg joint, the
  plant-mismatch variant (the planner's model has no Coulomb friction).

  Standing (keyframe "stand"): abduction 0, flexion 0.9 rad, knee -1.8 rad. The published standing
  height of the trunk origin, 0.27 m, puts the foot centres at 0.27 - 2 (0.213 cos 0.9) = 0.0052 m,
  16.8 mm below the 0.022 m radius (the feet 16.8 mm into the ground); the keyframe's trunk
  height 0.2868 m is the one that puts the feet on the ground (centres at 0.022 m).
-->
<mujoco model="go2_frictionloss">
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
    <texture name="sky" type="skybox" builtin="gradient" width="256" height="256"
             rgb1="0.6 0.75 0.9" rgb2="0.95 0.95 1"/>
    <material name="body" rgba="0.2 0.35 0.7 1"/>
    <material name="leg" rgba="0.75 0.75 0.78 1"/>
    <material name="foot" rgba="0.9 0.3 0.2 1"/>
  </asset>

  <default>
    <!-- The floating base: no armature, damping or friction. Joint limits are stiff hard stops. -->
    <joint type="hinge" damping="0" armature="0" frictionloss="0"
           solreflimit="0.002 1" solimplimit="0.99 0.999 0.001 0.5 2"/>
    <motor gear="1" ctrllimited="true"/>
    <default class="leg">
      <joint armature="0.01" damping="2" frictionloss="0.2"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <!-- Foot-ground contact as in mjcf/hopper.xml: 2 ms critically damped, nearly hard impedance,
         mu 0.8. Only the feet touch the floor: every other geom is of class visual (contype 0,
         conaffinity 0), and the feet have conaffinity 0, so they never touch each other. The
         feet have priority so that the plant's friction override acts on them alone. -->
    <default class="contact">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0 0"
            solref="0.002 1" solimp="0.99 0.999 0.001 0.5 2" margin="0"/>
      <default class="foot">
        <geom type="sphere" size="0.022" priority="1" conaffinity="0" material="foot"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 -1 4" dir="0 0.25 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" class="contact" type="plane" size="0 0 0.05" material="grid"/>

    <body name="trunk" pos="0 0 0">
      <camera name="track" mode="trackcom" pos="0 -1.6 0.3" xyaxes="1 0 0 0 0.2 1" fovy="45"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" axis="0 0 1"/>
      <joint name="pitch" axis="0 1 0"/>
      <joint name="roll" axis="1 0 0"/>
      <!-- trunk: 6.921 kg, COM 0.021 m ahead of the origin, inertia about the COM in body axes. -->
      <inertial pos="0.021 0 0" mass="6.921" diaginertia="0.0245 0.0981 0.107"/>
      <!-- The published collision box, 0.376 x 0.0935 x 0.114 m; drawn only (only feet collide). -->
      <geom name="trunk" class="visual" type="box" size="0.188 0.04675 0.057" material="body"/>
      <site name="base" pos="0 0 0" size="0.005"/>
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <joint name="FL_abduct" class="leg" axis="1 0 0" range="-1.047 1.047"/>
        <inertial pos="0 0 0" mass="0.678" diaginertia="0.00048 0.00088 0.0006"/>
        <geom name="FL_hip" class="visual" type="capsule" fromto="0 0 0  0 0.0955 0" size="0.035"
              material="body"/>

        <body name="FL_thigh" pos="0 0.0955 0">
          <joint name="FL_flex" class="leg" axis="0 1 0" range="-1.571 3.491"/>
          <inertial pos="0 -0.022 -0.033" mass="1.152" diaginertia="0.0058 0.0059 0.0009"/>
          <geom name="FL_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.213" size="0.02"
                material="leg"/>

          <body name="FL_calf" pos="0 0 -0.213">
            <joint name="FL_knee" class="leg" axis="0 1 0" range="-2.723 -0.838"/>
            <inertial pos="0 0 -0.141" mass="0.241" diaginertia="0.0015 0.0015 0.00005"/>
            <geom name="FL_calf" class="visual" type="capsule" fromto="0 0 0  0 0 -0.19" size="0.012"
                  material="leg"/>
            <geom name="FL" class="foot" pos="0 0 -0.213"/>
            <site name="FL_foot" pos="0 0 -0.213" size="0.005"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <joint name="FR_abduct" class="leg" axis="1 0 0" range="-1.047 1.047"/>
        <inertial pos="0 0 0" mass="0.678" diaginertia="0.00048 0.00088 0.0006"/>
        <geom name="FR_hip" class="visual" type="capsule" fromto="0 0 0  0 -0.0955 0" size="0.035"
              material="body"/>

        <body name="FR_thigh" pos="0 -0.0955 0">
          <joint name="FR_flex" class="leg" axis="0 1 0" range="-1.571 3.491"/>
          <inertial pos="0 0.022 -0.033" mass="1.152" diaginertia="0.0058 0.0059 0.0009"/>
          <geom name="FR_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.213" size="0.02"
                material="leg"/>

          <body name="FR_calf" pos="0 0 -0.213">
            <joint name="FR_knee" class="leg" axis="0 1 0" range="-2.723 -0.838"/>
            <inertial pos="0 0 -0.141" mass="0.241" diaginertia="0.0015 0.0015 0.00005"/>
            <geom name="FR_calf" class="visual" type="capsule" fromto="0 0 0  0 0 -0.19" size="0.012"
                  material="leg"/>
            <geom name="FR" class="foot" pos="0 0 -0.213"/>
            <site name="FR_foot" pos="0 0 -0.213" size="0.005"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <joint name="RL_abduct" class="leg" axis="1 0 0" range="-1.047 1.047"/>
        <inertial pos="0 0 0" mass="0.678" diaginertia="0.00048 0.00088 0.0006"/>
        <geom name="RL_hip" class="visual" type="capsule" fromto="0 0 0  0 0.0955 0" size="0.035"
              material="body"/>

        <body name="RL_thigh" pos="0 0.0955 0">
          <joint name="RL_flex" class="leg" axis="0 1 0" range="-0.524 4.538"/>
          <inertial pos="0 -0.022 -0.033" mass="1.152" diaginertia="0.0058 0.0059 0.0009"/>
          <geom name="RL_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.213" size="0.02"
                material="leg"/>

          <body name="RL_calf" pos="0 0 -0.213">
            <joint name="RL_knee" class="leg" axis="0 1 0" range="-2.723 -0.838"/>
            <inertial pos="0 0 -0.141" mass="0.241" diaginertia="0.0015 0.0015 0.00005"/>
            <geom name="RL_calf" class="visual" type="capsule" fromto="0 0 0  0 0 -0.19" size="0.012"
                  material="leg"/>
            <geom name="RL" class="foot" pos="0 0 -0.213"/>
            <site name="RL_foot" pos="0 0 -0.213" size="0.005"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <joint name="RR_abduct" class="leg" axis="1 0 0" range="-1.047 1.047"/>
        <inertial pos="0 0 0" mass="0.678" diaginertia="0.00048 0.00088 0.0006"/>
        <geom name="RR_hip" class="visual" type="capsule" fromto="0 0 0  0 -0.0955 0" size="0.035"
              material="body"/>

        <body name="RR_thigh" pos="0 -0.0955 0">
          <joint name="RR_flex" class="leg" axis="0 1 0" range="-0.524 4.538"/>
          <inertial pos="0 0.022 -0.033" mass="1.152" diaginertia="0.0058 0.0059 0.0009"/>
          <geom name="RR_thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.213" size="0.02"
                material="leg"/>

          <body name="RR_calf" pos="0 0 -0.213">
            <joint name="RR_knee" class="leg" axis="0 1 0" range="-2.723 -0.838"/>
            <inertial pos="0 0 -0.141" mass="0.241" diaginertia="0.0015 0.0015 0.00005"/>
            <geom name="RR_calf" class="visual" type="capsule" fromto="0 0 0  0 0 -0.19" size="0.012"
                  material="leg"/>
            <geom name="RR" class="foot" pos="0 0 -0.213"/>
            <site name="RR_foot" pos="0 0 -0.213" size="0.005"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_abduct" joint="FL_abduct" ctrlrange="-23.7 23.7"/>
    <motor name="FL_flex" joint="FL_flex" ctrlrange="-23.7 23.7"/>
    <motor name="FL_knee" joint="FL_knee" ctrlrange="-45.43 45.43"/>
    <motor name="FR_abduct" joint="FR_abduct" ctrlrange="-23.7 23.7"/>
    <motor name="FR_flex" joint="FR_flex" ctrlrange="-23.7 23.7"/>
    <motor name="FR_knee" joint="FR_knee" ctrlrange="-45.43 45.43"/>
    <motor name="RL_abduct" joint="RL_abduct" ctrlrange="-23.7 23.7"/>
    <motor name="RL_flex" joint="RL_flex" ctrlrange="-23.7 23.7"/>
    <motor name="RL_knee" joint="RL_knee" ctrlrange="-45.43 45.43"/>
    <motor name="RR_abduct" joint="RR_abduct" ctrlrange="-23.7 23.7"/>
    <motor name="RR_flex" joint="RR_flex" ctrlrange="-23.7 23.7"/>
    <motor name="RR_knee" joint="RR_knee" ctrlrange="-45.43 45.43"/>
  </actuator>

  <keyframe>
    <key name="stand" qpos="0 0 0.2868 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
