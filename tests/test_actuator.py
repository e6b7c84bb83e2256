"""Saturation, dead zone, delay and sensor noise blocks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximp
from jaximp import Actuator, JaximpError
from jaximp import actuator as act


def test_saturation_clip_and_smooth():
    limit = jnp.array([10.0, 5.0, jnp.inf])
    tau = jnp.array([25.0, -2.0, 1e6])
    np.testing.assert_allclose(act.saturate(tau, limit, "clip"), [10.0, -2.0, 1e6])
    smooth = act.saturate(tau, limit, "smooth")
    # Exact below 90 % of the limit, a tanh knee above: 25 N m against 10 -> 9 + tanh(16).
    np.testing.assert_allclose(smooth, [9 + np.tanh(16.0), -2.0, 1e6], rtol=1e-6)
    assert np.all(np.abs(np.asarray(act.saturate(jnp.array([9.5, 40.0]), limit[:2], "smooth"))) <= np.asarray(limit[:2]))
    np.testing.assert_allclose(act.saturate(jnp.array([9.5]), limit[:1], "smooth"), [9 + np.tanh(0.5)], rtol=1e-6)
    g = jax.grad(lambda t: act.saturate(t, limit, "smooth").sum())(jnp.array([11.0, -2.0, 1e6]))
    assert np.all(np.asarray(g) > 0)  # beyond the limit still a slope, unlike the hard clip
    np.testing.assert_allclose(act.saturate(tau, limit, None), tau)


def test_dead_zone():
    tau = jnp.array([-3.0, -0.5, 0.0, 0.4, 2.0])
    np.testing.assert_allclose(act.dead_zone(tau, 1.0), [-2.0, 0.0, 0.0, 0.0, 1.0])


def test_delay_shifts_by_n_periods():
    n = 3
    taus = jnp.arange(1.0, 11.0)[:, None] * jnp.ones((1, 2))

    def body(buf, tau):
        out, buf = act.delay_push(buf, tau)
        return buf, out

    _, out = jax.lax.scan(body, jnp.zeros((n, 2)), taus)
    np.testing.assert_allclose(out[:n], 0.0)
    np.testing.assert_allclose(out[n:], taus[:-n])


def test_chain_order_is_delay_then_dead_zone_then_saturation():
    a = Actuator(saturation="clip", dead_zone=1.0, delay=1)
    buf = jnp.zeros((1, 1))
    out, buf = act.apply(a, buf, jnp.array([30.0]), jnp.array([20.0]))
    np.testing.assert_allclose(out, [0.0])
    out, _ = act.apply(a, buf, jnp.array([0.0]), jnp.array([20.0]))
    np.testing.assert_allclose(out, [20.0])  # 30 - 1 clipped to 20


def test_sensor_noise_is_seeded():
    a = Actuator(noise_q=0.01, noise_dq=0.1, seed=3)
    key = jax.random.PRNGKey(a.seed)
    q, dq = jnp.zeros(6), jnp.zeros(6)
    n1 = act.sensor_noise(a, key, 5, q, dq)
    n2 = act.sensor_noise(a, key, 5, q, dq)
    n3 = act.sensor_noise(a, key, 6, q, dq)
    np.testing.assert_array_equal(n1[0], n2[0])
    assert not np.allclose(n1[0], n3[0])
    assert 0.001 < float(jnp.std(n1[1])) < 1.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(saturation="hard"), "unknown saturation 'hard'"),
        (dict(dead_zone=-1.0), "dead_zone must be >= 0"),
        (dict(delay=1.5), "delay must be a non-negative whole number"),
        (dict(noise_q=-0.1), "sensor noise must be >= 0"),
        (dict(quantization=-1e-4), "quantization must be an encoder resolution >= 0"),
        (dict(velocity_filter=0.0), "velocity_filter must be a cutoff frequency > 0 Hz"),
        (dict(motor_lag=-1e-3), "motor_lag must be a time constant >= 0 s"),
        (dict(coulomb=(1.0, -2.0)), "coulomb friction must be >= 0"),
        (dict(viscous=-1.0), "viscous friction must be >= 0"),
        (dict(coulomb_speed=0.0), "coulomb_speed must be > 0"),
    ],
)
def test_actuator_bad_input(kwargs, message):
    with pytest.raises(JaximpError, match=message):
        Actuator(**kwargs)


def test_encoder_rounds_with_a_straight_through_derivative():
    q = jnp.array([0.123456, -0.5])
    np.testing.assert_allclose(act.quantize(q, 1e-3), [0.123, -0.5], atol=1e-12)
    np.testing.assert_allclose(jax.grad(lambda q: jnp.sum(act.quantize(q, 1e-3) * jnp.array([2.0, 3.0])))(q), [2.0, 3.0])


def test_velocity_filter_estimates_a_constant_speed_and_lags_a_step():
    a = Actuator(velocity_filter=50.0)
    period, v = 1e-3, 0.7
    sensor = act.initial_sensor(a, jnp.zeros(1), jnp.zeros(1))
    estimates = []
    for k in range(1, 200):
        _, dq, sensor = act.measure(a, None, k, jnp.array([v * k * period]), jnp.zeros(1), sensor, period)
        estimates.append(float(dq[0]))
    # First-order low-pass of a step in the finite difference: 1 - exp(-2 pi f t).
    n = np.arange(1, 200)
    np.testing.assert_allclose(estimates, v * (1 - np.exp(-2 * np.pi * 50.0 * period * n)), rtol=1e-5)


def test_motor_lag_step_response_and_friction_opposing_motion():
    a = Actuator(motor_lag=2e-3)
    tau, out = jnp.zeros(1), []
    for _ in range(10):
        tau = act.motor(a, tau, jnp.array([5.0]), 1e-3)
        out.append(float(tau[0]))
    np.testing.assert_allclose(out, 5.0 * (1 - np.exp(-np.arange(1, 11) * 1e-3 / 2e-3)), rtol=1e-6)
    f = Actuator(coulomb=(2.0, 0.5), viscous=0.1, coulomb_speed=0.01)
    dq = jnp.array([0.5, -0.5])
    torque = act.friction(f, dq)
    np.testing.assert_allclose(torque, [2.0 * np.tanh(50) + 0.05, -0.5 * np.tanh(50) - 0.05], rtol=1e-6)
    assert float(act.friction(f, jnp.zeros(2))[0]) == 0.0  # smooth through zero, no stiction jump


def test_realistic_plant_reads_the_arms_published_friction(puma, planar):
    a = Actuator.realistic(puma)
    assert a.delay == 1 and a.velocity_filter == 50.0 and a.motor_lag == 5e-4 and a.saturation == "smooth"
    np.testing.assert_allclose(a.coulomb[:3], [25.984, 10.620, 6.3642])
    np.testing.assert_allclose(a.viscous[:3], [5.8018, 9.4969, 3.9804])
    assert Actuator.realistic(planar).coulomb == 0.0 and Actuator.realistic(planar, delay=2).delay == 2
    hash(a)  # static: part of the compiled program


def test_friction_dissipates_energy_and_per_joint_values_are_checked(planar):
    """With the law's torque only compensating gravity (zero gains), the arm coasts: its kinetic
    energy stays (to integration error) without friction and falls with it."""
    import mujoco

    from test_tune import Q0, planar_reference

    ref = planar_reference(planar, 0.3)
    gains = jaximp.Gains(K=np.full(6, 1e-9), B=np.full(6, 1e-9))
    m, d = planar.mj_model, mujoco.MjData(planar.mj_model)

    def energy(r):
        out = []
        for q, dq in zip(r.q[::50], r.dq[::50]):
            d.qpos[:], d.qvel[:] = q, dq
            mujoco.mj_forward(m, d)
            Mdq = np.zeros(m.nv)
            mujoco.mj_mulM(m, d, Mdq, dq)
            out.append(0.5 * dq @ Mdq)
        return np.array(out)

    run = lambda a: jaximp.simulate(planar, ref, gains, q0=Q0, dq0=np.array([1.0, -1.0]), actuator=a,  # noqa: E731
                                    law_config=jaximp.LawConfig(compensation="gravity")).numpy()
    free = energy(run(Actuator(saturation=None)))
    rubbing = energy(run(Actuator(saturation=None, coulomb=0.05, viscous=(0.02, 0.01))))
    np.testing.assert_allclose(free, free[0], rtol=0.02)
    assert np.all(np.diff(rubbing) < 0) and rubbing[-1] < 0.9 * free[-1]
    with pytest.raises(JaximpError, match="coulomb has 3 values for 2 joints"):
        run(Actuator(coulomb=(1.0, 1.0, 1.0)))


@pytest.mark.parametrize("engine, wall", [("chain", False), ("mjx", False), ("chain", True)])
def test_paired_observations_give_the_run_and_gradient_of_two_apart(planar, x64, engine, wall, monkeypatch):
    """With sensors, a step observes the true and the measured state as one vmapped pair (one
    trace of the engine's observation) or apart (jaximp.compile.paired_observations): the same
    run and the same gradient either way, float64, in free space and against a wall."""
    from test_tune import Q0, planar_reference

    from jaximp import compile as _compile
    from jaximp import rollout
    from jaximp.engines import make_engine
    from jaximp.simulate import make_config, prepare_inputs

    config = make_config(actuator=Actuator.realistic(planar, noise_q=1e-4, coulomb=0.05), engine=engine)
    reference = planar_reference(planar, 0.06)
    ref, q0, dq0, f_ext, dt = prepare_inputs(planar, reference, Q0, None, None, None)
    # With a wall halfway along the move, across it: the step's contact rows come from the pair.
    start, end = np.asarray(reference.position[0]), np.asarray(reference.position[-1])
    plane = jaximp.Wall(point=(start + end) / 2, normal=(start - end) / np.linalg.norm(start - end)) if wall else None
    eng = make_engine(planar, dt, plane, engine)
    gains = jaximp.Gains(K=jnp.array([300.0, 300, 300, 10, 10, 10]), B=jnp.array([20.0, 20, 20, 1, 1, 1]))
    observed = []
    observe = type(eng).observe
    monkeypatch.setattr(type(eng), "observe", lambda self, *a, **k: observed.append(1) or observe(self, *a, **k))

    def run(paired):
        def loss(K):
            r = rollout.rollout(eng, config, ref, jaximp.Gains(K=K, B=gains.B), q0, dq0, f_ext)
            return jnp.mean(jnp.sum(r.e ** 2, -1)), (r.tau, r.F_ext)

        observed.clear()
        with _compile.paired_observations(paired):
            fn = jax.jit(jax.value_and_grad(loss, has_aux=True))
            (value, (tau, force)), grad = fn(gains.K)
        return len(observed), value, tau, force, grad

    calls_paired, *paired = run(True)
    calls_apart, *apart = run(False)
    assert calls_paired * 2 == calls_apart
    for a, b in zip(paired, apart):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    assert np.all(np.isfinite(paired[3])) and np.any(paired[3] != 0)
    assert np.any(paired[2] != 0) == wall


def test_batched_programs_pair_observations_below_a_number_of_rows():
    from jaximp import compile as _compile
    from jaximp import devices

    seen = []
    fn = devices.shard_batch(lambda x, y: seen.append(_compile.observations_paired()) or x + y, 1, (0, None))
    rows = _compile.PAIRED_BELOW_ROWS
    for n in (1, rows - 1, rows):
        jax.eval_shape(fn, jnp.zeros((n, 2)), jnp.zeros(2))
    forced = devices.shard_batch(lambda x, y: seen.append(_compile.observations_paired()) or x + y, 1, (0, None), paired=False)
    jax.eval_shape(forced, jnp.zeros((1, 2)), jnp.zeros(2))
    assert seen == [True, True, False, False] and _compile.observations_paired()
