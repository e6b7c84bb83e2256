<!--
  PUMA 560, standard DH, parameters of Corke & Armstrong-Helouvry (ICRA 1994), the consensus set
  of the Robotics Toolbox; joint limits from Wang & Chen (IEEE TRA 1991).

  Body j is DH frame j-1 turned by q_j about its z axis (the hinge); body j+1 sits at
  Tz(d_j) Tx(a_j) Rx(alpha_j) in body j. The published centre of mass r_j and inertia I_j are given
  in DH frame j (after A_j), so they are moved here by that same transform:
  pos = (a_j, 0, d_j) + Rx(alpha_j) r_j, inertia = Rx(alpha_j) I_j Rx(alpha_j)^T (diagonal again,
  since alpha_j is 0 or +-90 deg).

  Two published inertias violate MuJoCo's triangle inequality (A + B >= C). They are made loadable
  without changing any joint torque (no balanceinertia):
  - link 1 (m = 0, 0.35 kg m^2 about the joint-1 axis only) turns about the fixed joint-1 axis, so
    its moments about the two other axes and a small mass on that axis never enter M(q), g(q) or
    C(q, dq): it gets mass 1e-3 kg at the origin and equal moments.
  - link 3 gets delta = 0.005 kg m^2 added about both axes perpendicular to its hinge. That tensor,
    delta (I - z z^T), is symmetric about the hinge axis z, which stays perpendicular to the
    joint-1 axis and parallel to joint 2's, so its kinetic energy is delta * dq1^2 / 2 for every q:
    a constant inertia about joint 1, taken back from link 1 (0.35 - 0.005 = 0.345).

  Torque limits (actuator ctrlrange): the PUMA 560 peak joint torques commonly quoted in the
  literature, [97.6, 186.4, 89.4, 24.2, 20.1, 21.3] N m; they are not in the sources above, so they
  are an assumption to be replaced by your drive's data.

  No friction and no motor inertia by default. The published values are kept below as custom
  numerics; jaximp.load_arm("puma560", friction=True) applies them (armature by default):
  armature Jm G^2, viscous damping B G^2, Coulomb friction |G| (|Tc+| + |Tc-|) / 2 (MuJoCo's
  frictionloss is symmetric).
-->
<mujoco model="puma560">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>

  <custom>
    <numeric name="jaximp_armature" data="0.78403 2.3248 0.57687 0.19079 0.17071 0.19406"/>
    <numeric name="jaximp_damping" data="5.8018 9.4969 3.9804 0.41165 0.42728 0.21582"/>
    <numeric name="jaximp_frictionloss" data="25.984 10.620 6.3642 1.0683 0.85445 0.55444"/>
  </custom>

  <default>
    <joint type="hinge" axis="0 0 1" limited="true"/>
    <geom type="capsule" contype="0" conaffinity="0" group="1" density="0" rgba="0.75 0.75 0.8 1"/>
    <motor ctrllimited="true"/>
  </default>

  <worldbody>
    <geom name="pedestal" fromto="0 0 0 0 0 0.6" size="0.08" rgba="0.3 0.3 0.35 1"/>
    <body name="link1">
      <joint name="q1" range="-160 160"/>
      <inertial pos="0 0 0" mass="1e-3" diaginertia="0.345 0.345 0.345"/>
      <geom fromto="0 0 0.6 0 0 0.67183" size="0.07"/>
      <body name="link2" pos="0 0 0.67183" euler="90 0 0">
        <joint name="q2" range="-45 225"/>
        <inertial pos="0.068 0.006 0.2275" mass="17.4" diaginertia="0.13 0.524 0.539"/>
        <geom fromto="0 0 0 0 0 0.15" size="0.06"/>
        <geom fromto="0 0 0.15 0.4318 0 0.15" size="0.05"/>
        <body name="link3" pos="0.4318 0 0">
          <joint name="q3" range="-225 45"/>
          <inertial pos="0 0.070 0.16415" mass="4.8" diaginertia="0.071 0.0175 0.086"/>
          <geom fromto="0 0 0.15 0.0203 0 0.15005" size="0.045"/>
          <geom fromto="0.0203 0 0.15005 0.0203 0.4318 0.15005" size="0.035"/>
          <body name="link4" pos="0.0203 0 0.15005" euler="-90 0 0">
            <joint name="q4" range="-110 170"/>
            <inertial pos="0 0 0.4508" mass="0.82" diaginertia="1.8e-3 1.8e-3 1.3e-3"/>
            <body name="link5" pos="0 0 0.4318" euler="90 0 0">
              <joint name="q5" range="-100 100"/>
              <inertial pos="0 0 0" mass="0.34" diaginertia="3.0e-4 3.0e-4 4.0e-4"/>
              <geom type="sphere" size="0.04"/>
              <body name="link6" euler="-90 0 0">
                <joint name="q6" range="-266 266"/>
                <inertial pos="0 0 0.032" mass="0.09" diaginertia="1.5e-4 1.5e-4 4.0e-5"/>
                <geom fromto="0 0 0 0 0 0.05" size="0.02" rgba="0.9 0.5 0.2 1"/>
                <site name="ee" size="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- qn, the nominal (dextrous) configuration: elbow up, wrist bent 45 deg. -->
    <key name="home" qpos="0 0.785398163 -3.141592654 0 0.785398163 0"/>
  </keyframe>

  <actuator>
    <motor name="m1" joint="q1" ctrlrange="-97.6 97.6"/>
    <motor name="m2" joint="q2" ctrlrange="-186.4 186.4"/>
    <motor name="m3" joint="q3" ctrlrange="-89.4 89.4"/>
    <motor name="m4" joint="q4" ctrlrange="-24.2 24.2"/>
    <motor name="m5" joint="q5" ctrlrange="-20.1 20.1"/>
    <motor name="m6" joint="q6" ctrlrange="-21.3 21.3"/>
  </actuator>
</mujoco>
