"""Variable impedance: gain schedules through the rollout, their stability condition, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximp
from jaximp import JaximpError, metrics, param
from jaximp.objectives import Objective
from jaximp.scenario import Scenario
from jaximp.schedule import GainSchedule, smooth_basis, stability_margins
from jaximp.tuning import tune
from finite_differences import central_difference
from test_tune import Q0, planar_reference

GAINS = jaximp.Gains(K=[300.0, 200, 250, 10, 20, 15], B=[20.0, 15, 25, 1, 2, 1.5])
MASS = (2.0, 2.0, 2.0, 0.05, 0.05, 0.05)
ALPHA = (4.0, 4.0, 4.0, 8.0, 8.0, 8.0)


def test_smooth_basis_passes_through_its_knots():
    basis = smooth_basis(31, 4)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(basis[[0, 10, 20, 30]], np.eye(4), atol=1e-12)
    assert smooth_basis(5, 1).shape == (5, 1)


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_every_parameter_value_gives_a_stable_schedule(precision, request):
    """Kronander-Billard's two conditions hold at every period for parameters drawn wide
    (standard deviation 5, and +-40 at the extremes): strictly in float64; in float32 to the
    rounding of ``w = K + alpha B`` over one period (where the share of damping nears its edge,
    the rise the condition allows per period is itself near float32's resolution)."""
    if precision == "float64":
        request.getfixturevalue("x64")
    vi = param.VariableImpedance(periods=400, mass=MASS, alpha=ALPHA, knots=8)
    template = vi.init(GAINS)
    rng = np.random.default_rng(0)
    draws = [jax.tree_util.tree_map(lambda a: rng.normal(size=a.shape) * 5, template) for _ in range(20)]
    draws += [jax.tree_util.tree_map(lambda a: np.full(a.shape, v), template) for v in (-40.0, 40.0)]
    rising = jax.tree_util.tree_map(np.zeros_like, template)
    rising["rate"] = np.full(template["rate"].shape, -40.0)  # every axis rises as fast as allowed
    draws.append(rising)
    # Jitted, as tune and simulate run it: the schedule stays in the working precision.
    schedule_of = jax.jit(lambda theta: vi.gains(jax.tree_util.tree_map(lambda a: jnp.asarray(a, precision), theta), jnp.zeros(6)))
    for theta in draws:
        schedule = schedule_of(theta)
        damping, rate = stability_margins(schedule, MASS, ALPHA, vi.dt)
        assert np.asarray(schedule.K).dtype == precision
        w = np.asarray(schedule.K) + np.asarray(ALPHA) * np.asarray(schedule.B)
        rounding = 0.0 if precision == "float64" else 64 * np.finfo(np.float32).eps * w[1:] / vi.dt
        assert float(jnp.min(damping)) > 0 and np.all(np.asarray(rate) > -rounding)
        K = np.asarray(schedule.K)
        assert np.all(np.isfinite(K)) and K.min() > 0 and K.max() <= vi.K_min + vi.K_max
    # The fastest rise uses most of what condition 2 allows: with a negligible K_min (which the
    # rise leaves out), its margin is near 1 % of 2 alpha k.
    tight = param.VariableImpedance(periods=400, mass=MASS, alpha=ALPHA, knots=8, K_min=1e-6)
    schedule = jax.jit(lambda theta: tight.gains(jax.tree_util.tree_map(lambda a: jnp.asarray(a, precision), theta), jnp.zeros(6)))(rising)
    _, rate = stability_margins(schedule, MASS, ALPHA, vi.dt)
    allowed = 2 * np.asarray(ALPHA) * np.minimum(np.asarray(schedule.K)[1:], np.asarray(schedule.K)[:-1])
    assert np.median(np.asarray(rate) / allowed) < 0.05
    assert np.asarray(schedule.K)[-1, 0] > 3 * np.asarray(schedule.K)[0, 0]


def test_a_constant_schedule_runs_as_its_gains(planar):
    ref = planar_reference(planar, 0.1)
    vi = param.VariableImpedance(periods=len(ref), mass=MASS, alpha=ALPHA, knots=4)
    schedule = vi.gains(vi.init(GAINS), GAINS.F_d)
    np.testing.assert_allclose(np.asarray(schedule.K), np.tile(GAINS.K, (len(ref), 1)), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(schedule.B), np.tile(GAINS.B, (len(ref), 1)), rtol=1e-5)
    fixed = jaximp.simulate(planar, ref, GAINS, q0=Q0)
    varying = jaximp.simulate(planar, ref, schedule, q0=Q0)
    np.testing.assert_allclose(np.asarray(varying.q), np.asarray(fixed.q), atol=1e-6)
    # A schedule that stiffens halfway tracks differently from then on, and only then.
    K = np.tile(GAINS.K, (len(ref), 1))
    K[len(ref) // 2:] *= 4
    stiffer = jaximp.simulate(planar, ref, GainSchedule(K=K, B=np.tile(GAINS.B, (len(ref), 1))), q0=Q0)
    half = len(ref) // 2
    np.testing.assert_allclose(np.asarray(stiffer.q)[: half + 1], np.asarray(fixed.q)[: half + 1], atol=1e-6)
    assert np.abs(np.asarray(stiffer.q)[-1] - np.asarray(fixed.q)[-1]).max() > 1e-5


def test_schedule_gradient_matches_finite_differences(planar, x64):
    ref = planar_reference(planar, 0.05)
    vi = param.VariableImpedance(periods=len(ref), mass=MASS, alpha=ALPHA, knots=3)
    smooth = jaximp.Actuator(saturation="smooth")

    def loss(flat):
        theta = unravel(flat)
        r = jaximp.simulate(planar, ref, vi.gains(theta, jnp.zeros(6)), q0=Q0, actuator=smooth)
        return metrics.rms_position_error(r) + 1e-3 * metrics.rms_torque(r)

    rng = np.random.default_rng(3)
    theta0 = jax.tree_util.tree_map(lambda a: jnp.asarray(a + 0.3 * rng.normal(size=a.shape)), vi.init(GAINS))
    flat, unravel = jax.flatten_util.ravel_pytree(theta0)
    grad = jaximp.jit(jax.grad(loss))(flat)
    v = rng.normal(size=flat.shape)
    fd = central_difference(jaximp.jit(loss), (flat,), (v,))
    ad = float(jnp.dot(grad, v))
    assert np.isfinite(ad) and abs(ad) > 0
    assert abs(fd - ad) <= 1e-4 * abs(ad), (fd, ad)


@pytest.mark.parametrize("method", ["cmaes", "gradient"])
def test_tune_improves_a_schedule(planar, method):
    ref = planar_reference(planar, 0.2)
    sc = Scenario(planar, ref, GAINS, q0=Q0)
    vi = param.VariableImpedance(periods=len(ref), mass=MASS, alpha=ALPHA, knots=4)
    options = {"population": 8} if method == "cmaes" else {"starts": 2, "scale_grid": False}
    result = tune(sc, GAINS, method=method, param=vi, steps=4, objective=Objective(position=1.0), seed=1, **options)
    assert isinstance(result.gains, GainSchedule) and result.K_history.shape == (4, 6)
    assert result.loss_history.min() < result.loss_history_all[0, 0]
    damping, rate = stability_margins(result.gains, MASS, ALPHA, vi.dt)
    assert float(jnp.min(damping)) > 0 and float(jnp.min(rate)) > 0


def test_schedule_bad_input(planar):
    with pytest.raises(JaximpError, match=r"GainSchedule K must be \(T, 6\)"):
        GainSchedule(K=np.ones(6), B=np.ones(6))
    with pytest.raises(JaximpError, match="GainSchedule B must be finite and positive"):
        GainSchedule(K=np.ones((3, 6)), B=-np.ones((3, 6)))
    with pytest.raises(JaximpError, match="same number of periods"):
        GainSchedule(K=np.ones((3, 6)), B=np.ones((4, 6)))
    with pytest.raises(JaximpError, match="mass must be 6 positive values"):
        param.VariableImpedance(periods=10, mass=[1, 1, 1, 1, 1, 0], alpha=1.0)
    with pytest.raises(JaximpError, match="knots between 1 and periods"):
        param.VariableImpedance(periods=10, mass=1.0, alpha=1.0, knots=11)
    with pytest.raises(JaximpError, match=r"B > alpha \* mass on every axis"):
        param.VariableImpedance(periods=20, mass=MASS, alpha=100.0).init(GAINS)
    ref = planar_reference(planar, 0.05)
    short = GainSchedule(K=np.full((10, 6), 100.0), B=np.full((10, 6), 10.0))
    with pytest.raises(JaximpError, match=f"10 periods for a reference of {len(ref)} samples"):
        jaximp.simulate(planar, ref, short, q0=Q0)
    with pytest.raises(JaximpError, match="gain schedules run through simulate or tune"):
        jaximp.sweep(planar, ref, short, q0=Q0)
