<!--
  Cart-pole (planner/robots/cartpole.py): every number of the robot lives here alone (the
  planner reads its joints, motor, masses, inertias and sites from this tree).
  qpos = the planner's q = (x, theta), no offsets, no sign flips:
    x      cart slide joint along +x, frictionless, unlimited
    theta  pole hinge about -y: theta = 0 hanging (the pole body points down),
           theta > 0 swings the tip towards +x, theta = pi upright
  `ciddp check-robot cartpole` holds the limits, M(q), c(q, qd) and the sites against the planner.
-->
<mujoco model="cartpole">
  <compiler angle="radian" autolimits="true"/>

  <!--
    integrator="Euler": MuJoCo's Euler is semi-implicit, the planner's discretisation.
    Contact is disabled: the planner's cart-pole has none (the rail is the slide joint,
    the pole swings through the cart freely). autoreset disabled so a diverging state
    reaches the plant, which raises, instead of being silently reset.
  -->
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler">
    <flag contact="disable" autoreset="disable"/>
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
    <material name="cart" rgba="0.2 0.35 0.7 1"/>
    <material name="pole" rgba="0.9 0.6 0.2 1"/>
    <material name="rail" rgba="0.4 0.4 0.4 1"/>
  </asset>

  <default>
    <joint damping="0" armature="0" frictionloss="0"/>
    <motor gear="1" ctrllimited="true"/>
    <!-- Geoms are visual only: no collisions, no mass (explicit <inertial> everywhere). -->
    <geom contype="0" conaffinity="0" group="1"/>
  </default>

  <worldbody>
    <light name="sun" pos="0 -1 4" dir="0 0.25 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <!-- The rail is the planner's z = 0; the floor sits 1 m below it, so the hanging
         pole (0.6 m) clears it. The floor is for looks only (contact is disabled). -->
    <geom name="floor" type="plane" pos="0 0 -1" size="0 0 0.05" material="grid"/>
    <geom name="rail" type="capsule" fromto="-5 0.03 0  5 0.03 0" size="0.01" material="rail"/>

    <body name="cart" pos="0 0 0">
      <!-- The camera follows the cart along the rail, looking along +y at the x-z plane. -->
      <camera name="track" mode="track" pos="0 -2.3 0" xyaxes="1 0 0 0 0 1" fovy="45"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <!-- cart: 1.0 kg; it never rotates, so its rotational inertia is unused. -->
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.01 0.01 0.01"/>
      <geom name="cart" type="box" size="0.1 0.04 0.05" material="cart"/>
      <!-- Sites: the planner's named points (the robot file's drawing names them). -->
      <site name="cart" pos="0 0 0" size="0.01"/>

      <body name="pole" pos="0 0 0">
        <joint name="theta" type="hinge" axis="0 -1 0"/>
        <!-- pole: uniform rod 0.6 m, 0.3 kg, COM 0.3 m from the pivot,
             m L^2 / 12 = 0.009 kg m^2 about its COM (about y). -->
        <inertial pos="0 0 -0.3" mass="0.3" diaginertia="0.009 0.009 0.00001"/>
        <geom name="pole" type="capsule" fromto="0 0 0  0 0 -0.6" size="0.012" material="pole"/>
        <site name="pole_com" pos="0 0 -0.3" size="0.01"/>
        <site name="tip" pos="0 0 -0.6" size="0.01"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="F" joint="x" ctrlrange="-30 30"/>
  </actuator>
</mujoco>
