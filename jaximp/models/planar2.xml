<!--
  A planar two-link arm in the vertical x-z plane, hinges about y, for fast analytic checks.
  Uniform rods: l1 = 0.5 m, m1 = 1 kg; l2 = 0.4 m, m2 = 0.8 kg; centre of mass at mid-length,
  moment about the hinge axis m l^2 / 12 (plus tiny moments about the rod, so MuJoCo loads it).
  q = 0 points both links along +x. The end-effector site "ee" is at the tip of link 2.
-->
<mujoco model="planar2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>
  <default>
    <joint type="hinge" axis="0 -1 0" limited="true" range="-3.0 3.0"/>
    <geom type="capsule" contype="0" conaffinity="0" density="0" size="0.02"/>
    <motor ctrllimited="true"/>
  </default>
  <worldbody>
    <body name="link1">
      <joint name="q1"/>
      <inertial pos="0.25 0 0" mass="1.0" diaginertia="1e-6 0.0208333333333333 0.0208333333333333"/>
      <geom fromto="0 0 0 0.5 0 0"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="q2"/>
        <inertial pos="0.2 0 0" mass="0.8" diaginertia="1e-6 0.0106666666666667 0.0106666666666667"/>
        <geom fromto="0 0 0 0.4 0 0"/>
        <site name="ee" pos="0.4 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="q1" ctrlrange="-50 50"/>
    <motor name="m2" joint="q2" ctrlrange="-30 30"/>
  </actuator>
</mujoco>
