"""Saturation, dead zone, delay and sensor noise blocks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
    ],
)
def test_actuator_bad_input(kwargs, message):
    with pytest.raises(JaximpError, match=message):
        Actuator(**kwargs)
