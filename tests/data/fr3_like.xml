<!-- A 7-dof arm with the structure of MuJoCo Menagerie's franka_fr3/fr3.xml as downloaded: a
     default class giving every joint damping, armature and frictionloss (the wrist joints
     overriding them), position servos inheriting the joint ranges, an implicitfast integrator,
     static base bodies and a "home" keyframe. Capsules stand in for the meshes; masses and
     principal inertias are the published ones, inertial frames simplified. -->
<mujoco model="fr3_like">
  <compiler angle="radian"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="fr3">
      <joint damping="0.21" armature="0.195" frictionloss="1.137"/>
      <position inheritrange="1"/>
      <default class="visual">
        <geom type="capsule" size="0.04" group="2" contype="0" conaffinity="0"/>
      </default>
      <default class="collision">
        <geom type="capsule" size="0.05" group="3" mass="0" density="0"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="base" childclass="fr3">
      <body name="fr3_link0">
        <geom class="visual" fromto="0 0 0 0 0 0.2"/>
        <geom class="collision" fromto="0 0 0 0 0 0.2"/>
        <body name="fr3_link1" pos="0 0 0.333">
          <inertial pos="0 -0.018 -0.039" mass="2.92747" diaginertia="0.0239286 0.0227246 0.00610634"/>
          <joint name="fr3_joint1" axis="0 0 1" range="-2.7437 2.7437" actuatorfrcrange="-87 87"/>
          <geom class="visual" fromto="0 0 -0.1 0 0 0"/>
          <body name="fr3_link2" quat="1 -1 0 0">
            <inertial pos="0.003 -0.074 0.009" mass="2.93554" diaginertia="0.0629567 0.0411924 0.0246371"/>
            <joint name="fr3_joint2" axis="0 0 1" range="-1.7837 1.7837" actuatorfrcrange="-87 87"/>
            <geom class="visual" fromto="0 0 0 0 -0.316 0"/>
            <body name="fr3_link3" pos="0 -0.316 0" quat="1 1 0 0">
              <inertial pos="0.041 -0.005 -0.029" mass="2.2449" diaginertia="0.0267409 0.0189869 0.0171587"/>
              <joint name="fr3_joint3" axis="0 0 1" range="-2.9007 2.9007" actuatorfrcrange="-87 87"/>
              <geom class="visual" fromto="0 0 0 0.0825 0 0"/>
              <body name="fr3_link4" pos="0.0825 0 0" quat="1 1 0 0">
                <inertial pos="-0.046 0.063 -0.009" mass="2.6156" diaginertia="0.05139 0.0372717 0.0160047"/>
                <joint name="fr3_joint4" axis="0 0 1" range="-3.0421 -0.1518" actuatorfrcrange="-87 87"/>
                <geom class="visual" fromto="0 0 0 -0.0825 0.384 0"/>
                <body name="fr3_link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                  <inertial pos="-0.002 0.029 -0.097" mass="2.32712" diaginertia="0.0579335 0.0449144 0.0130634"/>
                  <joint name="fr3_joint5" axis="0 0 1" range="-2.8065 2.8065" actuatorfrcrange="-12 12" armature="0.074" frictionloss="0.763"/>
                  <geom class="visual" fromto="0 0 -0.2 0 0 0"/>
                  <body name="fr3_link6" quat="1 1 0 0">
                    <inertial pos="0.06 -0.041 -0.01" mass="1.81704" diaginertia="0.0175039 0.0161123 0.00193529"/>
                    <joint name="fr3_joint6" axis="0 0 1" range="0.5445 4.5169" actuatorfrcrange="-12 12" armature="0.074" frictionloss="0.44"/>
                    <geom class="visual" fromto="0 0 0 0.088 0 0"/>
                    <body name="fr3_link7" pos="0.088 0 0" quat="1 1 0 0">
                      <inertial pos="0.005 0.009 -0.016" mass="0.627143" diaginertia="0.000223836 0.000223642 5.64132e-07"/>
                      <joint name="fr3_joint7" axis="0 0 1" range="-3.0159 3.0159" actuatorfrcrange="-12 12" armature="0.074" frictionloss="0.248"/>
                      <geom class="visual" fromto="0 0 0 0 0 0.1"/>
                      <site name="attachment_site" pos="0 0 0.107"/>
                    </body>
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
    <position class="fr3" name="fr3_joint1" joint="fr3_joint1" kp="4500" kv="450"/>
    <position class="fr3" name="fr3_joint2" joint="fr3_joint2" kp="4500" kv="450"/>
    <position class="fr3" name="fr3_joint3" joint="fr3_joint3" kp="3500" kv="350"/>
    <position class="fr3" name="fr3_joint4" joint="fr3_joint4" kp="3500" kv="350"/>
    <position class="fr3" name="fr3_joint5" joint="fr3_joint5" kp="2000" kv="200"/>
    <position class="fr3" name="fr3_joint6" joint="fr3_joint6" kp="2000" kv="200"/>
    <position class="fr3" name="fr3_joint7" joint="fr3_joint7" kp="2000" kv="200"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853" ctrl="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
