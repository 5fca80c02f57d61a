<!--
  A test model for tests/test_tree.py (not a robot): it reaches every path of
  controller.mjcf_tree and planner.tree - rotated body frames (quat, euler), a
  fullinertia, inertia from geoms, hinges about skew axes through off-origin
  anchors, two joints in one body, a welded body, a branch, joint references
  (qpos0), armature, damping, springs with springref, geared motors and a skew gravity.
-->
<mujoco model="skew">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0.7 -1.3 -9.6"/>
  <worldbody>
    <body name="root" pos="0.1 -0.2 0.5" quat="0.9 0.1 -0.3 0.2">
      <joint name="s0" type="slide" axis="0.3 0.4 1" ref="0.05" armature="0.2" damping="1.5"/>
      <joint name="h0" type="hinge" axis="1 -2 0.5" pos="0.05 0.02 -0.03" ref="0.3"
             damping="0.4" stiffness="3" springref="0.2"/>
      <inertial pos="0.02 -0.01 0.03" mass="2.0" fullinertia="0.05 0.04 0.03 0.004 -0.002 0.003"/>
      <site name="root_site" pos="0.1 0.05 -0.02"/>
      <body name="arm" pos="0.2 0 -0.1" euler="0.4 -0.2 0.9">
        <joint name="h1" type="hinge" axis="0.2 0.9 -0.4" pos="-0.03 0.01 0.02" range="-1 1"
               armature="0.03" damping="0.2"/>
        <geom name="arm" type="capsule" fromto="0 0 0  0.1 -0.05 -0.25" size="0.02" density="900"/>
        <site name="arm_tip" pos="0.1 -0.05 -0.25"/>
        <body name="welded" pos="0.1 -0.05 -0.25" quat="0.7 0.7 0 0">
          <geom name="weight" type="box" size="0.03 0.02 0.01" pos="0.01 0.02 0" mass="0.3"/>
          <site name="welded_site" pos="0.02 0 0.04"/>
          <body name="tip" pos="0 0.05 0">
            <joint name="s1" type="slide" axis="-0.5 0.2 0.8" stiffness="20" springref="0.1"/>
            <joint name="h2" type="hinge" axis="0 0.6 0.8" pos="0.01 0 0.02" armature="0.01"/>
            <inertial pos="0.01 0.02 -0.03" quat="0.8 0 0.6 0" mass="0.4" diaginertia="0.002 0.003 0.004"/>
            <site name="tip_site" pos="-0.02 0.03 0.05"/>
          </body>
        </body>
      </body>
      <body name="other" pos="-0.1 0.1 0" quat="0 0 0 1">
        <joint name="h3" type="hinge" axis="0 0 1" damping="0.1"/>
        <inertial pos="0.05 0 0" mass="0.5" diaginertia="0.001 0.002 0.002"/>
        <site name="other_site" pos="0.1 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="h1" gear="2.5" ctrlrange="-3 3"/>
    <motor name="m2" joint="s1"/>
  </actuator>
</mujoco>
