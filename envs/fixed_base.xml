<!--
  FreeFloating, fixed-base mode: the same robot with its base welded to the world (Section IV-A, Fig. 4(c), Tables I-II).
  Zero gravity; a 0.7 m box base of 60 kg, inertia diag(10, 9, 11), on a free joint at
  [0, 0, 1]; the planar three-link arm of arm.xml (its header explains the geometry);
  +/-0.5 N m motors; a mocap target sphere of radius 0.01 m.
  Physics step 0.004 s with RK4 (Euler lets the momentum drift by ~4e-2 kg m/s over an
  episode, RK4 keeps it near 1e-4); the env applies each command for 10 physics steps,
  a control step of 0.04 s.
-->
<mujoco model="fixed_base">
  <compiler angle="degree" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.004" gravity="0 0 0" integrator="RK4"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="-0.15 -0.45 3.3" xyaxes="1 0 0 0 1 0"/>
    <camera name="perspective" pos="-0.2 -2.6 2.6" xyaxes="1 0 0 0 0.7 0.7"/>
    <body name="base" pos="0 0 1">
      <!-- no joint: the base is welded to the world -->
      <inertial pos="0 0 0" mass="60" diaginertia="10 9 11"/>
      <geom name="base" type="box" size="0.35 0.35 0.35" rgba="0.75 0.68 0.35 1"/>
      <include file="arm.xml"/>
    </body>
    <body name="target" mocap="true" pos="-0.25 -0.75 1">
      <geom name="target" type="sphere" size="0.01" rgba="0.1 0.8 0.2 1"/>
      <!-- drawn only: the capture zone (0.05 m success threshold) -->
      <geom name="capture_zone" type="sphere" size="0.05" rgba="0.1 0.8 0.2 0.25" group="1"/>
      <site name="target" size="0.005"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="joint1" joint="joint1" ctrlrange="-0.5 0.5" gear="1"/>
    <motor name="joint2" joint="joint2" ctrlrange="-0.5 0.5" gear="1"/>
    <motor name="joint3" joint="joint3" ctrlrange="-0.5 0.5" gear="1"/>
  </actuator>
</mujoco>
