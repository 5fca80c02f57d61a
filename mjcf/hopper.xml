<!--
  RP hopper (planner/robots/hopper.py): every number of the robot lives here alone. The
  planner reads its joints, ranges, motors, masses, inertias, sites (its named points),
  the foot's contact rows and the standing keyframe from this tree;
  `ciddp check-robot hopper` holds that model against MuJoCo's to 1e-9.

  Coordinates (qpos = the planner's q, no offsets, no sign flips):
    x, z   slide joints of the base (no rotation joint: the base translates only)
    theta  hip hinge about -y, so theta > 0 swings the foot towards +x
    r      prismatic leg along the thigh's -z: qpos = hip-to-foot length;
           the shank's body origin is the foot point (site "foot")
-->
<mujoco model="hopper">
  <compiler angle="radian" autolimits="true"/>

  <!--
    integrator="Euler": MuJoCo's Euler is semi-implicit (qd' = qd + dt qdd, then
    q' = q + dt qd'), the planner's own discretisation, so in free flight the plant
    and the planner model agree to round-off. There is no joint damping, so the
    implicit-damping part of Euler does nothing.
    cone="elliptic": the planner's cone is |lam_t| <= mu lam_n in the plane; the
    elliptic cone is exactly that (the y friction direction has a zero Jacobian
    row for this planar robot), while a pyramid approximates it with edges and
    couples normal and friction forces. Elliptic needs the Newton (or CG) solver:
    Newton is the default.
    impratio="10": friction constraints 10x stiffer than the normal one, so a
    standing foot does not creep sideways under hip torque (soft friction in
    MuJoCo "slips" a little even inside the cone; impratio > 1 is the documented
    remedy for elliptic cones). The slip limit mu N itself is unchanged.
    autoreset disabled: MuJoCo would otherwise silently reset the state to qpos0
    on a NaN/diverging acceleration; the plant must see the failure and raise.
  -->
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
    <!-- No damping/armature/friction: the planner has none. Joint limits are hard stops with
         the contact's stiffness (MuJoCo's default 20 ms limit let r overshoot 0.45 m by 2.4 cm
         and theta 0.8 rad by 0.26 rad under full actuation; these keep it to ~1 mm / 0.001 rad). -->
    <joint damping="0" armature="0" frictionloss="0"
           solreflimit="0.002 1" solimplimit="0.99 0.999 0.001 0.5 2"/>
    <motor gear="1" ctrllimited="true"/>
    <!-- Visual geoms never collide and carry no mass (every body has an explicit <inertial>). -->
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <!--
      Foot-ground contact: stiff enough to be a robot on a hard floor, not a trampoline.
      solref="0.002 1": time constant 2 ms (= 2 timesteps, the smallest MuJoCo accepts
        without clamping), critically damped. The touchdown penetration scales with
        v * timeconst: MuJoCo's default 20 ms let a prototype sink 4-7 cm; 2 ms gives
        a few mm at 2 m/s (measured in tests/test_plant.py).
      solimp="0.99 0.999 0.001": impedance 0.99 at first touch rising to 0.999 within
        1 mm of penetration: the constraint is nearly hard (the steady sink under the
        full weight is micrometres), the small remaining softness keeps the solver
        well conditioned.
      friction="0.8": the planner's mu (only the sliding coefficient matters at condim 3).
      priority="1" on the foot: its friction and solver parameters win in the foot-floor
      contact, so the plant's friction override (PlantSettings.friction) acts by
      changing the foot geom alone.
    -->
    <default class="contact">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0 0"
            solref="0.002 1" solimp="0.99 0.999 0.001 0.5 2" margin="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 -1 4" dir="0 0.25 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" class="contact" type="plane" size="0 0 0.05" material="grid"/>

    <body name="base" pos="0 0 0">
      <!-- The camera follows the robot's centre of mass, looking along +y at the x-z plane. -->
      <camera name="track" mode="trackcom" pos="0 -1.4 0.3" xyaxes="1 0 0 0 0.2 1" fovy="45"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <!-- base: 3.0 kg at the hip; it never rotates, so its rotational inertia is unused. -->
      <inertial pos="0 0 0" mass="3.0" diaginertia="0.01 0.01 0.01"/>
      <geom name="base" class="visual" type="box" size="0.08 0.05 0.04" material="body"/>
      <!-- Sites: the planner's named points (the robot file's drawing and base point name them). -->
      <site name="base" pos="0 0 0" size="0.004"/>

      <body name="thigh" pos="0 0 0">
        <joint name="theta" type="hinge" axis="0 -1 0" range="-0.8 0.8"/>
        <!-- thigh: 0.3 kg, COM 0.10 m down the leg, 0.002 kg m^2 about its COM (about y). -->
        <inertial pos="0 0 -0.10" mass="0.3" diaginertia="0.002 0.002 0.0002"/>
        <site name="thigh_com" pos="0 0 -0.10" size="0.004"/>
        <geom name="thigh" class="visual" type="capsule" fromto="0 0 0  0 0 -0.14" size="0.018" material="body"/>

        <body name="shank" pos="0 0 0">
          <joint name="r" type="slide" axis="0 0 -1" range="0.15 0.45"/>
          <!-- shank + foot: 0.2 kg with its COM at the foot point, 0.001 kg m^2 about it. -->
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.001 0.001 0.0001"/>
          <geom name="shank" class="visual" type="capsule" fromto="0 0 0.01  0 0 0.30" size="0.009" material="leg"/>
          <!-- Foot sphere: centre 0.01 m up the leg, so its lowest point is the foot point
               when the leg is vertical (at |theta| = 0.8 it sits 3 mm higher: 0.01 (1 - cos theta)). -->
          <geom name="foot" class="contact" type="sphere" pos="0 0 0.01" size="0.01"
                priority="1" material="foot"/>
          <site name="foot" pos="0 0 0" size="0.004"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="tau" joint="theta" ctrlrange="-10 10"/>
    <motor name="f" joint="r" ctrlrange="-80 80"/>
  </actuator>

  <keyframe>
    <key name="stand" qpos="0 0.3 0 0.3"/>
  </keyframe>
</mujoco>
