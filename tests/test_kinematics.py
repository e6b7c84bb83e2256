"""JAX kinematics against C MuJoCo, rotation helpers, gradients, and inverse kinematics."""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

import jaximp
from finite_differences import check_directional_derivatives
from jaximp import kinematics, rotation


def mujoco_pose_jac(arm, q):
    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jacp, jacr = np.zeros((3, arm.nv)), np.zeros((3, arm.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, arm.ee_site_id)
    return d.site_xpos[arm.ee_site_id].copy(), d.site_xmat[arm.ee_site_id].reshape(3, 3).copy(), np.vstack([jacp, jacr])


def fk(arm):
    return jaximp.jit(lambda q: kinematics.ee_pose(arm, q))


def random_q(arm, n, seed=1):
    lo, hi = arm.joint_range.T
    return np.random.default_rng(seed).uniform(lo, hi, (n, arm.nv))


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_jax_kinematics_match_c_mujoco(request, puma, precision):
    if precision == "f64":
        request.getfixturevalue("x64")
    tol = 1e-12 if precision == "f64" else 2e-5
    qs = random_q(puma, 8)
    pose = jax.jit(jax.vmap(lambda q: kinematics.ee_pose(puma, q)))
    jac = jax.jit(jax.vmap(lambda q: kinematics.ee_jacobian(puma, q)))
    p, R = pose(jnp.asarray(qs))
    J = jac(jnp.asarray(qs))
    assert p.dtype == (jnp.float64 if precision == "f64" else jnp.float32)
    for i, q in enumerate(qs):
        p_ref, R_ref, J_ref = mujoco_pose_jac(puma, q)
        np.testing.assert_allclose(p[i], p_ref, atol=tol)
        np.testing.assert_allclose(R[i], R_ref, atol=tol)
        np.testing.assert_allclose(J[i], J_ref, atol=tol)


def test_gradients_of_pose_jacobian_and_orientation_error(puma, x64):
    q = jnp.asarray(random_q(puma, 1, seed=3)[0])
    pose_and_jac = lambda q: (kinematics.ee_pose(puma, q), kinematics.ee_jacobian(puma, q))  # noqa: E731
    check_directional_derivatives(pose_and_jac, (q,), modes=("fwd", "rev"), eps=1e-5, rtol=1e-6, atol=1e-8)
    R0 = rotation.rpy_to_matrix(jnp.array([0.3, -0.4, 1.2]))
    err = jax.jit(lambda w: rotation.orientation_error(R0, rotation.exp(w) @ R0))
    for w in [jnp.zeros(3), jnp.array([0.2, -0.1, 0.5]), jnp.array([0.0, 0.0, 3.0])]:
        check_grads(err, (w,), order=2, modes=["fwd", "rev"])
    # At zero error the orientation error is -w to first order: its Jacobian is -I.
    np.testing.assert_allclose(jax.jacobian(err)(jnp.zeros(3)), -np.eye(3), atol=1e-12)


def test_log_exp_round_trip_including_near_pi(x64):
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 44), [0.0, 1e-9, 1e-4, np.pi - 1e-6, np.pi - 1e-3, np.pi]])
    w = jnp.asarray(axes * angles[:, None])
    w_back = rotation.log(rotation.exp(w))
    same = np.linalg.norm(np.asarray(w_back - w), axis=1) < 1e-6
    # At exactly pi, w and -w are the same rotation.
    flipped = np.linalg.norm(np.asarray(w_back + w), axis=1) < 1e-6
    assert np.all(same | (flipped & (angles > np.pi - 1e-5)))
    g = jax.jit(jax.vmap(jax.jacobian(lambda w: rotation.log(rotation.exp(w)))))(w)
    assert np.all(np.isfinite(np.asarray(g)))


def test_rpy_quaternion_and_matrix_agree_with_mujoco(x64):
    rng = np.random.default_rng(2)
    for rpy in rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (20, 3)):
        R = np.asarray(rotation.rpy_to_matrix(jnp.asarray(rpy)))
        Rz, Ry, Rx = (np.asarray(rotation.exp(jnp.asarray(a * e))) for a, e in zip(rpy[::-1], np.eye(3)[::-1]))
        np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
        np.testing.assert_allclose(rotation.matrix_to_rpy(jnp.asarray(R)), rpy, atol=1e-10)
        quat = np.asarray(rotation.matrix_to_quat(jnp.asarray(R)))
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        np.testing.assert_allclose(mat.reshape(3, 3), R, atol=1e-10)
        np.testing.assert_allclose(rotation.quat_to_matrix(jnp.asarray(quat)), R, atol=1e-12)


def test_ik_round_trips_fk(puma, x64):
    rng = np.random.default_rng(4)
    for _ in range(3):
        # Stay away from the wrist singularity (q5 = 0) and the joint limits.
        q = puma.home + rng.uniform(-0.4, 0.4, 6)
        p, R = (np.asarray(a) for a in fk(puma)(jnp.asarray(q)))
        q_ik = jaximp.solve_ik(puma, p, R)
        assert np.all(q_ik >= puma.joint_range[:, 0]) and np.all(q_ik <= puma.joint_range[:, 1])
        p2, R2 = fk(puma)(jnp.asarray(q_ik))
        assert np.max(np.abs(np.asarray(p2) - p)) < 1e-6
        assert np.max(np.abs(np.asarray(rotation.orientation_error(R, R2)))) < 1e-6


def test_ik_accepts_a_pose_vector_in_float32(puma):
    p, R = fk(puma)(jnp.asarray(puma.home + 0.1))
    pose = np.concatenate([np.asarray(p), np.asarray(rotation.matrix_to_rpy(R))])
    q = jaximp.solve_ik(puma, pose)
    p2, _ = fk(puma)(jnp.asarray(q))
    np.testing.assert_allclose(p2, p, atol=5e-5)


@pytest.mark.parametrize(
    "args, kwargs, error, message",
    [
        (([2.0, 0.0, 0.5, 0, 0, 0],), {}, jaximp.UnreachablePoseError,
         r"\[2.0, 0.0, 0.5\] m is not reachable by puma560: it lies 2.06 m from the first joint's anchor, and the arm reaches at most 1.69 m"),
        (([0.5, 0.0, 0.5],), {}, ValueError, "give a \\(6,\\) pose"),
        (([0.5, 0.0, 0.5], np.ones((3, 3))), {}, ValueError, "proper rotation matrix"),
        (([0.5, 0.0, 0.5, 0, 0, 0],), {"q_init": np.zeros(5)}, ValueError, "q_init must have shape \\(6,\\)"),
    ],
)
def test_ik_bad_input(puma, args, kwargs, error, message):
    with pytest.raises(error, match=message):
        jaximp.solve_ik(puma, *args, **kwargs)


@pytest.mark.parametrize("name", ["puma560", "planar2"])
def test_reach_bounds_every_configuration(name):
    """No configuration inside the limits takes the site out of the reach ball; the planar arm,
    stretched out, touches its edge."""
    from jaximp import ik

    arm = jaximp.load_arm(name)
    center, radius = ik.reach(arm)
    lo, hi = ik._finite_range(arm)
    qs = np.random.default_rng(0).uniform(lo, hi, size=(500, arm.nv))
    distance = np.array([np.linalg.norm(arm.site_kinematics(q)[0] - center) for q in qs])
    assert distance.max() <= radius + 1e-12
    if name == "planar2":
        np.testing.assert_allclose(np.linalg.norm(arm.site_kinematics(np.zeros(arm.nv))[0] - center), radius, rtol=1e-12)


def test_ik_reaches_poses_against_the_joint_limits(puma, x64):
    """Damped least squares clipped at the limits stalls on this pose (two joints 1 mrad inside
    their limits); the bounded least-squares fallback reaches it."""
    from jaximp import ik

    q_true = np.array([-2.7915268, 0.89490546, -0.53922172, -1.53976752, 1.27911436, -4.64157581])
    p, R = (np.asarray(a) for a in kinematics.ee_pose(puma, q_true))
    lo, hi = ik._finite_range(puma)
    starts = np.vstack([puma.home, np.random.default_rng(0).uniform(lo, hi, size=(16, 6))])
    _, err = ik._batched_ik(puma, True, len(starts))(p, R, starts)
    assert np.abs(np.asarray(err)).max(axis=1).min() > 1e-3  # DLS alone: no start converges
    q = jaximp.solve_ik(puma, p, R)
    p_q, R_q = kinematics.ee_pose(puma, q)
    np.testing.assert_allclose(p_q, p, atol=1e-9)
    np.testing.assert_allclose(R_q, R, atol=1e-9)
    assert np.all(q >= puma.joint_range[:, 0]) and np.all(q <= puma.joint_range[:, 1])


def test_the_matlab_start_pose_is_out_of_reach_within_the_limits(puma, x64):
    """[0.5, 0, 0.3] m with the identity rotation needs q1 and q2 outside their ranges on this model
    (e.g. q = [-3.446, -1.683, -3.115, 0, -1.485, 3.446]); the error says how close it came."""
    q_outside = np.array([-3.446, -1.683, -3.115, 0.0, -1.485, 3.446])
    p, R = kinematics.ee_pose(puma, q_outside)
    np.testing.assert_allclose(p, [0.5, 0.0, 0.3], atol=2e-3)
    np.testing.assert_allclose(R, np.eye(3), atol=2e-3)
    with pytest.raises(jaximp.UnreachablePoseError, match=r"within its joint limits: the best of 81 starts is off by 0\.2.*; it rests on q1 at its upper limit"):
        jaximp.solve_ik(puma, [0.5, 0.0, 0.3, 0.0, 0.0, 0.0])


def test_ik_solves_random_reachable_poses_of_a_7_joint_arm(x64):
    """Poses from forward kinematics of random joints inside the limits of an arm with the Franka
    Panda's kinematics (benchmarks/ik.py measures the rate over 1000 poses)."""
    arm = jaximp.load_arm(Path(__file__).parent / "data" / "panda7_like.xml")
    rng = np.random.default_rng(1)
    for q in rng.uniform(arm.joint_range[:, 0], arm.joint_range[:, 1], size=(10, arm.nv)):
        p, R = (np.asarray(a) for a in kinematics.ee_pose(arm, q))
        q_ik = jaximp.solve_ik(arm, p, R)
        p_ik, R_ik = (np.asarray(a) for a in kinematics.ee_pose(arm, q_ik))
        np.testing.assert_allclose(p_ik, p, atol=1e-6)
        np.testing.assert_allclose(R_ik, R, atol=1e-6)
        assert np.all(q_ik >= arm.joint_range[:, 0]) and np.all(q_ik <= arm.joint_range[:, 1])
