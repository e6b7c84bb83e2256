"""The bundled models against independent references, and load_arm's handling of any arm."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

import jaximp
from jaximp import ArmError

import puma_reference as ref

DATA = Path(__file__).parent / "data"
DEG = np.pi / 180


def random_states(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_range.T
    return rng.uniform(lo, hi, (n, arm.nv)), rng.normal(0, 1.5, (n, arm.nv)), rng.normal(0, 3, (n, arm.nv))


def mj_state(arm, q, dq=None):
    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    d.qvel[:] = 0 if dq is None else dq
    mujoco.mj_forward(m, d)
    return m, d


def test_puma_matches_independent_dh_model(puma):
    for q, dq, ddq in zip(*random_states(puma, 20)):
        m, d = mj_state(puma, q, dq)
        M = np.zeros((6, 6))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, ref.mass_matrix(q), atol=1e-9)
        # qfrc_bias = C(q, dq) dq + g(q); check g and C dq separately.
        np.testing.assert_allclose(d.qfrc_bias, ref.rne(q, dq, np.zeros(6)), atol=1e-9)
        _, d0 = mj_state(puma, q)
        np.testing.assert_allclose(d0.qfrc_bias, ref.rne(q, np.zeros(6), np.zeros(6)), atol=1e-9)
        p, R = ref.fk(q)
        np.testing.assert_allclose(d.site_xpos[puma.ee_site_id], p, atol=1e-12)
        np.testing.assert_allclose(d.site_xmat[puma.ee_site_id].reshape(3, 3), R, atol=1e-12)
        jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
        mujoco.mj_jacSite(m, d, jacp, jacr, puma.ee_site_id)
        np.testing.assert_allclose(np.vstack([jacp, jacr]), ref.jacobian(q), atol=1e-12)
        d.qacc[:] = ddq
        mujoco.mj_inverse(m, d)
        np.testing.assert_allclose(d.qfrc_inverse, ref.rne(q, dq, ddq), atol=1e-9)


@pytest.mark.parametrize(
    "q_deg, g_expected",
    [((0, 0, 0, 0, 0, 0), [0, 37.4837, 0.2489, 0, 0, 0]), ((0, 45, -180, 0, 45, 0), [0, 31.6399, 6.0351, 0, 0.0283, 0])],
)
def test_puma_gravity_spot_checks(puma, q_deg, g_expected):
    _, d = mj_state(puma, np.array(q_deg) * DEG)
    np.testing.assert_allclose(d.qfrc_bias, g_expected, atol=6e-5)


def test_puma_model_contents(puma):
    m = puma.mj_model
    assert puma.joint_names == ("q1", "q2", "q3", "q4", "q5", "q6")
    np.testing.assert_allclose(np.degrees(puma.joint_range[:, 0]), [-160, -45, -225, -110, -100, -266])
    np.testing.assert_allclose(np.degrees(puma.joint_range[:, 1]), [160, 225, 45, 170, 100, 266])
    np.testing.assert_allclose(puma.torque_limit, [97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    assert np.all(m.dof_damping == 0) and np.all(m.dof_frictionloss == 0) and np.all(m.dof_armature == 0)


def test_puma_armature_and_friction_options(puma):
    arm = jaximp.load_arm("puma560", armature=True, friction=True)
    G = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
    Jm = np.array([2e-4] * 3 + [3.3e-5] * 3)
    Bm = np.array([1.48e-3, 8.17e-4, 1.38e-3, 7.12e-5, 8.26e-5, 3.67e-5])
    np.testing.assert_allclose(arm.mj_model.dof_armature, Jm * G**2, rtol=1e-4)
    np.testing.assert_allclose(arm.mj_model.dof_damping, Bm * G**2, rtol=1e-4)
    assert np.all(arm.mj_model.dof_frictionloss > 0)
    q = np.array([0.3, 0.5, -2.0, 0.1, 0.4, 0.2])
    m1, d1 = mj_state(puma, q)
    m2, d2 = mj_state(arm, q)
    M1, M2 = np.zeros((6, 6)), np.zeros((6, 6))
    mujoco.mj_fullM(m1, d1, M1)
    mujoco.mj_fullM(m2, d2, M2)
    np.testing.assert_allclose(M2 - M1, np.diag(Jm * G**2), rtol=1e-4, atol=1e-12)


def test_planar_arm_is_analytic(planar):
    l1, l2, m1, m2 = 0.5, 0.4, 1.0, 0.8
    I1, I2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    for q, dq, _ in zip(*random_states(planar, 5)):
        m, d = mj_state(planar, q, dq)
        c2 = np.cos(q[1])
        M11 = I1 + I2 + m1 * (l1 / 2) ** 2 + m2 * (l1**2 + (l2 / 2) ** 2 + l1 * l2 * c2)
        M12 = I2 + m2 * ((l2 / 2) ** 2 + l1 * l2 / 2 * c2)
        M = np.zeros((2, 2))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, [[M11, M12], [M12, I2 + m2 * (l2 / 2) ** 2]], atol=1e-8)
        tip = [l1 * np.cos(q[0]) + l2 * np.cos(q.sum()), 0, l1 * np.sin(q[0]) + l2 * np.sin(q.sum())]
        np.testing.assert_allclose(d.site_xpos[planar.ee_site_id], tip, atol=1e-12)


def test_urdf_with_fixed_tool_link_gets_motors_from_effort():
    arm = jaximp.load_arm(DATA / "two_link.urdf", ee_body="tool")
    assert arm.nv == 2 and arm.mj_model.nu == 2
    np.testing.assert_allclose(arm.torque_limit, [30, 20])
    _, d = mj_state(arm, np.zeros(2))
    np.testing.assert_allclose(d.site_xpos[arm.ee_site_id], [0, 0, 0.9], atol=1e-12)
    _, d = mj_state(arm, np.array([np.pi / 2, 0]))  # about +y: z turns towards +x
    np.testing.assert_allclose(d.site_xpos[arm.ee_site_id], [0.9, 0, 0], atol=1e-12)


def test_mjcf_without_actuators_gets_motors(tmp_path):
    xml = (DATA.parent.parent / "jaximp" / "models" / "planar2.xml").read_text()
    start, end = xml.index("<actuator>"), xml.index("</actuator>") + len("</actuator>")
    path = tmp_path / "bare.xml"
    path.write_text(xml[:start] + xml[end:])
    arm = jaximp.load_arm(path, torque_limits=[5, 4])
    np.testing.assert_allclose(arm.torque_limit, [5, 4])
    assert arm.mj_model.nu == 2
    with pytest.raises(ArmError, match="has no actuators; pass add_motors=True"):
        jaximp.load_arm(path, add_motors=False)


def _write(tmp_path, body, actuators=""):
    path = tmp_path / "arm.xml"
    path.write_text(f"<mujoco><worldbody>{body}</worldbody><actuator>{actuators}</actuator></mujoco>")
    return path


LINK = '<body name="b{i}" pos="{x} 0 0"><joint name="j{i}" axis="0 1 0"/><geom type="capsule" size="0.05" fromto="0 0 0 0.3 0 0"/>{inner}</body>'


@pytest.mark.parametrize(
    "case, kwargs, message",
    [
        ("missing", {}, "no arm model at"),
        ("garbage", {}, "could not parse the model file"),
        ("free", {}, "floating base"),
        ("nojoint", {}, "has no movable joints"),
        ("nosite", {}, "no end-effector site named 'ee'.*ee_body"),
        ("nobody", {"ee_body": "hand"}, "no body \\(link\\) named 'hand'"),
        ("ball", {}, "not hinge or slide"),
        ("position", {"actuators": "error"}, "not direct joint torque motors.*actuators='replace'"),
        ("mode", {"actuators": "servo"}, "actuators='servo': choose one of"),
        ("weldname", {"weld": {"nope": 0.0}}, "has no joint 'nope'"),
        ("weldchain", {"weld": {"j0": 0.0}}, "'j0' is on the chain to the end effector"),
        ("partial", {}, "one torque motor per joint; joints without one: \\['j1'\\]"),
        ("badlimits", {"torque_limits": [1.0]}, "torque_limits must be 2 positive values"),
        ("armature", {"armature": True}, "needs the custom numeric 'jaximp_armature'"),
        ("suffix", {}, "not an MJCF"),
    ],
)
def test_load_arm_bad_input(tmp_path, case, kwargs, message):
    chain = LINK.format(i=0, x=0, inner=LINK.format(i=1, x=0.3, inner='<site name="ee" pos="0.3 0 0"/>'))
    two_motors = '<motor joint="j0"/><motor joint="j1"/>'
    if case == "missing":
        path = tmp_path / "nope.xml"
    elif case == "garbage":
        path = tmp_path / "bad.xml"
        path.write_text("<mujoco><worldbody><body>")
    elif case == "free":
        path = _write(tmp_path, '<body><freejoint/><geom size="0.1"/><site name="ee"/></body>')
    elif case == "nojoint":
        path = _write(tmp_path, '<body><geom size="0.1"/><site name="ee"/></body>')
    elif case == "nosite":
        path = _write(tmp_path, chain.replace('<site name="ee" pos="0.3 0 0"/>', ""), two_motors)
    elif case == "ball":
        path = _write(tmp_path, '<body><joint name="j0" type="ball"/><geom size="0.1"/><site name="ee"/></body>')
    elif case in ("position", "mode"):
        path = _write(tmp_path, chain, '<position joint="j0"/><motor joint="j1"/>')
    elif case == "partial":
        path = _write(tmp_path, chain, '<motor joint="j0"/>')
    elif case == "suffix":
        path = tmp_path / "arm.txt"
        path.write_text("hello")
    else:
        path = _write(tmp_path, chain, "" if case == "badlimits" else two_motors)
        if case.startswith("weld"):  # a third link off the chain, so there is something to weld
            path = _write(tmp_path, chain.replace('<site name="ee" pos="0.3 0 0"/>', '<site name="ee" pos="0.3 0 0"/>'
                                                  + LINK.format(i=2, x=0.3, inner="")), two_motors)
    expected = FileNotFoundError if case == "missing" else ArmError
    with pytest.raises(expected, match=message):
        jaximp.load_arm(path, **kwargs)


def test_payload_adds_its_weight_at_the_end_effector(puma):
    """The payload's gravity torque is J_p(com)^T m g: its weight acting at the point ``com`` in
    the site frame; a bad mass is refused."""
    heavy = jaximp.with_payload(puma, 2.5, com=(0.0, 0.0, 0.1))
    q = np.array([0.3, -0.7, 0.9, 0.4, -0.6, 1.1])
    m, d = mj_state(puma, q)
    mh, dh = mj_state(heavy, q)
    point = d.site_xpos[puma.ee_site_id] + d.site_xmat[puma.ee_site_id].reshape(3, 3) @ [0, 0, 0.1]
    jacp = np.zeros((3, puma.nv))
    mujoco.mj_jac(m, d, jacp, None, point, puma.ee_body_id)
    np.testing.assert_allclose(dh.qfrc_bias - d.qfrc_bias, -jacp.T @ (2.5 * m.opt.gravity), atol=1e-9)
    assert heavy.nv == puma.nv and np.array_equal(heavy.torque_limit, puma.torque_limit)
    with pytest.raises(ArmError, match="payload mass must be a positive number of kg"):
        jaximp.with_payload(puma, 0.0)
    with pytest.raises(ArmError, match="payload radius must be a positive number of m"):
        jaximp.with_payload(puma, 1.0, radius=-0.1)
    with pytest.raises(ArmError, match="payload com must be 3 finite coordinates"):
        jaximp.with_payload(puma, 1.0, com=(0, 0))
