<!-- Structure of MuJoCo Menagerie's UR5e (meshes replaced by capsules, a shorter chain): a
     top-level <position> default, position servos in classes that also set joint damping and
     armature, a base body without a joint, no site, a "home" keyframe with qpos and ctrl. -->
<mujoco model="ur_like">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319"/>
    <position ctrlrange="-6.2831 6.2831"/>
    <default class="big">
      <joint armature="0.1" damping="200"/>
      <position kp="3500" forcerange="-150 150"/>
    </default>
    <default class="small">
      <joint armature="0.1" damping="15"/>
      <position kp="3000" forcerange="-28 28"/>
    </default>
  </default>
  <worldbody>
    <body name="base" quat="1 0 0 1">
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.0044 0.0044 0.0072"/>
      <body name="shoulder_link" pos="0 0 0.163">
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0103 0.0103 0.0067"/>
        <joint name="shoulder_pan_joint" class="big" axis="0 0 1"/>
        <geom type="capsule" size="0.06 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <inertial mass="8.393" pos="0 0 0.2125" diaginertia="0.1339 0.1339 0.0151"/>
          <joint name="shoulder_lift_joint" class="big"/>
          <geom type="capsule" size="0.05 0.2" pos="0 0 0.2"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <inertial mass="2.275" pos="0 0 0.196" diaginertia="0.0312 0.0312 0.0041"/>
            <joint name="elbow_joint" class="big" range="-3.1415 3.1415"/>
            <geom type="capsule" size="0.038 0.19" pos="0 0 0.2"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <inertial mass="1.219" pos="0 0.127 0" diaginertia="0.0026 0.0026 0.0022"/>
              <joint name="wrist_1_joint" class="small"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <inertial mass="1.219" pos="0 0 0.1" diaginertia="0.0026 0.0026 0.0022"/>
                <joint name="wrist_2_joint" axis="0 0 1" class="small"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <inertial mass="0.1889" pos="0 0.0772 0" quat="1 0 0 1" diaginertia="0.00013 0.0001 0.0001"/>
                  <joint name="wrist_3_joint" class="small"/>
                  <geom type="cylinder" size="0.04 0.02" pos="0 0.08 0" quat="1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position class="big" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <position class="big" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <position class="big" name="elbow" joint="elbow_joint" ctrlrange="-3.1415 3.1415"/>
    <position class="small" name="wrist_1" joint="wrist_1_joint"/>
    <position class="small" name="wrist_2" joint="wrist_2_joint"/>
    <position class="small" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0" ctrl="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
