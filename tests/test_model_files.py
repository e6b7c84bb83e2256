"""Arms as the model collections ship them: small files with the structure of Menagerie's UR5e and
Franka Panda with its hand (tests/data/*_like.xml), and a ROS-style URDF whose meshes are missing."""

import warnings
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

import jaximp
from jaximp.info import summary
from jaximp.engines import chain_covers
from jaximp.errors import JaximpError, SimulationWarning

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def ur():
    return jaximp.load_arm(DATA / "ur_like.xml", ee_body="wrist_3_link")


@pytest.fixture(scope="module")
def hand():
    return jaximp.load_arm(DATA / "hand_like.xml", ee_body="hand")


def _bias(model, qpos):
    """C MuJoCo's gravity and bias torques at ``qpos``, at rest."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    return data.qfrc_bias.copy()


def test_position_servos_become_torque_motors(ur):
    m = ur.mj_model
    assert ur.nv == 6 and m.nu == 6
    # The file's top-level <position> default must not leak into the motors jaximp adds.
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
    np.testing.assert_array_equal(m.actuator_gainprm[:, 0], 1.0)
    np.testing.assert_allclose(ur.torque_limit, [150, 150, 150, 28, 28, 28])  # the servos' forcerange
    assert [s.name for s in ur.servos] == ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
    assert {s.kind for s in ur.servos} == {"position"}
    assert ur.servos[0].kp == 3500 and ur.servos[3].kp == 3000
    assert ur.servos[2].ctrlrange == pytest.approx((-3.1415, 3.1415))
    np.testing.assert_allclose(ur.home, [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0])
    np.testing.assert_allclose(m.dof_damping, [200, 200, 200, 15, 15, 15])  # kept, and shown by info
    text = summary(ur)
    assert "servos replaced by torque motors" in text and "shoulder_pan on shoulder_pan_joint: position, kp 3500" in text


@pytest.fixture(scope="module")
def kept():
    return jaximp.load_arm(DATA / "ur_like.xml", ee_body="wrist_3_link", actuators="keep")


def test_servos_kept_or_refused(ur, kept):
    assert kept.servo_driven and [s.name for s in kept.servos] == [s.name for s in ur.servos]
    np.testing.assert_allclose(kept.torque_limit, ur.torque_limit)
    assert "servos kept, evaluated by jaximp; only law='admittance' drives them" in summary(kept)
    ref = jaximp.hold(np.zeros(6), 10, 1e-3)
    with pytest.raises(JaximpError, match="keeps the file's position servos.*law='jt' commands joint torques.*law='admittance'"):
        jaximp.simulate(kept, ref, jaximp.Gains(K=[100.0] * 6, B=[10.0] * 6), q0=kept.home)
    with pytest.raises(JaximpError, match="driven by its own servos.*drop compensate_friction"):
        jaximp.simulate(kept, ref, jaximp.Gains(K=[100.0] * 6, B=[10.0] * 6), q0=kept.home, law="admittance",
                        law_config=jaximp.LawConfig(law="admittance", compensate_friction=True))
    with pytest.raises(JaximpError, match="not direct joint torque motors"):
        jaximp.load_arm(DATA / "ur_like.xml", ee_body="wrist_3_link", actuators="error")


@pytest.mark.parametrize("edit, message", [
    (('<position class="small" name="wrist_3" joint="wrist_3_joint"/>',
      '<velocity name="wrist_3" joint="wrist_3_joint" kv="10"/>'), "actuators \\['wrist_3'\\] are not plain position servos"),
    (('<position class="small" name="wrist_3" joint="wrist_3_joint"/>', '<motor name="wrist_3" joint="wrist_3_joint"/>'),
     "needs a position servo on every joint, but 1 actuators are torque motors"),
])
def test_keep_refuses_servos_it_cannot_drive(tmp_path, edit, message):
    path = tmp_path / "ur_edited.xml"
    path.write_text((DATA / "ur_like.xml").read_text().replace(*edit))
    with pytest.raises(JaximpError, match=message):
        jaximp.load_arm(path, ee_body="wrist_3_link", actuators="keep")


def test_servo_torque_is_mujocos_actuator_force(kept):
    """jaximp's copy of the kept servos against C MuJoCo's own actuators on the file as shipped,
    with targets inside and outside the control range and forces beyond the force range."""
    original = mujoco.MjModel.from_xml_path(str(DATA / "ur_like.xml"))
    data = mujoco.MjData(original)
    table = jaximp.model_files.servo_table(kept.servos, kept.joint_names)
    rng = np.random.default_rng(0)
    for ctrl_spread in (0.01, 0.1, 5.0):
        data.qpos[:] = kept.home + rng.normal(scale=0.2, size=6)
        data.qvel[:] = rng.normal(scale=0.5, size=6)
        data.ctrl[:] = data.qpos + rng.normal(scale=ctrl_spread, size=6)
        mujoco.mj_forward(original, data)
        tau = jaximp.actuator.servo_torque(table, jax.numpy.asarray(data.ctrl), jax.numpy.asarray(data.qpos),
                                           jax.numpy.asarray(data.qvel))
        np.testing.assert_allclose(tau, data.qfrc_actuator, rtol=1e-5, atol=1e-3)


def test_admittance_drives_the_kept_servos(kept):
    """An arm that keeps its position servos, driven by the admittance law through differential
    IK: millimetre tracking of the default move in 1 s (the servos lag a moving target), and the
    servos' gravity sag corrected at its end."""
    sc = jaximp.scenario.default(kept, duration=1.0)
    move = sc.reference
    ref = jaximp.trajectory.concatenate(move, jaximp.hold((move.position[-1], move.rotation[-1]), 0.5, 1e-3))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SimulationWarning)  # the servos' damping is theirs: no warning
        r = jaximp.simulate(kept, ref, sc.gains, q0=sc.q0, law="admittance")
    assert not bool(r.diverged)
    assert float(jaximp.metrics.rms_position_error(r)) < 2.5e-3
    error = np.linalg.norm(np.asarray(r.x)[-1, :3] - np.asarray(r.x_d)[-1, :3])
    assert error < 1e-4, error


def test_gripper_is_welded_with_its_mass(hand):
    original = mujoco.MjModel.from_xml_path(str(DATA / "hand_like.xml"))
    assert hand.joint_names == ("joint1", "joint2", "joint3", "joint4")
    assert hand.welded.joints == ("finger_joint1", "knuckle_joint", "finger_joint2")
    assert hand.welded.values == (0.04, 0.3, 0.04)  # the home keyframe
    assert set(hand.welded.dropped) == {"tendon split", "equality 0", "equality 1", "actuator actuator8", "sensor finger_pos"}
    np.testing.assert_allclose(hand.torque_limit, [87, 87, 12, 87])
    assert chain_covers(hand, None)  # fingers fused into their parent: a single chain, the fast path
    q = np.array([0.3, 0.5, -0.4, -1.2])
    np.testing.assert_allclose(_bias(hand.mj_model, q), _bias(original, np.r_[q, 0.04, 0.3, 0.04])[:4], rtol=1e-9, atol=1e-9)
    closed = jaximp.load_arm(DATA / "hand_like.xml", ee_body="hand", weld={"finger_joint1": 0.0})
    assert closed.welded.values == (0.0, 0.3, 0.04)
    np.testing.assert_allclose(_bias(closed.mj_model, q), _bias(original, np.r_[q, 0.0, 0.3, 0.04])[:4], rtol=1e-9, atol=1e-9)
    text = summary(hand)
    assert "welded off the chain to the end effector: finger_joint1 at 0.04, knuckle_joint at 0.3, finger_joint2 at 0.04" in text
    assert "integrator implicit" in text


def test_welded_arm_runs_on_both_engines_alike(hand):
    # The file asks for the implicit integrator, which MJX lacks: kinematics and the MJX engine
    # must still work, and the chain engine must agree with MJX on the welded model.
    p, R = jaximp.ee_pose(hand, hand.home)
    start = np.concatenate([np.asarray(p), jaximp.rotation.matrix_to_rpy(np.asarray(R))])
    ref = jaximp.quintic(start, start + np.array([0.0, 0.03, -0.02, 0, 0, 0]), 0.1, 1e-3)
    gains = jaximp.Gains(K=[500.0] * 3 + [50.0] * 3, B=[50.0] * 3 + [5.0] * 3)
    runs = {e: jaximp.simulate(hand, ref, gains, q0=hand.home, engine=e) for e in ("chain", "mjx")}
    np.testing.assert_allclose(runs["chain"].q, runs["mjx"].q, atol=2e-4)
    assert not bool(runs["chain"].diverged)


def test_compensated_joint_damping_tracks_like_the_damping_free_model(ur, tmp_path):
    p, R = jaximp.ee_pose(ur, ur.home)
    start = np.concatenate([np.asarray(p), jaximp.rotation.matrix_to_rpy(np.asarray(R))])
    ref = jaximp.quintic(start, start + np.array([0.05, 0, 0, 0, 0, 0]), 0.3, 1e-3)
    gains = jaximp.Gains(K=[2000.0] * 3 + [200.0] * 3, B=[200.0] * 3 + [20.0] * 3)
    # Unsaturated motors: cancelling 200 N m s/rad takes torque the 150 N m limit would clip.
    unlimited = jaximp.Actuator(saturation=None)
    with pytest.warns(SimulationWarning, match="joint damping exceeds the damping the law commands.*compensate_friction"):
        plain = jaximp.simulate(ur, ref, gains, q0=ur.home, law="full", actuator=unlimited)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SimulationWarning)
        compensated = jaximp.simulate(ur, ref, gains, q0=ur.home, law="full", actuator=unlimited,
                                      law_config=jaximp.LawConfig(law="full", compensate_friction=True))
    free_path = tmp_path / "ur_free.xml"
    free_path.write_text((DATA / "ur_like.xml").read_text().replace(' damping="200"', "").replace(' damping="15"', ""))
    free = jaximp.load_arm(free_path, ee_body="wrist_3_link")
    assert not np.any(free.mj_model.dof_damping)
    undamped = jaximp.simulate(free, ref, gains, q0=ur.home, law="full", actuator=unlimited)
    before, after, target = (float(jaximp.metrics.rms_position_error(r)) for r in (plain, compensated, undamped))
    assert after < before / 20, (before, after)
    # Exact, not only better: the simulators integrate damping implicitly, and the law cancels it there.
    np.testing.assert_allclose(compensated.q, undamped.q, atol=2e-5)
    assert after == pytest.approx(target, rel=0.05, abs=2e-6)


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_joint_friction_compensation_torque(request, precision):
    if precision == "f64":
        request.getfixturevalue("x64")
    dq = jax.numpy.asarray([0.5, -0.02, 0.0])
    tau = jaximp.control.joint_friction(np.array([2.0, 3.0, 4.0]), np.array([1.0, 1.0, 1.0]), dq, 0.01)
    assert tau.dtype == dq.dtype
    np.testing.assert_allclose(tau, [1.0 + np.tanh(50.0), -0.06 - np.tanh(2.0), 0.0], rtol=1e-6)


URDF = """<?xml version="1.0"?>
<robot name="meshy">
  <link name="base"><visual><geometry><mesh filename="package://meshy_description/meshes/base.dae"/></geometry></visual></link>
  <link name="l1">
    <inertial><origin xyz="0 0 0.25"/><mass value="1"/><inertia ixx="0.02" iyy="0.02" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://meshy_description/meshes/l1.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://meshy_description/meshes/l1.stl"/></geometry></collision>
  </link>
  <link name="l2">
    <inertial><origin xyz="0 0 0.2"/><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><cylinder radius="0.02" length="0.4"/></geometry></visual>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="30" velocity="3"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.5"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="20" velocity="3"/></joint>
</robot>
"""


def test_urdf_with_missing_meshes_loads_without_them(tmp_path):
    path = tmp_path / "meshy.urdf"
    path.write_text(URDF)
    with pytest.warns(UserWarning, match="3 mesh geometries dropped.*inertials are kept"):
        arm = jaximp.load_arm(path, ee_body="l2")
    assert arm.nv == 2
    np.testing.assert_allclose(arm.mj_model.body_mass[1:], [1.0, 0.5])
    np.testing.assert_allclose(arm.torque_limit, [30, 20])
