<!--
  A 7-DOF arm written for the "own arm" notebook: the joint layout of common redundant
  manipulators (alternating z/y hinges, shoulder height 0.34 m, upper arm and forearm 0.40 m,
  flange 0.126 m), uniform capsule links with rounded masses (4, 4, 3, 2.7, 1.7, 1.8, 0.3 kg), motor
  armature 0.1 kg m^2 on every joint and torque limits (176, 176, 110, 110, 110, 40, 40) N m.
  It is an illustration of how to bring an arm to jaximp, not a model of a real robot.
  q = 0 points the arm straight up; the end-effector site "ee" is 5 cm beyond the flange.
-->
<mujoco model="arm7">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>
  <default>
    <joint type="hinge" armature="0.1" damping="0"/>
    <geom type="capsule" size="0.05" contype="0" conaffinity="0"/>
    <motor ctrllimited="true"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.1 0.05" pos="0 0 0.05" mass="0"/>
    <body name="link1" pos="0 0 0.1">
      <joint name="j1" axis="0 0 1" range="-170 170"/>
      <geom fromto="0 0 0 0 0 0.24" mass="4"/>
      <body name="link2" pos="0 0 0.24">
        <joint name="j2" axis="0 1 0" range="-120 120"/>
        <geom fromto="0 0 0 0 0 0.2" mass="4"/>
        <body name="link3" pos="0 0 0.2">
          <joint name="j3" axis="0 0 1" range="-170 170"/>
          <geom fromto="0 0 0 0 0 0.2" mass="3"/>
          <body name="link4" pos="0 0 0.2">
            <joint name="j4" axis="0 -1 0" range="-120 120"/>
            <geom fromto="0 0 0 0 0 0.2" size="0.04" mass="2.7"/>
            <body name="link5" pos="0 0 0.2">
              <joint name="j5" axis="0 0 1" range="-170 170"/>
              <geom fromto="0 0 0 0 0 0.2" size="0.04" mass="1.7"/>
              <body name="link6" pos="0 0 0.2">
                <joint name="j6" axis="0 1 0" range="-120 120"/>
                <geom fromto="0 0 0 0 0 0.076" size="0.04" mass="1.8"/>
                <body name="link7" pos="0 0 0.076">
                  <joint name="j7" axis="0 0 1" range="-175 175"/>
                  <geom type="cylinder" size="0.04 0.025" pos="0 0 0.025" mass="0.3"/>
                  <site name="ee" pos="0 0 0.1" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" ctrlrange="-176 176"/>
    <motor joint="j2" ctrlrange="-176 176"/>
    <motor joint="j3" ctrlrange="-110 110"/>
    <motor joint="j4" ctrlrange="-110 110"/>
    <motor joint="j5" ctrlrange="-110 110"/>
    <motor joint="j6" ctrlrange="-40 40"/>
    <motor joint="j7" ctrlrange="-40 40"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.5236 0 -1.5708 0 1.0472 0"/>
  </keyframe>
</mujoco>
