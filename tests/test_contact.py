"""The wall's contact on the serial-chain fast path: against C MuJoCo's mj_step and the MJX engine,
gradients against finite differences, engine choice."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaximp
from jaximp import JaximpError, engines, metrics, param, rollout, scenario, scene
from jaximp.objectives import Objective
from jaximp.simulate import make_config, prepare_inputs
from finite_differences import central_difference
from mujoco_replay import replay_in_c_mujoco


@pytest.fixture(scope="session")
def arm():
    return scenario.default_arm()


def start_pose(arm, sc):
    return jaximp.solve_ik(arm, np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0]))


def test_wall_scenario_matches_c_mujoco(arm, x64):
    """The whole default wall scenario (5 s along the table, 2 s holding): force within 1e-6 N and
    pose within 1e-9 m of mj_step at every step."""
    sc = scenario.wall(arm)
    assert type(engines.make_engine(arm, 1e-3, sc.wall)).__name__ == "ChainEngine"
    r = jaximp.simulate(arm, sc.reference, sc.gains, q0=start_pose(arm, sc), scene=sc.wall).numpy()
    err, touching = replay_in_c_mujoco(arm, sc.wall, r)
    assert touching > 0.9 * len(r.time)
    assert err["force"] < 1e-6 and err["q"] < 1e-9 and err["site"] < 1e-9, err
    assert abs(r.F_ext[-1, 2] - 10.0) < 0.5  # pressing with F_d at rest


def test_contact_that_starts_and_breaks_mid_run_matches_c_mujoco(arm, x64):
    """A table 4 mm below the start, a fast move: the arm lands and bounces off, with damped
    joints (the implicit-damping path); every step as mj_step makes it."""
    spec = arm.spec.copy()
    for joint, b in zip(spec.joints, [0.5, 0.5, 0.5, 0.05, 0.05, 0.05]):
        joint.damping = [b, 0.0, 0.0]
    damped = dataclasses.replace(arm, mj_model=spec.compile(), spec=spec, _mjx_cache={})
    sc = scenario.wall(damped, duration=0.4, settle=0.2)
    wall = jaximp.Wall(point=np.subtract(sc.wall.point, (0, 0, 0.004)), normal=sc.wall.normal, solref=(0.005, 0.7))
    r = jaximp.simulate(damped, sc.reference, sc.gains, q0=start_pose(damped, sc), scene=wall).numpy()
    fn = r.F_ext[:, 2]
    onsets = np.flatnonzero((fn[1:] > 0) & (fn[:-1] == 0))
    lift_offs = np.flatnonzero((fn[1:] == 0) & (fn[:-1] > 0))
    assert fn[0] == 0 and len(onsets) and np.any(lift_offs > onsets[0]), "the run should land and lift off"
    err, _ = replay_in_c_mujoco(damped, wall, r)
    assert err["force"] < 1e-6 and err["q"] < 1e-9 and err["site"] < 1e-9, err


@pytest.mark.parametrize("law", ["jt", "hybrid", "admittance"])
def test_chain_contact_matches_the_mjx_engine(arm, law):
    """Same wall run on both engines (f32), for an impedance law and the two force laws: MJX's
    warm-started single Newton iteration is the only difference, small against the force and the
    motion. This fast move chatters on the table for a while (whatever the law); the force laws
    feed the measured force back, so there the step-by-step force differs in phase, and the
    engines are compared on the motion and the impulse."""
    sc = scenario.wall(arm, duration=0.3, settle=0.1)
    q0 = start_pose(arm, sc)
    runs = [jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, scene=sc.wall, engine=e, law=law).numpy()
            for e in ("chain", "mjx")]
    if law == "jt":
        np.testing.assert_allclose(runs[0].F_ext, runs[1].F_ext, atol=0.1)
    np.testing.assert_allclose(runs[0].F_ext[:, 2].sum(), runs[1].F_ext[:, 2].sum(), rtol=1e-3)
    np.testing.assert_allclose(runs[0].x, runs[1].x, atol=1e-5 if law == "jt" else 1e-4)
    assert np.max(runs[0].F_ext[:, 2]) > 5


def test_wall_gradient_matches_finite_differences(arm, x64):
    """d(normal-force error)/d(K scale, B scale, wall stiffness) through a run whose contact
    starts mid-way (holding 1 mm above the table, pressing down), against central differences."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    wall = jaximp.Wall(point=np.subtract(sc.wall.point, (0, 0, 0.001)), normal=sc.wall.normal)
    config = make_config(scene_=wall, actuator=jaximp.Actuator(saturation="smooth"))
    hold = jaximp.hold((np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0])), 0.15, 1e-3)
    ref, q0, dq0, f_ext, dt = prepare_inputs(arm, hold, start_pose(arm, sc), None, None, None)
    engine = engines.make_engine(arm, dt, wall)
    point = jnp.asarray(wall.point)

    def loss(p):
        gains = jaximp.Gains(K=sc.gains.K * p[0], B=sc.gains.B * p[1], F_d=sc.gains.F_d)
        walled = engine.with_plane(point, jnp.stack([p[2], 1.0]))
        r = rollout.rollout(walled, config, ref, gains, q0, dq0, f_ext)
        return metrics.contact_force_rms_error(r, gains.F_d)

    p = jnp.array([1.0, 1.0, 0.01])
    r0 = rollout.rollout(engine, config, ref, sc.gains, q0, dq0, f_ext)
    fn = np.asarray(r0.F_ext[:, 2])
    assert fn[0] == 0 and fn[-1] > 0, "the contact should start mid-way"
    grad = jax.jit(jax.grad(loss))(p)
    steps = np.array([1e-5, 1e-5, 1e-8])
    value = jax.jit(loss)
    for i, e in enumerate(np.eye(3)):
        np.testing.assert_allclose(grad[i], central_difference(value, (p,), (e,), eps=steps[i]), rtol=1e-4)
    assert np.all(np.abs(grad) > 0)


def test_per_setting_payloads_and_walls_on_the_fast_path_match_c_mujoco(arm, x64):
    """One sweep of two settings differing in payload mass and table height and stiffness (program
    inputs, on the fast path): each setting's every step is C MuJoCo's mj_step on the model built
    with that payload and wall (the payload changes the contact's regulariser too)."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    hold = jaximp.hold((np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0])), 0.15, 1e-3)
    masses = [0.5, 3.0]
    walls = [sc.wall, jaximp.Wall(point=np.subtract(sc.wall.point, (0, 0, 0.002)), normal=sc.wall.normal, solref=(0.02, 0.8))]
    gains = jaximp.Gains(K=np.tile(sc.gains.K, (2, 1)), B=np.tile(sc.gains.B, (2, 1)), F_d=np.tile(sc.gains.F_d, (2, 1)))
    res = jaximp.sweep(arm, hold, gains, q0=start_pose(arm, sc), payload=masses, scene=walls,
                       in_axes=("payload", "scene"), keep="trajectories", stride=1)
    for i, (mass, wall) in enumerate(zip(masses, walls)):
        r = jax.tree_util.tree_map(lambda a: np.asarray(a)[i], res.trajectories)
        err, touching = replay_in_c_mujoco(jaximp.with_payload(arm, mass), wall, r)
        assert touching > 20
        assert err["force"] < 1e-6 and err["q"] < 1e-9 and err["site"] < 1e-9, (mass, err)


def test_payload_mass_and_centre_are_program_inputs(arm, x64):
    """A payload's mass and centre set in the program (the first step towards identifying them
    from a run): pressing on the table with them is every step C MuJoCo's run of the model built
    with them, and the gradient of a trajectory misfit with respect to them is central
    differences'."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    hold = jaximp.hold((np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0])), 0.1, 1e-3)
    template = jaximp.arm.payload_template(arm)
    config = make_config(scene_=sc.wall, actuator=jaximp.Actuator(saturation="smooth"))
    ref, q0, dq0, f_ext, dt = prepare_inputs(template, hold, start_pose(arm, sc), None, None, None)
    engine = engines.make_engine(template, dt, sc.wall)
    gains = jaximp.Gains(K=sc.gains.K, B=sc.gains.B, F_d=sc.gains.F_d)

    def run(p):
        return rollout.rollout(engine.with_payload(p[0], p[1:]), config, ref, gains, q0, dq0, f_ext)

    p = jnp.array([1.5, 0.02, -0.01, 0.05])
    r = run(p).numpy()
    err, touching = replay_in_c_mujoco(jaximp.with_payload(arm, 1.5, (0.02, -0.01, 0.05)), sc.wall, r)
    assert touching > 50 and err["force"] < 1e-6 and err["q"] < 1e-9, err

    measured = run(jnp.array([2.0, 0.0, 0.0, 0.03])).q
    misfit = lambda p: jnp.sum((run(p).q - measured) ** 2)  # noqa: E731
    grad = jax.jit(jax.grad(misfit))(p)
    value = jax.jit(misfit)
    for i, e in enumerate(np.eye(4)):
        np.testing.assert_allclose(grad[i], central_difference(value, (p,), (e,), eps=1e-4), rtol=1e-4)


def test_link_masses_are_program_inputs(arm, x64):
    """Link masses set in the program (inertias scaled with them) give, pressing on the table,
    every step of C MuJoCo's run of the model compiled with those masses; unknown names are refused."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    hold = jaximp.hold((np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0])), 0.1, 1e-3)
    config = make_config(scene_=sc.wall)
    ref, q0, dq0, f_ext, dt = prepare_inputs(arm, hold, start_pose(arm, sc), None, None, None)
    masses = {"link3": 6.0, "link6": 0.3}
    engine = engines.make_engine(arm, dt, sc.wall).with_body_masses({k: jnp.asarray(v) for k, v in masses.items()})
    r = rollout.rollout(engine, config, ref, jaximp.Gains(K=sc.gains.K, B=sc.gains.B, F_d=sc.gains.F_d), q0, dq0, f_ext).numpy()
    spec = arm.spec.copy()
    for body in spec.bodies:
        if body.name in masses:
            scale = masses[body.name] / body.mass
            body.mass, body.inertia = masses[body.name], np.asarray(body.inertia) * scale
    heavier = dataclasses.replace(arm, mj_model=spec.compile(), spec=spec, _mjx_cache={})
    err, touching = replay_in_c_mujoco(heavier, sc.wall, r)
    assert touching > 50 and err["force"] < 1e-6 and err["q"] < 1e-9, err
    with pytest.raises(JaximpError, match="no body 'link9'"):
        engines.make_engine(arm, dt, sc.wall).with_body_masses({"link9": 1.0})


@pytest.mark.parametrize("friction, normal", [(0.6, (0.0, 0.0, 1.0)), (1.5, (0.0, 0.3, 1.0))])
def test_friction_pyramid_matches_c_mujoco(arm, x64, friction, normal):
    """Sliding along a level and a tilted table with friction (condim 3, MuJoCo's pyramidal cone):
    every step's contact wrench (tangential force and its moment about the site included) and
    state as mj_step makes them."""
    sc = scenario.wall(arm, duration=0.5, settle=0.2)
    wall = jaximp.Wall(point=sc.wall.point, normal=normal, friction=friction)
    r = jaximp.simulate(arm, sc.reference, sc.gains, q0=start_pose(arm, sc), scene=wall).numpy()
    err, touching = replay_in_c_mujoco(arm, wall, r)
    assert touching > 100 and np.abs(r.F_ext[:, :2]).max() > 1.0  # in contact, with friction felt
    assert err["force"] < 1e-6 and err["q"] < 1e-9 and err["site"] < 1e-9, err


def test_walls_choose_their_engine(arm):
    """Walls run on the fast path, with friction too; an elliptic friction cone needs MJX, and
    asking for the chain then says so."""
    rough = jaximp.Wall(friction=0.5)
    for wall in (jaximp.Wall(), rough):
        assert type(engines.make_engine(arm, 1e-3, wall)).__name__ == "ChainEngine"
    spec = arm.spec.copy()
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    elliptic = dataclasses.replace(arm, mj_model=spec.compile(), spec=spec, _mjx_cache={})
    assert type(engines.make_engine(elliptic, 1e-3, rough)).__name__ == "MjxEngine"
    assert type(engines.make_engine(elliptic, 1e-3, jaximp.Wall())).__name__ == "ChainEngine"
    with pytest.raises(JaximpError, match="pyramidal"):
        engines.make_engine(elliptic, 1e-3, rough, "chain")


def test_model_inputs_need_their_model_parts(arm):
    """Setting a wall on an engine built without one, or a payload on an arm without the payload
    body, says what to build instead."""
    free = engines.make_engine(arm, 1e-3, None)
    with pytest.raises(JaximpError, match="per-setting walls need a scene"):
        free.with_plane(jnp.zeros(3), jnp.array([0.02, 1.0]))
    with pytest.raises(JaximpError, match="no payload body; build it with jaximp.arm.payload_template"):
        free.with_payload(1.0)


@pytest.mark.parametrize("solimp", [(0.0, 0.95, 0.001, 0.5, 2), (0.9, 1.0, 0.001, 0.5, 2), (0.9, 0.95, 0.001, 1.5, 2),
                                    (0.9, 0.95, 0.001, 0.5, 0.5), (0.9, 0.95, 0.001)])
def test_wall_rejects_bad_solimp(solimp):
    with pytest.raises(JaximpError, match="solimp"):
        jaximp.Wall(solimp=solimp)


@pytest.mark.parametrize("engine", ["chain", "mjx"])
def test_substeps_hold_the_torque_over_finer_physics_steps(arm, x64, engine):
    """substeps=4: every control period equals 4 C MuJoCo mj_step calls at dt / 4 under the period's
    torque (chain: pressing on the wall; MJX: free space), and results are sampled per period."""
    sc = scenario.wall(arm, duration=0.1, settle=0.05)
    wall = sc.wall if engine == "chain" else None
    r = jaximp.simulate(arm, sc.reference, sc.gains, q0=start_pose(arm, sc), scene=wall, engine=engine, substeps=4).numpy()
    assert len(r.time) == len(sc.reference)
    carm = arm if wall is None else scene.contact_arm(arm, wall)
    m = engines.sim_model(carm, 1e-3 / 4, has_contact=wall is not None)
    m.opt.iterations, m.opt.ls_iterations, m.opt.tolerance = 100, 50, 1e-14
    d = mujoco.MjData(m)
    for k in range(len(r.time) - 1):
        d.qpos[:], d.qvel[:] = r.q[k], r.dq[k]
        d.ctrl[:] = carm.dof_to_ctrl() @ r.tau[k]
        for _ in range(4):
            mujoco.mj_step(m, d)
        np.testing.assert_allclose(d.qpos, r.q[k + 1], atol=1e-9)
        np.testing.assert_allclose(d.qvel, r.dq[k + 1], atol=1e-9)
    if wall is not None:
        assert np.max(r.F_ext[:, 2]) > 5


def test_substeps_must_be_a_positive_integer(arm):
    sc = scenario.wall(arm, duration=0.01, settle=0.0)
    for bad in (0, 2.5, True):
        with pytest.raises(JaximpError, match="substeps must be a positive integer"):
            jaximp.simulate(arm, sc.reference, sc.gains, q0=start_pose(arm, sc), substeps=bad)


def test_hybrid_law_holds_the_force_on_a_surface_that_is_not_where_the_path_says(arm):
    """The wall scene with the table 1 cm lower than the reference expects: impedance presses
    with F_d plus K times the 1 cm (10 % off at K = 100 N/m), the hybrid law's force integral
    removes that; F_z over the last 0.5 s within 5 % of the 10 N asked for. The same with the
    force axis in the tool's frame (its y axis points into the table) and Khatib's form on the
    motion axes, which also tracks the path along the table more closely."""
    sc = scenario.wall(arm, duration=1.0, settle=1.5)
    lower = dataclasses.replace(sc.wall, point=(sc.wall.point[0], sc.wall.point[1], sc.wall.point[2] - 0.01))
    q0 = start_pose(arm, sc)
    configs = {"jt": None, "hybrid": None,
               "tool": jaximp.LawConfig(law="hybrid", force_axes=(False, True) + (False,) * 4, force_frame="tool",
                                       motion_law="full")}
    force, along = {}, {}
    for name, config in configs.items():
        r = jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, scene=lower, law=name if name == "jt" else "hybrid",
                            law_config=config)
        assert not bool(r.diverged)
        force[name] = np.asarray(r.F_ext)[-500:, 2]
        along[name] = np.sqrt(np.mean((np.asarray(r.x) - np.asarray(r.x_d))[:, :2] ** 2))
    np.testing.assert_allclose(force["hybrid"], 10.0, rtol=0.05)
    np.testing.assert_allclose(force["tool"], 10.0, rtol=0.05)
    assert abs(force["jt"].mean() - 10.0) > 0.5, force["jt"].mean()
    assert along["tool"] < along["hybrid"] / 2, along


def test_admittance_law_presses_with_F_d_and_tracks_free_space_stiffly(arm):
    """The classic contrast: admittance follows its reference stiffly (free space: micrometres,
    where the J^T impedance law lags by millimetres) and makes a harder contact than
    operational-space impedance (a higher force peak as it lands), then settles at F_d."""
    sc = scenario.wall(arm, duration=1.0, settle=1.5)
    q0 = start_pose(arm, sc)
    runs = {law: jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, scene=sc.wall, law=law) for law in ("full", "admittance")}
    force = {law: np.asarray(r.F_ext)[:, 2] for law, r in runs.items()}
    np.testing.assert_allclose(force["admittance"][-500:], 10.0, rtol=0.05)
    assert force["admittance"].max() > 1.5 * force["full"].max(), (force["admittance"].max(), force["full"].max())
    free = scenario.default(arm, duration=1.0)
    errors = {law: float(metrics.rms_position_error(jaximp.simulate(arm, free.reference, free.gains, law=law)))
              for law in ("jt", "admittance")}
    assert errors["admittance"] < 1e-4 < errors["jt"], errors


@pytest.mark.parametrize("law", ["hybrid", "admittance"])
def test_force_laws_sweep_over_their_set_points(arm, law):
    """A batch of force set points through sweep: each row is the run simulate gives alone, and
    pressing harder gives a larger normal force."""
    sc = scenario.wall(arm, duration=0.2, settle=0.3)
    q0 = start_pose(arm, sc)
    F_d = np.zeros((3, 6))
    F_d[:, 2] = [-5.0, -10.0, -15.0]
    gains = jaximp.Gains(K=np.tile(sc.gains.K, (3, 1)), B=np.tile(sc.gains.B, (3, 1)), F_d=F_d)
    res = jaximp.sweep(arm, sc.reference, gains, q0=q0, scene=sc.wall, law=law, keep="trajectories", stride=1)
    forces = np.asarray(res.trajectories.F_ext)[:, -100:, 2].mean(axis=1)
    assert forces[0] < forces[1] < forces[2], forces
    alone = jaximp.simulate(arm, sc.reference, jaximp.Gains(K=sc.gains.K, B=sc.gains.B, F_d=F_d[2]), q0=q0, scene=sc.wall, law=law)
    np.testing.assert_allclose(np.asarray(res.trajectories.F_ext)[2], np.asarray(alone.F_ext), atol=0.05)


def test_force_gains_in_gains_sweep_and_match_the_config_s(arm, tmp_path):
    """The hybrid law's force gains given per setting in Gains, through one compiled sweep: the
    row with LawConfig's default gains is the run those give; an integral gain on an axis that is
    not force-controlled (x) changes nothing, so that row is the row without one, and the
    integral on z changes the force. The table saves and loads them."""
    sc = scenario.wall(arm, duration=0.2, settle=0.3)
    lower = dataclasses.replace(sc.wall, point=(sc.wall.point[0], sc.wall.point[1], sc.wall.point[2] - 0.01))
    q0 = start_pose(arm, sc)
    ki = np.array([[20.0] * 6, [20.0] + [0.0] * 5, [0.0] * 6])
    gains = jaximp.Gains(K=np.tile(sc.gains.K, (3, 1)), B=np.tile(sc.gains.B, (3, 1)), F_d=np.tile(sc.gains.F_d, (3, 1)),
                         force_kp=0.5, force_ki=ki)
    res = jaximp.sweep(arm, sc.reference, gains, q0=q0, scene=lower, law="hybrid", keep="trajectories", stride=1)
    F = np.asarray(res.trajectories.F_ext)
    config = jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, scene=lower, law="hybrid")
    # float32: the batched program and the single one round differently through contact (up to
    # 0.1 % here); a row without the z integral is hundreds of N away
    np.testing.assert_allclose(F[0], np.asarray(config.F_ext), rtol=5e-3, atol=1e-3)
    np.testing.assert_array_equal(F[1], F[2])
    assert np.max(np.abs(F[0, :, 2] - F[2, :, 2])) > 1.0
    back = jaximp.load_sweep(res.save(tmp_path / "sweep.npz"))
    np.testing.assert_array_equal(back.gains.force_ki, ki)
    assert back.gains.force_kp is not None and "force_ki0" in res.columns()


def _hold_on_lowered_table(arm, seconds):
    """The wall scene with the table 1 mm below the held start pose, pressing down: the contact
    starts mid-way. ``(scenario, wall, reference, q0)``."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    wall = jaximp.Wall(point=np.subtract(sc.wall.point, (0, 0, 0.001)), normal=sc.wall.normal)
    hold = jaximp.hold((np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0])), seconds, 1e-3)
    return sc, wall, hold, start_pose(arm, sc)


def test_contact_gains_switch_on_the_measured_contact_force(arm):
    """ContactGains run as their free gains until the measured force reaches the blend band, and
    differently from then on; equal free and contact gains run as those gains."""
    sc, wall, hold, q0 = _hold_on_lowered_table(arm, 0.15)
    soft = jaximp.Gains(K=np.asarray(sc.gains.K) * 0.2, B=sc.gains.B, F_d=sc.gains.F_d)
    run = lambda g: jaximp.simulate(arm, hold, g, q0=q0, scene=wall)  # noqa: E731
    fixed = run(sc.gains)
    same = run(jaximp.ContactGains(free=sc.gains, contact=sc.gains))
    np.testing.assert_allclose(np.asarray(same.q), np.asarray(fixed.q), atol=1e-6)
    switched = run(jaximp.ContactGains(free=sc.gains, contact=soft, threshold=2.0, width=1.0))
    # The law reads the force one period late: step k + 1 is the first with other gains.
    force = np.linalg.norm(np.asarray(fixed.F_ext)[:, :3], axis=1)
    k = int(np.argmax(force > 1.0))
    assert 0 < k < len(force) - 10
    np.testing.assert_allclose(np.asarray(switched.q)[: k + 2], np.asarray(fixed.q)[: k + 2], atol=1e-6)
    assert np.abs(np.asarray(switched.q)[-1] - np.asarray(fixed.q)[-1]).max() > 1e-5


def test_contact_gains_gradient_matches_finite_differences(arm, x64):
    """d(normal-force error)/d(free K scale, contact K scale) against central differences."""
    sc, wall, hold, q0 = _hold_on_lowered_table(arm, 0.12)
    config = make_config(scene_=wall, actuator=jaximp.Actuator(saturation="smooth"))
    ref, q0, dq0, f_ext, dt = prepare_inputs(arm, hold, q0, None, None, None)
    engine = engines.make_engine(arm, dt, wall)

    def loss(p):
        scaled = lambda s: jaximp.Gains(K=sc.gains.K * s, B=sc.gains.B, F_d=sc.gains.F_d)  # noqa: E731
        gains = jaximp.ContactGains(free=scaled(p[0]), contact=scaled(p[1]), threshold=2.0, width=1.0)
        return metrics.contact_force_rms_error(rollout.rollout(engine, config, ref, gains, q0, dq0, f_ext), gains.F_d)

    p = jnp.array([1.0, 0.5])
    grad = jax.jit(jax.grad(loss))(p)
    value = jax.jit(loss)
    for i, e in enumerate(np.eye(2)):
        np.testing.assert_allclose(grad[i], central_difference(value, (p,), (e,), eps=1e-5), rtol=1e-4)
    assert np.all(np.abs(grad) > 0)


def test_tune_finds_contact_gains_and_refuses_bad_ones(arm):
    sc, wall, hold, q0 = _hold_on_lowered_table(arm, 0.1)
    task = scenario.Scenario(arm, hold, sc.gains, wall, q0=q0)
    switch = param.ContactSwitch(threshold=2.0, width=1.0)
    result = jaximp.tune(task, sc.gains, param=switch, steps=2, population=8,
                         objective=Objective(position=1.0, contact_force=1.0))
    assert isinstance(result.gains, jaximp.ContactGains) and result.K_history.shape == (2, 6)
    assert not np.allclose(result.gains.free.K, result.gains.contact.K)
    full = jaximp.Gains(K=np.diag(np.asarray(sc.gains.K, float)), B=np.diag(np.asarray(sc.gains.B, float)))
    with pytest.raises(JaximpError, match="same form"):
        jaximp.ContactGains(free=sc.gains, contact=full)
    with pytest.raises(JaximpError, match="width .* must be at most threshold"):
        jaximp.ContactGains(free=sc.gains, contact=sc.gains, threshold=1.0, width=2.0)
    pressing = dataclasses.replace(sc.gains, force_kp=np.full(6, 0.2), force_ki=np.full(6, 40.0))
    with pytest.raises(JaximpError, match="give force_kp for both free and contact gains, or for neither"):
        jaximp.ContactGains(free=sc.gains, contact=pressing)
    both = jaximp.ContactGains(free=dataclasses.replace(pressing, force_ki=np.full(6, 10.0)), contact=pressing)
    np.testing.assert_allclose(both.blend([0.0, 0.0, 9.0, 0.0, 0.0, 0.0]).force_ki, 40.0)
    with pytest.raises(JaximpError, match="threshold must be a positive force"):
        param.ContactSwitch(threshold=0.0)
    with pytest.raises(JaximpError, match="inner parameterisation gives constant gains"):
        param.ContactSwitch(inner=switch)
