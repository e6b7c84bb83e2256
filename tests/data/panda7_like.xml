<!-- A 7-joint arm with the kinematic structure, joint ranges and inertials of MuJoCo Menagerie's
     Franka Panda (meshes replaced by a few capsules, no hand); ee site at the flange. -->
<mujoco model="panda7_like">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint armature="0.1" axis="0 0 1" range="-2.8973 2.8973"/>
    <geom type="capsule" size="0.04" contype="0" conaffinity="0"/>
    <motor ctrlrange="-87 87"/>
  </default>
  <worldbody>
    <body name="link0">
      <inertial mass="0.63" pos="-0.041 0 0.05" diaginertia="0.00315 0.00388 0.00429"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.97" pos="0.0039 0.0021 -0.0476" fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1"/>
        <geom fromto="0 0 -0.2 0 0 0"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.647" pos="-0.0031 -0.0287 0.0035" fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom fromto="0 0 0 0 -0.316 0"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial mass="3.229" pos="0.0275 0.0393 -0.0665" fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.588" pos="-0.0532 0.1044 0.0275" fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom fromto="0 0 0 -0.0825 0.384 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.226" pos="-0.012 0.0411 -0.0384" fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.667" pos="0.0601 -0.0141 -0.0105" fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="0.7355" pos="0.0105 -0.0043 0.0616" fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7"/>
                    <geom fromto="0 0 0 0 0 0.107"/>
                    <site name="ee" pos="0 0 0.107"/>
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
    <motor joint="joint1"/><motor joint="joint2"/><motor joint="joint3"/><motor joint="joint4"/>
    <motor joint="joint5" ctrlrange="-12 12"/><motor joint="joint6" ctrlrange="-12 12"/><motor joint="joint7" ctrlrange="-12 12"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
