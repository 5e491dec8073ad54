<!--
  The three-link arm of FreeFloating (included by free_floating.xml, fixed_base.xml and
  obstacles.xml inside the base body).

  Masses, principal inertias, cylinder sizes, joint ranges and torque limits are those of
  Tables I-II. Where those tables are silent (joint axes, link offsets, the mount point),
  this model chooses, and says why:

  * Joint axes: all three parallel to the world z axis, so the arm moves in the z = 1 plane.
    The real-system run moves the base in x-y and turns it mostly about z, and the target
    lies at z = 1: a planar 3R arm gives exactly that behaviour.
  * Mount: the shoulder sits at the centre of the base's -y face, (0, -0.35, 0) in the base
    frame, i.e. facing the target region [-0.25 +/- 0.15, -0.75 +/- 0.15, 1].
  * Link lengths: the sum of each link's cylinder lengths, 0.543 / 0.527 / 0.257 m.
  * Zero offsets (the body yaw of each link relative to its parent at q = 0): -60, -95.4 and
    -93.5 degrees. They fold the arm so that the zero-configuration end effector sits at
    (-0.30, -0.80, 1), inside the target region, with both elbows near 90 degrees (good
    manipulability). A straight arm pointing along -y would start about 0.95 m from the
    targets; with about 1 kg m^2 about each joint axis and +/-0.5 N m of torque it cannot
    swing that far in 250 steps of 0.04 s. With q0 + U(-pi/6, pi/6) the initial
    end-effector-to-target distance is a few tens of centimetres.
  * Inertia: Table I lists diag(1, 1, 0.28) etc. with the third value about the cylinder's
    own axis. Each link is laid along its body x axis, so the inertial frame is rotated
    (quat) to put the third principal axis along the link: 1 kg m^2 about the joint axis.
    The centre of mass sits at the middle of each link.
  * No contacts between the robot's own parts (contype = conaffinity = 0); joint limits act
    as constraints.
-->
<mujoco>
  <body name="link1" pos="0 -0.35 0" euler="0 0 -60">
    <joint name="joint1" type="hinge" axis="0 0 1" range="-90 90" limited="true"/>
    <inertial pos="0.2715 0 0" quat="0.7071068 0 0.7071068 0" mass="6.6" diaginertia="1 1 0.28"/>
    <geom name="link1_a" type="cylinder" size="0.05 0.0615" pos="0.0615 0 0" euler="0 90 0" rgba="0.8 0.8 0.85 1"/>
    <geom name="link1_b" type="cylinder" size="0.0365 0.15" pos="0.273 0 0" euler="0 90 0" rgba="0.7 0.7 0.75 1"/>
    <geom name="link1_c" type="cylinder" size="0.05 0.06" pos="0.483 0 0" euler="0 90 0" rgba="0.8 0.8 0.85 1"/>
    <body name="link2" pos="0.543 0 0" euler="0 0 -95.4">
      <joint name="joint2" type="hinge" axis="0 0 1" range="-180 180" limited="true"/>
      <inertial pos="0.2635 0 0" quat="0.7071068 0 0.7071068 0" mass="2.456" diaginertia="1 1 0.14"/>
      <geom name="link2_a" type="cylinder" size="0.05 0.054" pos="0.054 0 0" euler="0 90 0" rgba="0.8 0.8 0.85 1"/>
      <geom name="link2_b" type="cylinder" size="0.0325 0.1535" pos="0.2615 0 0" euler="0 90 0" rgba="0.7 0.7 0.75 1"/>
      <geom name="link2_c" type="cylinder" size="0.043 0.0558" pos="0.4712 0 0" euler="0 90 0" rgba="0.8 0.8 0.85 1"/>
      <body name="link3" pos="0.527 0 0" euler="0 0 -93.5">
        <joint name="joint3" type="hinge" axis="0 0 1" range="-180 180" limited="true"/>
        <inertial pos="0.1285 0 0" quat="0.7071068 0 0.7071068 0" mass="0.96" diaginertia="1 1 0.0068"/>
        <geom name="link3_a" type="cylinder" size="0.043 0.0565" pos="0.0565 0 0" euler="0 90 0" rgba="0.8 0.8 0.85 1"/>
        <geom name="link3_b" type="cylinder" size="0.0375 0.072" pos="0.185 0 0" euler="0 90 0" rgba="0.7 0.7 0.75 1"/>
        <geom name="end_effector" type="sphere" size="0.0375" pos="0.257 0 0" rgba="0.9 0.4 0.1 1" mass="0"/>
        <site name="end_effector" pos="0.257 0 0" size="0.01"/>
      </body>
    </body>
  </body>
</mujoco>
