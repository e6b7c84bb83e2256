"""Joint dry friction (frictionloss) on the serial-chain fast path: the solve against C MuJoCo's
converged solver on random states, whole runs against mj_step, gradients against finite
differences, and the engine choice."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

import jaximp
from jaximp import JaximpError, engines, rollout, scenario
from jaximp.engines import friction
from jaximp.simulate import make_config, prepare_inputs
from jaximp.staging import stager
from mujoco_replay import replay_in_c_mujoco

DATA = Path(__file__).parent / "data"
# Menagerie's franka_fr3/fr3.xml: frictionloss 1.137 on the shoulder and elbow joints, then
# 0.763, 0.44, 0.248 on the wrist's.
FR3_FRICTIONLOSS = [1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248]


@pytest.fixture(scope="module")
def puma():
    """The bundled PUMA 560 with its published viscous and Coulomb friction (damped joints)."""
    return jaximp.load_arm("puma560", friction=True)


@pytest.fixture(scope="module")
def panda():
    """A 7-dof Panda-like chain with the FR3's frictionloss and no damping (the undamped path)."""
    arm = jaximp.load_arm(DATA / "panda7_like.xml")
    spec = arm.spec.copy()
    for joint, fl in zip(spec.joints, FR3_FRICTIONLOSS):
        joint.frictionloss = fl
    return dataclasses.replace(arm, mj_model=spec.compile(), spec=spec, _mjx_cache={})


@pytest.fixture(scope="module")
def fr3():
    """A model with the structure of Menagerie's FR3 file as downloaded (damped joints with
    frictionloss from a default class, position servos, a keyframe)."""
    return jaximp.load_arm(DATA / "fr3_like.xml", ee_site="attachment_site")


@pytest.fixture(scope="module")
def panda_direct(panda):
    """The Panda-like chain with its friction rows' solref in MuJoCo's direct (-stiffness,
    -damping) form."""
    spec = panda.spec.copy()
    for joint in spec.joints:
        joint.solref_friction = [-200.0, -30.0]
    return dataclasses.replace(panda, mj_model=spec.compile(), spec=spec, _mjx_cache={})


def solver_model(arm, has_contact=False):
    m = engines.sim_model(arm, 1e-3, has_contact=has_contact)
    m.opt.iterations, m.opt.ls_iterations, m.opt.tolerance = 200, 100, 1e-15
    return m


@pytest.mark.parametrize("name", ["puma", "panda", "panda_direct"])
def test_solve_reaches_c_mujocos_optimum_on_random_states(name, request, x64):
    """Random poses, speeds from 1e-3 to 1 rad/s and applied torques up to 3x the friction bound:
    sticking, sliding and mixed joints; the acceleration and friction torque as C MuJoCo's
    converged Newton solver gives them (with solref in both of MuJoCo's forms)."""
    arm = request.getfixturevalue(name)
    m = solver_model(arm)
    rows = friction.DofFriction.from_model(m, m.opt.timestep)
    engine = engines.make_engine(arm, 1e-3, None)
    assert isinstance(engine, engines.ChainEngine) and engine.joint_friction == rows
    assert "serial-chain fast path" in engines.describe(engine, None) and "joint dry friction" in engines.describe(engine, None)
    np.testing.assert_allclose([float(w) for w in engine._dof_invweight()], m.dof_invweight0, rtol=1e-12)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    M = np.zeros((m.nv, m.nv))
    inputs, expected = [], []
    for _ in range(400):
        d.qpos[:] = m.qpos0 + rng.normal(0, 0.7, m.nq)
        d.qvel[:] = rng.normal(0, 1, m.nv) * rng.choice([1e-3, 1e-1, 1.0])
        d.qfrc_applied[:] = rng.normal(0, 1, m.nv) * m.dof_frictionloss * rng.choice([0.3, 1.0, 3.0])
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        inputs.append((M.copy(), d.qacc_smooth.copy(), d.qvel.copy()))
        expected.append((d.qacc.copy(), d.qfrc_constraint.copy()))
    M, a0, dq = (np.stack(x) for x in zip(*inputs))
    acc, torque = (np.stack(x) for x in zip(*expected))

    def solve(M, a0, dq):
        unstack = jaximp.linalg.unstack
        a, t, _, _ = friction.solve(stager(None), [unstack(row) for row in unstack(M)], unstack(a0), unstack(dq),
                              tuple(float(w) for w in m.dof_invweight0), rows)
        return jnp.stack(a), jnp.stack(t)

    got_acc, got_torque = jax.jit(jax.vmap(solve))(M, a0, dq)
    np.testing.assert_allclose(got_acc, acc, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got_torque, torque, atol=1e-9)
    sticking = np.sum(np.abs(torque) < 0.999 * m.dof_frictionloss)
    assert sticking > 100  # the states exercise the quadratic zone, not only sliding


@pytest.mark.parametrize("name", ["puma", "panda", "fr3"])
def test_runs_match_c_mujoco_step_by_step(name, request, x64):
    """A move that starts at rest and stops: every step as mj_step makes it (the PUMA's and the
    FR3's damped joints take the implicit-damping path, the Panda's the plain one)."""
    arm = request.getfixturevalue(name)
    q0 = arm.home if arm.nv == 7 else jaximp.solve_ik(arm, scenario.START)
    p, R = jaximp.ee_pose(arm, q0)
    start = np.concatenate([np.asarray(p), jaximp.rotation.matrix_to_rpy(np.asarray(R))])
    end = start + np.array([0.05, -0.03, 0.04, 0.0, 0.0, 0.1])
    ref = jaximp.trajectory.concatenate(jaximp.quintic(start, end, 0.15, 1e-3), jaximp.hold(end, 0.05, 1e-3))
    gains = jaximp.Gains(K=[800.0] * 3 + [40.0] * 3, B=[60.0] * 3 + [3.0] * 3)
    r = jaximp.simulate(arm, ref, gains, q0=q0, engine="chain").numpy()
    m = solver_model(arm)
    d = mujoco.MjData(m)
    S = arm.dof_to_ctrl()
    sticking = 0
    for k in range(len(r.time) - 1):
        d.qpos[:], d.qvel[:] = r.q[k], r.dq[k]
        d.ctrl[:] = S @ r.tau[k]
        mujoco.mj_step(m, d)
        np.testing.assert_allclose(d.qpos, r.q[k + 1], atol=1e-10)
        np.testing.assert_allclose(d.qvel, r.dq[k + 1], atol=1e-8)
        sticking += np.sum(np.abs(d.qfrc_constraint) < 0.999 * m.dof_frictionloss)
    assert 0 < sticking < (len(r.time) - 1) * m.nv  # joints both stick and slide


def test_gradients_match_finite_differences(panda, x64):
    """Reverse and forward mode through the friction solve, w.r.t. the gains and the start."""
    ref = jaximp.hold(np.concatenate([np.asarray(jaximp.ee_pose(panda, panda.home)[0]), [np.pi, 0.0, 0.0]]), 0.04, 1e-3)

    def loss(K, B, dq0):
        r = jaximp.simulate(panda, ref, jaximp.Gains(K=K, B=B), q0=panda.home, dq0=dq0, engine="chain")
        return jnp.sum(r.e**2) + 1e-3 * jnp.sum(r.dq**2)

    K, B = jnp.array([600.0] * 3 + [30.0] * 3), jnp.array([50.0] * 3 + [2.0] * 3)
    dq0 = jnp.array([0.3, -0.2, 0.25, 0.1, -0.3, 0.2, 0.4])
    check_grads(jaximp.jit(loss), (K, B, dq0), order=1, modes=("rev", "fwd"), eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("warm", ["unconstrained", "perturbed"])
def test_solve_with_contact_rows_reaches_c_mujocos_optimum_on_random_states(panda, warm, x64):
    """Joint friction and the friction pyramid's four rows in one solve: random poses about one
    where the sphere touches a table, random speeds and applied torques, so rows push or not and
    joints stick or slide; the solve (from the unconstrained acceleration, or from a perturbed
    warm start) against C MuJoCo's converged solver on the same rows."""
    p, _ = jaximp.ee_pose(panda, panda.home)
    wall = jaximp.Wall(point=(0.0, 0.0, float(p[2]) - 0.01), normal=(0.0, 0.0, 1.0), friction=0.8)
    m = solver_model(jaximp.scene.contact_arm(panda, wall), has_contact=True)
    rows = friction.DofFriction.from_model(m, m.opt.timestep)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    M = np.zeros((m.nv, m.nv))
    inputs, expected = [], []
    while len(inputs) < 300:
        d.qpos[:] = panda.home + rng.normal(0, 0.03, m.nq)
        d.qvel[:] = rng.normal(0, 1, m.nv) * rng.choice([1e-2, 1e-1, 1.0])
        d.qfrc_applied[:] = rng.normal(0, 1, m.nv) * m.dof_frictionloss * rng.choice([0.3, 1.0, 3.0, 10.0])
        mujoco.mj_forward(m, d)
        if d.ncon != 1:
            continue
        mujoco.mj_fullM(m, d, M)
        contact = d.efc_type == mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL
        start = d.qacc_smooth + (rng.normal(0, 1, m.nv) * np.abs(d.qacc - d.qacc_smooth) if warm == "perturbed" else 0.0)
        inputs.append((M.copy(), d.qacc_smooth.copy(), d.qvel.copy(), start, d.efc_J.reshape(d.nefc, m.nv)[contact],
                       d.efc_aref[contact], d.efc_R[contact]))
        expected.append((d.qacc.copy(), d.efc_force[contact]))
    M, a0, dq, start, J, aref, R = (np.stack(x) for x in zip(*inputs))
    acc, force = (np.stack(x) for x in zip(*expected))

    def solve(M, a0, dq, start, J, aref, R):
        unstack = jaximp.linalg.unstack
        rows_c = friction.Contact(jnp.asarray(True), [unstack(j) for j in unstack(J)], unstack(aref), unstack(R))
        a, _, f, _ = friction.solve(stager(None), [unstack(row) for row in unstack(M)], unstack(a0), unstack(dq),
                                    tuple(float(w) for w in m.dof_invweight0), rows, unstack(start), rows_c)
        return jnp.stack(a), jnp.stack(f)

    got_acc, got_force = jax.jit(jax.vmap(solve))(M, a0, dq, start, J, aref, R)
    np.testing.assert_allclose(got_acc, acc, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(got_force, force, rtol=1e-9, atol=1e-8)
    # The contact sticks (all four edges push), slides (some do) and lifts off (none does).
    pushing = np.sum(force > 0, axis=1)
    assert np.sum(pushing == 4) > 50 and np.sum((pushing > 0) & (pushing < 4)) > 20 and np.any(pushing == 0)


def landing(panda, wall_friction):
    """A move down onto a table 2 mm below the end effector's sphere and across it, fast enough to
    bounce: ``(reference, gains, wall)``."""
    p, R = jaximp.ee_pose(panda, panda.home)
    start = np.concatenate([np.asarray(p), jaximp.rotation.matrix_to_rpy(np.asarray(R))])
    end = start + np.array([0.04, 0.03, -0.03, 0.0, 0.0, 0.0])
    ref = jaximp.trajectory.concatenate(jaximp.quintic(start, end, 0.15, 1e-3), jaximp.hold(end, 0.15, 1e-3))
    gains = jaximp.Gains(K=[1500.0] * 3 + [60.0] * 3, B=[40.0] * 3 + [3.0] * 3)
    wall = jaximp.Wall(point=(0.0, 0.0, float(p[2]) - 0.012), normal=(0.0, 0.0, 1.0), friction=wall_friction, solref=(0.005, 0.5))
    return ref, gains, wall


@pytest.mark.parametrize("name, wall_friction", [("puma", 0.0), ("puma", 0.6), ("panda", 0.0), ("panda", 0.8)])
def test_against_a_wall_runs_match_c_mujoco(name, wall_friction, request, x64):
    """Joint friction and the wall's contact in one solve: the PUMA (damped) pressing on the table
    and sliding along it, the Panda-like arm (undamped) landing on a table, bouncing and sliding;
    frictionless and with the friction pyramid. Every step's contact wrench and state as mj_step
    makes them."""
    arm = request.getfixturevalue(name)
    if name == "puma":
        sc = scenario.wall(arm, duration=0.5, settle=0.2)
        wall = jaximp.Wall(point=sc.wall.point, normal=sc.wall.normal, friction=wall_friction)
        q0 = jaximp.solve_ik(arm, np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0]))
        ref, gains = sc.reference, sc.gains
    else:
        ref, gains, wall = landing(arm, wall_friction)
        q0 = arm.home
    assert isinstance(engines.make_engine(arm, 1e-3, wall), engines.ChainEngine)
    r = jaximp.simulate(arm, ref, gains, q0=q0, scene=wall).numpy()
    err, touching = replay_in_c_mujoco(arm, wall, r)
    assert err["force"] < 1e-6 and err["q"] < 1e-9 and err["site"] < 1e-9, err
    assert touching > 90 and r.F_ext[:, 2].max() > 5.0
    if wall_friction:
        assert np.abs(r.F_ext[:, :2]).max() > 1.0  # the wall's friction is felt
    if name == "panda":
        fn = r.F_ext[:, 2]
        onsets, lift_offs = (np.flatnonzero(a & b) for a, b in (((fn[1:] > 0), (fn[:-1] == 0)), ((fn[1:] == 0), (fn[:-1] > 0))))
        assert len(onsets) and np.any(lift_offs > onsets[0]), "the run should land and lift off"


def test_against_a_wall_gradients_match_finite_differences(panda, x64):
    """Reverse mode through the solve of both kinds of rows (forward mode shares its code with the
    friction-only test's), the arm pressing on a table
    (with friction), bouncing off and landing again: w.r.t. the gains, the start's speeds and the wall's
    stiffness (its solref time constant, a program input)."""
    p, R = jaximp.ee_pose(panda, panda.home)
    wall = jaximp.Wall(point=(0.0, 0.0, float(p[2]) - 0.0098), normal=(0.0, 0.0, 1.0), friction=0.5)
    hold = jaximp.hold((np.asarray(p) - np.array([0.0, 0.0, 0.003]), np.asarray(R)), 0.04, 1e-3)
    ref, q0, _, f_ext, dt = prepare_inputs(panda, hold, panda.home, None, None, None)
    engine = engines.make_engine(panda, dt, wall)
    config = make_config(scene_=wall)

    def loss(K, B, dq0, timeconst):
        walled = engine.with_plane(jnp.asarray(wall.point), jnp.stack([timeconst, 1.0]))
        r = rollout.rollout(walled, config, ref, jaximp.Gains(K=K, B=B), q0, dq0, f_ext)
        return jnp.sum(r.e**2) + 1e-3 * jnp.sum(r.dq**2) + 1e-6 * jnp.sum(r.F_ext**2)

    K, B = jnp.array([4000.0] * 3 + [30.0] * 3), jnp.array([50.0] * 3 + [2.0] * 3)
    dq0 = jnp.array([0.06, -0.04, 0.05, 0.02, -0.06, 0.04, 0.08])
    fn = np.asarray(rollout.rollout(engine, config, ref, jaximp.Gains(K=K, B=B), q0, dq0, f_ext).F_ext[:, 2])
    assert np.sum(fn > 0) > 15 and np.any((fn[1:] > 0) & (fn[:-1] == 0))  # it bounces off and lands again
    check_grads(jaximp.jit(loss), (K, B, dq0, jnp.asarray(0.01)), order=1, modes=("rev",), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_walls_choose_their_engine(panda):
    """Joint friction with a wall runs on the fast path; with an elliptic friction cone it needs
    MJX, and asking for the chain then says so."""
    assert isinstance(engines.make_engine(panda, 1e-3, jaximp.Wall(point=(0.5, 0.0, 0.2), friction=0.5)), engines.ChainEngine)
    spec = panda.spec.copy()
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    elliptic = dataclasses.replace(panda, mj_model=spec.compile(), spec=spec, _mjx_cache={})
    rough = jaximp.Wall(point=(0.5, 0.0, 0.2), friction=0.5)
    assert isinstance(engines.make_engine(elliptic, 1e-3, rough), engines.MjxEngine)
    with pytest.raises(JaximpError, match="pyramidal"):
        engines.make_engine(elliptic, 1e-3, rough, "chain")


def test_mjx_engine_differentiates_joint_friction(puma, x64):
    """On MJX (for models off the fast path) joint friction without a wall is one warm-started
    Newton iteration per step, so reverse mode works; its gradient against finite differences."""
    ref = jaximp.hold(scenario.START, 0.03, 1e-3)
    q0 = jaximp.solve_ik(puma, scenario.START)

    def loss(s, dq0):
        gains = jaximp.Gains(K=jnp.asarray(scenario.K_DEFAULT) * s[0], B=jnp.asarray(scenario.B_DEFAULT) * s[1])
        r = jaximp.simulate(puma, ref, gains, q0=q0, dq0=dq0, engine="mjx")
        return jnp.sum(r.e**2) + 1e-3 * jnp.sum(r.dq**2)

    check_grads(jaximp.jit(loss), (jnp.array([1.5, 1.2]), jnp.array([0.3, -0.4, 0.5, 0.2, -0.3, 0.6])), order=1, modes=("rev",),
                eps=1e-6, atol=1e-6, rtol=1e-4)


def test_regulariser_follows_a_payload(puma):
    """With a payload's mass set on the engine, the rows' ``dof_invweight0`` is MuJoCo's for the
    model built with that payload."""
    engine = engines.make_engine(jaximp.arm.payload_template(puma), 1e-3, None).with_payload(2.5)
    heavy = jaximp.with_payload(puma, 2.5)
    np.testing.assert_allclose([float(w) for w in engine.dof_weight], heavy.mj_model.dof_invweight0, rtol=1e-5)
    assert not np.allclose(heavy.mj_model.dof_invweight0, puma.mj_model.dof_invweight0, rtol=1e-3)
