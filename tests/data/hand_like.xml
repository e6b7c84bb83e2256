<!-- Structure of MuJoCo Menagerie's Franka Panda with its hand (meshes replaced by boxes, four
     arm joints instead of seven): the implicit integrator, <general biastype="affine"> servos in
     a childclass, static link8 and hand bodies, two slide-jointed fingers coupled by a fixed
     tendon and a joint equality, a tendon actuator, a contact exclude, a "home" keyframe; and, as
     in Menagerie's xArm7 gripper, a spring-loaded knuckle closing a loop with a finger through a
     connect equality, and joint friction loss. -->
<mujoco model="hand_like">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicit"/>
  <default>
    <default class="arm">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <general dyntype="none" biastype="affine" ctrlrange="-2.8973 2.8973" forcerange="-87 87"/>
      <default class="finger">
        <joint axis="0 1 0" type="slide" range="0 0.04"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="link0" childclass="arm">
      <inertial mass="0.63" pos="-0.04 0 0.05" diaginertia="0.003 0.004 0.004"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.97" pos="0.004 0.002 -0.048" diaginertia="0.7 0.7 0.009"/>
        <joint name="joint1"/>
        <geom type="box" size="0.05 0.05 0.1"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.65" pos="-0.003 -0.029 0.003" diaginertia="0.008 0.028 0.026"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial mass="3.23" pos="0.028 0.039 -0.067" diaginertia="0.037 0.036 0.011"/>
            <joint name="joint3"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.59" pos="-0.053 0.104 0.027" diaginertia="0.026 0.02 0.028"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom type="box" size="0.04 0.1 0.04" pos="0 0.1 0"/>
              <body name="link8" pos="0 0.2 0" quat="1 -1 0 0">
                <body name="hand" quat="0.9238795 0 0 -0.3826834">
                  <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                  <geom type="box" size="0.02 0.09 0.03" pos="0 0 0.03"/>
                  <body name="left_finger" pos="0 0 0.0584">
                    <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                    <joint name="finger_joint1" class="finger"/>
                    <geom type="box" size="0.01 0.005 0.025" pos="0 0.005 0.025"/>
                  </body>
                  <body name="knuckle" pos="0 0.02 0.04">
                    <inertial mass="0.02" pos="0 0.01 0.01" diaginertia="8e-6 6e-6 3e-6"/>
                    <joint name="knuckle_joint" axis="1 0 0" type="hinge" range="0 0.85" stiffness="0.05" springref="2.62"/>
                  </body>
                  <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                    <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                    <joint name="finger_joint2" class="finger"/>
                    <geom type="box" size="0.01 0.005 0.025" pos="0 0.005 0.025"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="link4" body2="link8"/>
  </contact>
  <tendon>
    <fixed name="split">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2" solimp="0.95 0.99 0.001" solref="0.005 1"/>
    <connect anchor="0 0.01 0.02" body1="left_finger" body2="knuckle" solref="0.005 1"/>
  </equality>
  <actuator>
    <general class="arm" name="actuator1" joint="joint1" gainprm="4500" biasprm="0 -4500 -450"/>
    <general class="arm" name="actuator2" joint="joint2" gainprm="4500" biasprm="0 -4500 -450" ctrlrange="-1.7628 1.7628"/>
    <general class="arm" name="actuator3" joint="joint3" gainprm="3500" biasprm="0 -3500 -350" forcerange="-12 12"/>
    <general class="arm" name="actuator4" joint="joint4" gainprm="3500" biasprm="0 -3500 -350" ctrlrange="-3.0718 -0.0698"/>
    <general class="arm" name="actuator8" tendon="split" forcerange="-100 100" ctrlrange="0 255"
        gainprm="0.01568627451 0 0" biasprm="0 -100 -10"/>
  </actuator>
  <sensor>
    <jointpos name="finger_pos" joint="finger_joint1"/>
  </sensor>
  <keyframe>
    <key name="home" qpos="0 0.3 0 -1.57079 0.04 0.3 0.04" ctrl="0 0.3 0 -1.57079 255"/>
  </keyframe>
</mujoco>
