<mujoco model="gen3_like">
  <!-- The structure of Menagerie's kinova_gen3/gen3.xml: continuous joints (no range) beside
       limited ones, position servos by class with forcerange and no ctrlrange on the continuous
       joints, unnormalised quaternions, no joint damping or armature, an end-effector site named
       pinch_site, keyframes. Capsules stand in for the meshes. -->
  <compiler angle="radian"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="large_actuator">
      <position kp="2000" kv="100" forcerange="-105 105"/>
    </default>
    <default class="small_actuator">
      <position kp="500" kv="50" forcerange="-52 52"/>
    </default>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="base_link">
      <inertial pos="0 0 0.08" mass="1.7" diaginertia="0.0046 0.0045 0.0021"/>
      <geom fromto="0 0 0 0 0 0.15"/>
      <body name="shoulder_link" pos="0 0 0.15643" quat="0 1 0 0">
        <inertial pos="0 -0.0104 -0.0734" mass="1.3773" diaginertia="0.0049 0.0046 0.0014"/>
        <joint name="joint_1"/>
        <geom fromto="0 0 0 0 0.005 -0.128"/>
        <body name="half_arm_1_link" pos="0 0.005375 -0.12838" quat="1 1 0 0">
          <inertial pos="0 -0.0996 -0.0133" mass="1.1636" diaginertia="0.0113 0.0111 0.0010"/>
          <joint name="joint_2" range="-2.24 2.24"/>
          <geom fromto="0 0 0 0 -0.21 -0.006"/>
          <body name="half_arm_2_link" pos="0 -0.21038 -0.006375" quat="1 -1 0 0">
            <inertial pos="0 -0.0066 -0.1179" mass="1.1636" diaginertia="0.0112 0.0109 0.0010"/>
            <joint name="joint_3"/>
            <geom fromto="0 0 0 0 0.006 -0.21"/>
            <body name="forearm_link" pos="0 0.006375 -0.21038" quat="1 1 0 0">
              <inertial pos="0 -0.0755 -0.015" mass="0.9302" diaginertia="0.0083 0.0081 0.0006"/>
              <joint name="joint_4" range="-2.57 2.57"/>
              <geom fromto="0 0 0 0 -0.208 -0.006"/>
              <body name="spherical_wrist_1_link" pos="0 -0.20843 -0.006375" quat="1 -1 0 0">
                <inertial pos="0 -0.0094 -0.0639" mass="0.6781" diaginertia="0.0017 0.0016 0.00035"/>
                <joint name="joint_5"/>
                <geom fromto="0 0 0 0 0 -0.106"/>
                <body name="spherical_wrist_2_link" pos="0 0.00017505 -0.10593" quat="1 1 0 0">
                  <inertial pos="0 -0.0455 -0.0097" mass="0.6781" diaginertia="0.0017 0.0016 0.00035"/>
                  <joint name="joint_6" range="-2.09 2.09"/>
                  <geom fromto="0 0 0 0 -0.106 0"/>
                  <body name="bracelet_link" pos="0 -0.10593 -0.00017505" quat="1 -1 0 0">
                    <inertial pos="0 0.0114 -0.0298" mass="0.5" diaginertia="0.00066 0.00059 0.00032"/>
                    <joint name="joint_7"/>
                    <geom fromto="0 0 0 0 0 -0.06"/>
                    <site name="pinch_site" pos="0 0 -0.061525" quat="0 1 0 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position class="large_actuator" name="joint_1" joint="joint_1"/>
    <position class="large_actuator" name="joint_2" joint="joint_2" ctrlrange="-2.2497 2.2497"/>
    <position class="large_actuator" name="joint_3" joint="joint_3"/>
    <position class="large_actuator" name="joint_4" joint="joint_4" ctrlrange="-2.5796 2.5796"/>
    <position class="small_actuator" name="joint_5" joint="joint_5"/>
    <position class="small_actuator" name="joint_6" joint="joint_6" ctrlrange="-2.0996 2.0996"/>
    <position class="small_actuator" name="joint_7" joint="joint_7"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.26179939 3.14159265 -2.26892803 0 0.95993109 1.57079633"
      ctrl="0 0.26179939 3.14159265 -2.26892803 0 0.95993109 1.57079633"/>
  </keyframe>
</mujoco>
