"""Gradients through the rollout against finite differences (float64), parameterisations, and tune."""

import json
import os
import re
import subprocess
import sys
import textwrap
import threading
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import jaximp
from jaximp import JaximpError, metrics, objectives, param
from jaximp.objectives import Objective
from jaximp.scenario import Scenario
from jaximp.tuning import tune
from compilations import compilations
from finite_differences import central_difference

Q0 = np.array([0.6, -1.0])


def planar_reference(planar, duration=0.05):
    """A move in the arm's plane, from the pose at Q0 to the pose at Q0 + 0.2 (consistent orientation)."""
    m = planar.mj_model
    import mujoco

    d = mujoco.MjData(m)
    poses = []
    for q in (Q0, Q0 + 0.2):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        poses.append((d.site_xpos[planar.ee_site_id].copy(), d.site_xmat[planar.ee_site_id].reshape(3, 3).copy()))
    return jaximp.quintic(poses[0], poses[1], duration, 1e-3)


def wall_across(ref, distance, **wall):
    """A wall across a reference's direction of motion, ``distance`` m beyond its start, facing it."""
    x0 = ref.position[0]
    direction = (ref.position[-1] - x0) / np.linalg.norm(ref.position[-1] - x0)
    return jaximp.Wall(point=tuple(x0 + distance * direction), normal=tuple(-direction), **wall)


def fd_check(loss, K, B, rel=1e-4):
    """Directional derivative of loss(K, B) by central differences against jax.grad."""
    grad = jaximp.jit(jax.grad(loss, argnums=(0, 1)))(K, B)
    rng = np.random.default_rng(0)
    vK, vB = rng.normal(size=6) * np.asarray(K), rng.normal(size=6) * np.asarray(B)
    fd = central_difference(jaximp.jit(loss), (K, B), (vK, vB))
    ad = float(np.dot(grad[0], vK) + np.dot(grad[1], vB))
    assert np.isfinite(ad) and abs(ad) > 0
    assert abs(fd - ad) <= rel * abs(ad), (fd, ad)


@pytest.mark.parametrize("case", ["jt", "full", "wall", "hybrid", "hybrid_tool_full", "admittance"])
def test_gradient_matches_finite_differences(planar, x64, case):
    ref = planar_reference(planar)
    wall = None
    if case != "jt" and case != "full":
        wall = wall_across(ref, 0.01, solref=(0.02, 1.0))  # just beyond the start
    law = {"wall": "jt", "hybrid_tool_full": "hybrid"}.get(case, case)
    # The hybrid law in the tool's frame, with Khatib's operational-space motion law.
    config = jaximp.LawConfig(law=law, force_frame="tool", motion_law="full") if case == "hybrid_tool_full" else None
    smooth = jaximp.Actuator(saturation="smooth")
    F_d = jnp.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0]) if law in ("hybrid", "admittance") else jnp.zeros(6)

    def loss(K, B):
        r = jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=B, F_d=F_d), q0=Q0, law=law, scene=wall, actuator=smooth,
                            law_config=config)
        return metrics.rms_position_error(r) + 1e-3 * metrics.rms_torque(r)

    fd_check(loss, jnp.array([300.0, 200, 250, 10, 20, 15]), jnp.array([20.0, 15, 25, 1, 2, 1.5]))


def test_gradient_with_respect_to_force_gains_matches_finite_differences(planar, x64):
    """The hybrid law's force gains given in Gains are differentiable inputs (the wall of the
    test above, pressing with 2 N)."""
    ref = planar_reference(planar, 0.1)
    wall = wall_across(ref, 0.01, solref=(0.02, 1.0))
    F_d = jnp.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0])
    K, B = jnp.array([300.0, 200, 250, 10, 20, 15]), jnp.array([20.0, 15, 25, 1, 2, 1.5])

    def loss(kp, ki):
        gains = jaximp.Gains(K=K, B=B, F_d=F_d, force_kp=kp, force_ki=ki)
        r = jaximp.simulate(planar, ref, gains, q0=Q0, law="hybrid", scene=wall, actuator=jaximp.Actuator(saturation="smooth"))
        return metrics.contact_force_rms_error(r, F_d) + metrics.rms_position_error(r)

    fd_check(loss, jnp.full(6, 0.5), jnp.full(6, 20.0))


def test_gradient_with_respect_to_the_virtual_mass_matches_finite_differences(planar, x64):
    """The admittance law's M_d given in Gains is a differentiable input, and runs as the same
    inertia given in LawConfig does."""
    ref = planar_reference(planar, 0.1)
    f_ext = np.tile([5.0, 0.0, 3.0, 0.0, 0.0, 0.0], (len(ref), 1))
    K, B = jnp.array([300.0, 200, 250, 10, 20, 15]), jnp.array([20.0, 15, 25, 1, 2, 1.5])

    def run(M_d, config=None):
        return jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=B, M_d=M_d), q0=Q0, law="admittance", f_ext=f_ext,
                               law_config=config)

    config = jaximp.LawConfig(law="admittance", admittance_mass=(2.0, 0.5))
    np.testing.assert_allclose(run(jnp.array([2.0] * 3 + [0.5] * 3)).q, run(None, config).q, atol=1e-12)

    def loss(m_trans, m_rot):
        r = run(jnp.concatenate([m_trans[:3], m_rot[3:]]))
        return metrics.rms_position_error(r) + 1e-3 * metrics.rms_torque(r)

    fd_check(loss, jnp.full(6, 2.0), jnp.full(6, 0.5))


def test_gradient_through_kept_servos_matches_finite_differences(x64):
    """The admittance law driving an arm's own position servos (differential IK, servo model)."""
    arm = jaximp.load_arm(Path(__file__).parent / "data" / "ur_like.xml", ee_body="wrist_3_link", actuators="keep")
    sc = jaximp.scenario.default(arm, duration=0.05)
    F_d = jnp.array([1.0, 0.0, -2.0, 0.0, 0.0, 0.0])
    # A push and a light virtual mass, so the gains move the arm well above the differences' rounding.
    f_ext = np.tile([0.0, 30.0, 10.0, 0.0, 0.0, 0.0], (len(sc.reference), 1))
    config = jaximp.LawConfig(law="admittance", admittance_mass=(1.0, 0.1))

    def loss(K, B):
        r = jaximp.simulate(arm, sc.reference, jaximp.Gains(K=K, B=B, F_d=F_d), q0=sc.q0, law="admittance", f_ext=f_ext,
                            law_config=config)
        return metrics.rms_position_error(r) + 1e-3 * metrics.rms_torque(r)

    fd_check(loss, jnp.array([300.0, 200, 250, 10, 20, 15]), jnp.array([20.0, 15, 25, 1, 2, 1.5]))


def test_gradient_is_finite_when_the_run_diverges(planar):
    ref = planar_reference(planar, 0.1)
    objective = Objective(position=1.0)

    def loss(K, B):
        r = jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=B), q0=Q0, actuator=jaximp.Actuator(saturation=None))
        return objective(r, jnp.zeros(6)), r.diverged

    K, B = jnp.full(6, 1e8), jnp.full(6, 1e-4)
    (value, diverged), grads = jaximp.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))(K, B)
    assert bool(diverged) and np.isfinite(float(value)) and float(value) >= objective.divergence
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)


def test_parameterisations_respect_bounds_and_round_trip():
    p = param.Diagonal(K_bounds=(10.0, 1e4), B_bounds=(0.1, 100.0))
    g = jaximp.Gains(K=[100, 200, 300, 10.5, 20, 30], B=[10, 10, 10, 1, 1, 1])
    theta = p.init(g)
    back = p.gains(theta, g.F_d)
    np.testing.assert_allclose(back.K, g.K, rtol=1e-5)
    extreme = p.gains({"K": np.array([-1e3, 1e3, 0, 50, -50, 0.0]), "B": np.full(6, 1e3)}, g.F_d)
    K = np.asarray(extreme.K)
    assert np.all(K >= 10.0) and np.all(K <= 1e4) and np.all(np.asarray(extreme.B) <= 100.0)

    z = param.DampingRatio(mass=[2.0, 2.0, 2.0, 0.1, 0.1, 0.1])
    zg = z.gains(z.init(g), g.F_d)
    np.testing.assert_allclose(zg.B, g.B, rtol=1e-5)
    zeta = np.asarray(z.gains({"K": np.zeros(6), "zeta": np.full(6, 100.0)}, g.F_d).B) / (
        2 * np.sqrt(np.asarray(z.gains({"K": np.zeros(6), "zeta": np.zeros(6)}, g.F_d).K) * np.array(z.mass))
    )
    assert np.all(zeta <= 5.0 * (1 + 1e-6))

    c = param.Cholesky(K_min=1.0, B_min=0.1)
    A = np.random.default_rng(1).normal(size=(6, 6))
    full = jaximp.Gains(K=A @ A.T + 50 * np.eye(6), B=np.eye(6) * 5)
    cg = c.gains(c.init(full), full.F_d)
    np.testing.assert_allclose(cg.K, full.K, rtol=1e-6, atol=1e-6)
    rand = c.gains(jax.tree_util.tree_map(lambda a: np.random.default_rng(2).normal(size=a.shape) * 3, c.init(full)), full.F_d)
    assert np.linalg.eigvalsh(np.asarray(rand.K)).min() >= 1.0 - 1e-6
    # Its values are relative: a 100x stiffer K shifts the log-scales by log(10), not the couplings.
    tiny = param.Cholesky(K_min=1e-9, B_min=1e-9)
    soft, stiff = tiny.init(full)["K"], tiny.init(jaximp.Gains(K=100 * full.K, B=full.B))["K"]
    np.testing.assert_allclose(stiff["lower"], soft["lower"], atol=1e-9)
    np.testing.assert_allclose(stiff["log_diag"], soft["log_diag"] + np.log(10.0), atol=1e-9)

    with pytest.raises(JaximpError, match="K_bounds must be \\(low, high\\)"):
        param.Diagonal(K_bounds=(10.0, 1.0))

    f = param.ForceGains(axes=(False, True, True, False, False, False), kp_bounds=(0.1, 5.0), ki_bounds=(1.0, 100.0))
    start = jaximp.Gains(K=g.K, B=g.B, force_kp=[9.0, 0.3, 2.0, 9.0, 9.0, 9.0], force_ki=[0.0, 50.0, 5.0, 0.0, 0.0, 0.0])
    back = f.gains(f.init(start), start.F_d)
    np.testing.assert_allclose(back.force_kp, [0.0, 0.3, 2.0, 0.0, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(back.force_ki, [0.0, 50.0, 5.0, 0.0, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(back.K, g.K, rtol=1e-6)
    wild = f.gains(jax.tree_util.tree_map(lambda a: a + 100.0, f.init(start)), start.F_d)
    assert float(jnp.max(wild.force_kp)) <= 5.0 and float(jnp.max(wild.force_ki)) <= 100.0
    with pytest.raises(JaximpError, match="at least one force axis"):
        param.ForceGains(axes=(False,) * 6)
    v = param.VirtualMass(mass_bounds=(0.5, 50.0), inertia_bounds=(0.05, 5.0))
    masses = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    np.testing.assert_allclose(v.gains(v.init(jaximp.Gains(K=g.K, B=g.B, M_d=masses)), g.F_d).M_d, masses, rtol=1e-6)
    wild = v.gains(jax.tree_util.tree_map(lambda a: a - 100.0, v.init(g)), g.F_d).M_d
    np.testing.assert_allclose(wild, [0.5] * 3 + [0.05] * 3, rtol=1e-6)
    with pytest.raises(JaximpError, match="inner parameterisation must give constant gains"):
        param.VirtualMass(inner=param.ContactSwitch())


def test_tune_reduces_loss_with_multistart_and_early_stop(planar):
    ref = planar_reference(planar, 0.3)
    sc = Scenario(planar, ref, jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    starts = jaximp.Gains(K=np.array([[50.0] * 6, [20.0] * 6]), B=np.array([[5.0] * 6, [2.0] * 6]))
    result = tune([sc, sc], starts, method="gradient", steps=15, patience=50)
    assert result.steps == 15 and result.rollouts == 15 * 2 * 2
    assert result.loss_history_all.shape == (15, 2)
    assert result.loss_history.min() < 0.7 * result.loss_history[0]
    assert float(metrics.rms_position_error(result.after)) < float(metrics.rms_position_error(result.before))
    assert result.K_history.shape == (15, 6) and result.nonfinite_gradients == 0
    stalled = tune(sc, sc.gains, method="gradient", steps=30, patience=2, min_improvement=0.5, scale_grid=False)
    assert stalled.steps < 30
    # One gains0: DEFAULT_STARTS starts in one batch, with scale_grid=False gains0 itself and
    # spreads around it...
    # Called again on the same problem (other steps, patience, gains0 or seed), tune traces and
    # compiles nothing: it keeps its programs.
    with compilations() as made:
        spread = tune(sc, sc.gains, method="gradient", steps=2, scale_grid=False)
    assert made == []
    assert spread.loss_history_all.shape == (2, jaximp.tuning.DEFAULT_STARTS)
    assert spread.loss_history_all[0, 0] == pytest.approx(tune(sc, sc.gains, method="gradient", steps=1, starts=1, scale_grid=False).loss_history[0], rel=1e-5)
    assert len(set(np.round(spread.loss_history_all[0], 4))) == jaximp.tuning.DEFAULT_STARTS
    with pytest.raises(JaximpError, match="starts must be a positive integer"):
        tune(sc, sc.gains, method="gradient", starts=0)


def test_tune_starts_from_the_scale_grids_best_settings(planar, x64):
    """With scale_grid=True gradient descent starts from the grid's best distinct settings, best
    first; the grid holds gains0, so they start lower. float64: the grid's stiffest settings
    (K x 1000 on this light arm) amplify rounding, and the gradient's program, scoring them
    again, rounded one 17 % away in float32 on one machine."""
    sc = Scenario(planar, planar_reference(planar, 0.3), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    first = tune(sc, sc.gains, method="gradient", steps=2, scale_grid=True).loss_history_all[0]
    assert first.shape == (jaximp.tuning.DEFAULT_STARTS,) and np.all(np.diff(first) >= -1e-3 * first[1:])
    assert first[0] < tune(sc, sc.gains, method="gradient", steps=1, starts=1, scale_grid=False).loss_history[0]
    # It is the default for one gains0.
    np.testing.assert_allclose(tune(sc, sc.gains, method="gradient", steps=2).loss_history_all[0], first)


def test_cmaes_is_the_default_and_scores_candidates_as_simulate_does(planar):
    """tune's default is CMA-ES: it lowers the loss, the best score it records is the loss of
    simulate's run with the tuned gains, and the histories follow each generation's best."""
    sc = Scenario(planar, planar_reference(planar, 0.3), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    two = [sc, Scenario(planar, sc.reference, sc.gains, q0=Q0 + 0.02)]
    # A box below the planar arm's edge of stability: in the default box the tuned K reach 2e4-1e5,
    # where float32 runs of the same gains differed by up to 0.7 % between programs (2026-12-21,
    # seeds 0, 1, 3, sigma 0.5, 0.7, 1.0); under K <= 1e4 by at most 2.4e-7.
    box = param.Diagonal(K_bounds=(1.0, 1e4), B_bounds=(0.1, 1e3))
    result = tune(two, sc.gains, steps=8, population=12, seed=1, param=box)
    assert result.method == "cmaes" and result.grad_norm_history is None
    assert result.loss_history_all.shape == (8, 12) and result.steps == 8 and result.rollouts == 8 * 12 * 2
    np.testing.assert_array_equal(result.loss_history, result.loss_history_all.min(axis=1))
    assert result.loss_history.min() < 0.7 * result.loss_history_all[0].max()
    assert result.K_history.shape == (8, 6) and result.B_history.shape == (8, 6)
    np.testing.assert_allclose(result.K_history[np.argmin(result.loss_history)], result.gains.K, rtol=1e-5)
    objective = objectives.DEFAULT  # tune's default
    alone = [float(objective(jaximp.simulate(planar, s.reference, result.gains, q0=s.q0,
                                             actuator=jaximp.Actuator(saturation="smooth")), result.gains.F_d))
             for s in two]
    np.testing.assert_allclose(result.loss_history.min(), np.mean(alone), rtol=1e-4)
    np.testing.assert_allclose(float(objective(result.after, result.gains.F_d)), alone[0], rtol=1e-5)
    # The first generation is gains0, then gains0 with K and B each scaled by a common factor
    # (here a 3 x 3 grid over 10^-1 ... 10^3, then gains0 again to fill the population).
    np.testing.assert_allclose(result.loss_history_all[0, 0], np.mean(
        [float(objective(jaximp.simulate(planar, s.reference, sc.gains, q0=s.q0, actuator=jaximp.Actuator(saturation="smooth")),
                         sc.gains.F_d)) for s in two]), rtol=1e-4)
    wide = param.Diagonal()
    first = jaximp.tuning._scale_grid(wide, sc.gains, 12)
    _, unravel = ravel_pytree(wide.init(sc.gains))
    scales = [np.asarray(wide.gains(unravel(x), sc.gains.F_d).K)[0] / 50.0 for x in first]
    np.testing.assert_allclose(scales, [1, 0.1, 0.1, 0.1, 10, 10, 10, 1000, 1000, 1000, 1, 1], rtol=1e-4)
    assert tune(two, sc.gains, steps=1, population=12, seed=1, scale_grid=False).loss_history_all[0, 0] != result.loss_history_all[0, 0]
    # Another seed draws other candidates from the second generation on; patience stops a run
    # that no longer improves.
    seed2 = tune(sc, sc.gains, steps=2, population=12, seed=2)
    with compilations() as made:
        seed1 = tune(sc, sc.gains, steps=2, population=12, seed=1)
    assert made == [] and not np.array_equal(seed2.loss_history_all[1], seed1.loss_history_all[1])
    assert tune(sc, sc.gains, steps=40, population=4, patience=2, min_improvement=0.5).steps < 40


def test_default_objective_counts_the_wrist():
    """tune and evaluate score orientation by default: on the PUMA 560's default move (realistic
    plant), stiff translation with the rotational gains at their lower bounds scores better than
    with a stiff wrist on position alone, and far worse by the default objective."""
    from jaximp import scenario

    sc = scenario.default(duration=0.3)
    K, B = [1e4, 1e4, 1e4], [300.0, 300.0, 300.0]
    settings = [jaximp.Gains(K=K + [100.0] * 3, B=B + [10.0] * 3), jaximp.Gains(K=K + [1.0] * 3, B=B + [0.01] * 3)]
    actuator = jaximp.Actuator.realistic(sc.arm)
    stiff, limp = jaximp.evaluate(sc, settings, actuator=actuator)[:, 0]
    assert limp > 2 * stiff
    stiff, limp = jaximp.evaluate(sc, settings, objective=Objective(position=1.0), actuator=actuator)[:, 0]
    assert limp < stiff


def test_cmaes_then_gradient_refines_cmaes_best_candidates_by_gradient_descent(planar, monkeypatch):
    """method="cmaes+gradient": CMA-ES generations, then gradient steps from CMA-ES's best distinct
    candidates, the gradient compiled beside CMA-ES at the lowest priority. Patience ends each
    phase after two steps (no improvement by half), so the switch does not depend on when the
    gradient program finished compiling."""
    lowered, lower = [], jaximp.tuning._lower_priority

    def recorded():
        lower()
        lowered.append((threading.current_thread().name, os.getpriority(os.PRIO_PROCESS, threading.get_native_id())))

    monkeypatch.setattr(jaximp.tuning, "_lower_priority", recorded)
    sc = Scenario(planar, planar_reference(planar, 0.2), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    result = tune(sc, sc.gains, method="cmaes+gradient", steps=10, population=6, starts=3, patience=1, min_improvement=0.5, seed=1)
    assert [name for name, _ in lowered] == [jaximp.tuning.COMPILE_THREAD]
    if sys.platform.startswith("linux"):
        assert lowered[0][1] == jaximp.tuning.COMPILE_NICE
    assert result.method == "cmaes+gradient" and result.steps == 4 and result.rollouts == 2 * 6 + 2 * 3
    assert result.loss_history_all.shape == (4, 3) and result.K_history.shape == (4, 6)
    assert np.all(np.isnan(result.grad_norm_history[:2])) and np.all(np.isfinite(result.grad_norm_history[2:]))
    # The gradient's starts are the best candidates CMA-ES scored, best first (scored again by
    # the gradient's program: float32 differences).
    best, starts = np.min(result.loss_history_all[:2]), result.loss_history_all[2]
    assert starts[0] == pytest.approx(best, rel=1e-4) and np.all(np.diff(starts) >= -1e-4 * starts[1:])
    assert result.loss_history.min() <= best * (1 + 1e-4)
    objective = objectives.DEFAULT  # tune's default
    alone = float(objective(jaximp.simulate(planar, sc.reference, result.gains, q0=Q0, actuator=jaximp.Actuator(saturation="smooth")),
                            result.gains.F_d))
    np.testing.assert_allclose(alone, result.loss_history.min(), rtol=1e-4)


def test_gradient_from_the_grid_raises_what_building_its_step_raised(planar, monkeypatch):
    """The grid waits for the gradient step's trace on its thread: a step that fails to build
    (before any trace) surfaces as its error, not as a wait that never ends."""

    def broken(*args):
        raise RuntimeError("the step could not be built")

    monkeypatch.setattr(jaximp.tuning, "_descent_step", broken)
    sc = Scenario(planar, planar_reference(planar, 0.2), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    outcome = []
    worker = threading.Thread(target=lambda: outcome.append(_raised(lambda: tune(sc, sc.gains, method="gradient", steps=2, starts=1))),
                              daemon=True)
    worker.start()
    worker.join(timeout=300)
    assert not worker.is_alive(), "tune hung on a gradient step that failed to build"
    assert isinstance(outcome[0], RuntimeError) and "could not be built" in str(outcome[0])


def _raised(call):
    try:
        call()
    except BaseException as error:  # noqa: BLE001
        return error
    return None


@pytest.mark.parametrize("ratio", [0.0, 1e9], ids=["compiles", "too_short"])
def test_cmaes_then_gradient_compiles_the_gradient_only_if_it_should_be_ready_by_the_switch(planar, monkeypatch, ratio):
    """With a time budget cmaes+gradient judges, after its first generation, whether the gradient's
    compilation (GRADIENT_COMPILE_RATIO first generations) would be done by the switch: it starts
    it, or it never does and the run stays CMA-ES to the end."""
    monkeypatch.setattr(jaximp.tuning, "GRADIENT_COMPILE_RATIO", ratio)
    started = []
    background = jaximp.tuning._compiled_in_background
    monkeypatch.setattr(jaximp.tuning, "_compiled_in_background", lambda *a, **k: started.append(1) or background(*a, **k))
    sc = Scenario(planar, planar_reference(planar, 0.2), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    # The budget is far from spent: the steps end the run (whether a started compilation is done
    # by then depends on the machine).
    result = tune(sc, sc.gains, method="cmaes+gradient", steps=6, time_budget=60.0, population=4, starts=1)
    assert len(started) == (ratio == 0.0)
    if ratio:
        assert np.all(np.isnan(result.grad_norm_history)) and result.loss_history_all.shape == (6, 1)


@pytest.mark.parametrize("method", ["cmaes", "gradient", "cmaes+gradient"])
def test_time_budget_stops_after_the_step_that_spends_it(planar, method):
    """A budget shorter than any step: the first step (which compiles) spends it, so the run
    stops there; the result is complete, with its before/after runs."""
    sc = Scenario(planar, planar_reference(planar, 0.2), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    options = {"cmaes": {"population": 4}, "gradient": {"starts": 1}, "cmaes+gradient": {"population": 4, "starts": 1}}[method]
    result = tune(sc, sc.gains, method=method, steps=50, time_budget=1e-6, **options)
    assert result.steps == 1 and len(result.loss_history) == 1 and result.after.q.shape == result.before.q.shape
    assert result.time_history.shape == (1,) and 0 < result.time_history[0] <= result.wall_time
    with pytest.raises(JaximpError, match="time_budget must be a positive number of seconds"):
        tune(sc, sc.gains, method=method, time_budget=0.0, **options)


def test_gradient_tuning_warns_under_the_process_flags(planar, monkeypatch):
    """Under XLA flags that hoist the rollout's loop a gradient step compiles several times longer:
    tune says so (and why) before it starts; without them it does not. The run is the time-budget
    test's, whose kept program it reuses."""
    sc = Scenario(planar, planar_reference(planar, 0.2), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", jaximp.CompileWarning)
        tune(sc, sc.gains, method="gradient", steps=50, time_budget=1e-6, starts=1)
    monkeypatch.setenv("XLA_FLAGS", " ".join(jaximp.compile.PROCESS_FLAGS))
    with pytest.warns(jaximp.CompileWarning, match="use_process_flags.*compiles several times longer"):
        tune(sc, sc.gains, method="gradient", steps=50, time_budget=1e-6, starts=1)


def test_tune_undoes_steps_that_make_the_loss_much_worse(planar, monkeypatch):
    """A learning rate far too large: each step that makes the loss more than REJECT_RATIO times
    the best (here 1.05, to see it on a short run) is undone (the next loss is the best one's
    again) and the step halves, so the run still ends better than it started."""
    monkeypatch.setattr(jaximp.tuning, "REJECT_RATIO", 1.05)
    monkeypatch.setattr(jaximp.tuning, "RESTART_AFTER", 10**6)  # a restarted start's history starts again
    sc = Scenario(planar, planar_reference(planar, 0.3), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    # With a long transport delay, stiff settings track worse: a big step lands there.
    delayed = jaximp.Actuator(saturation="smooth", delay=10)
    result = tune(sc, sc.gains, method="gradient", steps=12, optimizer=jaximp.optim.adam(3.0), actuator=delayed, scale_grid=False)
    history = result.loss_history
    assert result.rejected_steps > 0
    for k in range(1, len(history) - 1):
        best = history[:k].min()
        if history[k] > jaximp.tuning.REJECT_RATIO * best:
            assert history[k + 1] == pytest.approx(best, rel=1e-5), (k, history)
    assert history.min() < history[0]


def test_restarted_starts_are_drawn_around_the_best_starts_best():
    """The starts asked to restart move to the best start's best parameters plus a spread draw,
    with a fresh optimiser state; the others keep their parameters and state."""
    rng = np.random.default_rng(0)
    theta = {"a": rng.normal(size=(4, 3)), "b": rng.normal(size=(4, 2, 2))}
    best_theta = jax.tree_util.tree_map(lambda a: a + 1.0, theta)
    run = jaximp.tuning._RunState(theta=theta, opt_state=(np.ones((4, 3)),), best_theta=best_theta,
                                  best_loss=np.array([3.0, 1.0, 2.0, 5.0]))
    restart = np.array([True, False, False, True])
    new, state = jaximp.tuning._restarted(restart, run, (np.zeros((4, 3)),), np.random.default_rng(7))
    draws = np.random.default_rng(7)
    spread = jaximp.tuning.START_SPREAD
    for name in ("a", "b"):  # tree_map's order: the leaves' order
        expected = best_theta[name][1] + spread * draws.normal(size=theta[name].shape)
        np.testing.assert_allclose(new[name][restart], expected[restart])
        np.testing.assert_array_equal(new[name][~restart], theta[name][~restart])
    np.testing.assert_array_equal(state[0], np.where(restart[:, None], 0.0, np.ones((4, 3))))


def test_stalled_starts_restart_and_the_best_is_kept(planar, monkeypatch):
    """No step lowers the best loss by 99 % here (RESTART_AFTER 1, RESTART_GAIN 0.99), so from
    the second step on every start but the best restarts after each step; the best start never
    does, so the gains returned are those that scored the lowest loss of the run (the program is
    the multi-start test's, kept). Checked on the run's own record of the gains, not by scoring
    them again: the optimiser ends near the law's stability limit, where another program's float32
    rounding moved this loss by 1 % (float64 by 2 %)."""
    monkeypatch.setattr(jaximp.tuning, "RESTART_AFTER", 1)
    monkeypatch.setattr(jaximp.tuning, "RESTART_GAIN", 0.99)
    sc = Scenario(planar, planar_reference(planar, 0.3), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    result = tune(sc, sc.gains, method="gradient", steps=6, scale_grid=False)
    starts = jaximp.tuning.DEFAULT_STARTS
    assert result.restarts >= 2 * (starts - 1)
    best = int(np.argmin(result.loss_history))
    assert result.loss_history[best] == result.loss_history_all.min()
    np.testing.assert_allclose(result.gains.K, result.K_history[best], rtol=1e-5)
    np.testing.assert_allclose(result.gains.B, result.B_history[best], rtol=1e-5)


def test_tune_tunes_the_laws_other_gains_with_their_parameterisations(planar):
    """The hybrid law against a wall pressing with 2 N: K, B and the force axis's gains tuned
    together, by gradient descent and by CMA-ES; both lower the loss and keep their bounds. The
    admittance law's virtual inertia likewise, by gradient descent."""
    ref = planar_reference(planar, 0.1)
    wall = wall_across(ref, 0.01, solref=(0.02, 1.0))
    gains0 = jaximp.Gains(K=[300.0, 200, 250, 10, 20, 15], B=[20.0, 15, 25, 1, 2, 1.5], F_d=[0.0, 0.0, -2.0, 0.0, 0.0, 0.0],
                          force_kp=0.05, force_ki=1.0)
    sc = Scenario(planar, ref, gains0, q0=Q0, wall=wall)
    force = param.ForceGains(kp_bounds=(0.01, 5.0), ki_bounds=(0.5, 500.0))
    objective = Objective(position=1.0, contact_force=1.0)
    start = None  # the loss at gains0: the gradient's first step, from gains0 alone
    for method, kw in (("gradient", dict(steps=8, starts=1)), ("cmaes", dict(steps=3, population=8, scale_grid=False))):
        result = tune(sc, gains0, method=method, law="hybrid", param=force, objective=objective, **kw)
        start = result.loss_history[0] if start is None else start
        # CMA-ES's generations are random draws around gains0: its best beats gains0, not
        # necessarily its first generation's best
        assert result.loss_history.min() < start, (method, start, result.loss_history)
        assert method == "cmaes" or result.loss_history[-1] < start, result.loss_history
        kp, ki = np.asarray(result.gains.force_kp), np.asarray(result.gains.force_ki)
        assert 0.01 <= kp[2] <= 5.0 and 0.5 <= ki[2] <= 500.0 and kp[0] == ki[0] == 0.0
        assert (kp[2], ki[2]) != (0.05, 1.0)
    admittance = jaximp.Gains(K=gains0.K, B=gains0.B, F_d=gains0.F_d, M_d=[5.0] * 3 + [0.5] * 3)
    result = tune(sc, admittance, method="gradient", steps=8, starts=1, law="admittance", param=param.VirtualMass(),
                  objective=objective, scale_grid=False)
    assert result.loss_history[-1] < result.loss_history[0] and not np.allclose(result.gains.M_d, admittance.M_d)


def test_tune_bad_input(planar):
    ref = planar_reference(planar)
    sc = Scenario(planar, ref, jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    with pytest.raises(JaximpError, match="steps must be a positive integer"):
        tune(sc, sc.gains, steps=0)
    with pytest.raises(JaximpError, match="at least one scenario"):
        tune([], sc.gains)
    other = Scenario(planar, planar_reference(planar, 0.1), sc.gains, q0=Q0)
    with pytest.raises(JaximpError, match="same number of samples"):
        tune([sc, other], sc.gains)
    with pytest.raises(JaximpError, match="weight position must be a non-negative number"):
        Objective(position=-1.0)
    for verb in (tune, jaximp.evaluate):
        with pytest.raises(JaximpError, match="objective must be a jaximp.objectives.Objective, got str"):
            verb(sc, sc.gains, objective="position")
    with pytest.raises(JaximpError, match="save_every must be a positive integer"):
        tune(sc, sc.gains, save_every=0)
    with pytest.raises(JaximpError, match="save_to must be a .npz path"):
        tune(sc, sc.gains, save_to="state.json")
    with pytest.raises(JaximpError, match="gains0 gives force_ki, which param= would not tune"):
        tune(sc, jaximp.Gains(K=sc.gains.K, B=sc.gains.B, force_ki=5.0))
    with pytest.raises(JaximpError, match="gains0 gives M_d, which param= would not tune"):
        tune(sc, jaximp.Gains(K=sc.gains.K, B=sc.gains.B, M_d=2.0), param=param.ForceGains())
    with pytest.raises(JaximpError, match="must share one arm"):
        tune([sc, Scenario(jaximp.load_arm("planar2"), ref, sc.gains, q0=Q0)], sc.gains)
    walled = Scenario(planar, ref, sc.gains, q0=Q0, wall=jaximp.Wall(point=(2.0, 0, 0)))
    with pytest.raises(JaximpError, match="either every scenario has a wall or none has"):
        tune([sc, walled], sc.gains)
    with pytest.raises(JaximpError, match="Scenario.payload must be a mass >= 0"):
        tune(Scenario(planar, ref, sc.gains, q0=Q0, payload=-1.0), sc.gains)
    with pytest.raises(JaximpError, match="method must be one of"):
        tune(sc, sc.gains, method="adam")
    for options in ({"optimizer": jaximp.optim.adam(0.1)}, {"starts": 4}, {"truncation": 10}):
        with pytest.raises(JaximpError, match=re.escape(f"{next(iter(options))} applies to method='gradient' or 'cmaes+gradient' only")):
            tune(sc, sc.gains, **options)
    batch = jaximp.Gains(K=np.full((2, 6), 50.0), B=np.full((2, 6), 5.0))
    with pytest.raises(JaximpError, match=re.escape("a batch of gains0 applies to method='gradient' or 'cmaes+gradient' only")):
        tune(sc, batch)
    with pytest.raises(JaximpError, match=re.escape("population and sigma apply to method='cmaes' or 'cmaes+gradient' only")):
        tune(sc, sc.gains, method="gradient", population=8)
    with pytest.raises(JaximpError, match=re.escape("method='cmaes+gradient' searches around one gains0")):
        tune(sc, batch, method="cmaes+gradient")
    with pytest.raises(JaximpError, match="population must be an integer >= 2"):
        tune(sc, sc.gains, method="cmaes+gradient", population=1)
    with pytest.raises(JaximpError, match="scale_grid must be True or False"):
        tune(sc, sc.gains, scale_grid="yes")
    with pytest.raises(JaximpError, match="a batch of gains0 is the starts themselves"):
        tune(sc, batch, method="gradient", scale_grid=True)
    with pytest.raises(JaximpError, match="population must be an integer >= 2"):
        tune(sc, sc.gains, population=1)
    with pytest.raises(JaximpError, match="sigma must be a positive step size"):
        tune(sc, sc.gains, sigma=0.0)
    for devices in (0, 99, 1.5):
        with pytest.raises(JaximpError, match="devices must be between 1 and 1, got"):
            tune(sc, sc.gains, devices=devices)


def run_killed(path, kill_after, **tune_options):
    """``tune`` on the planar move in a subprocess, with ``save_to=path``, killed (SIGKILL) once
    step ``kill_after`` is reported."""
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import jaximp
        from jaximp.scenario import Scenario
        from jaximp.tuning import tune
        from test_tune import Q0, planar_reference
        planar = jaximp.load_arm("planar2")
        sc = Scenario(planar, planar_reference(planar, 0.1), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
        def kill(step, steps, best):
            if step == {kill_after}:
                os.kill(os.getpid(), signal.SIGKILL)
        tune(sc, sc.gains, save_to={str(path)!r}, progress=kill, **{tune_options!r})
        print("NOT_KILLED")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert out.returncode == -9 and "NOT_KILLED" not in out.stdout, out.stderr[-3000:]


@pytest.mark.parametrize("method", ["cmaes", "gradient"])
def test_killed_tuning_run_resumes_to_the_uninterrupted_result(planar, tmp_path, method):
    """A run killed (SIGKILL) after step 4 of 6 resumes from its last save (step 4) and ends with
    the same histories and gains as an uninterrupted run; a different run refuses the file."""
    path = tmp_path / "tune.npz"
    options = {"cmaes": {"population": 6}, "gradient": {"starts": 2}}[method]
    run_killed(path, 4, method=method, steps=6, save_every=2, **options)

    sc = Scenario(planar, planar_reference(planar, 0.1), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    steps_run = []
    resumed = tune(sc, sc.gains, method=method, steps=6, save_to=path, save_every=2,
                   progress=lambda step, steps, best: steps_run.append(step), **options)
    assert steps_run == [5, 6]
    whole = tune(sc, sc.gains, method=method, steps=6, **options)
    np.testing.assert_array_equal(resumed.loss_history_all, whole.loss_history_all)
    np.testing.assert_array_equal(resumed.K_history, whole.K_history)
    # The step times go on from the saved ones (the killed run's first four).
    for result in (resumed, whole):
        assert result.time_history.shape == (6,) and np.all(np.diff(result.time_history) >= 0)
    np.testing.assert_array_equal(np.asarray(resumed.gains.K), np.asarray(whole.gains.K))
    with pytest.raises(JaximpError, match="holds a different tuning run"):
        tune(sc, jaximp.Gains(K=[60] * 6, B=[5] * 6), method=method, steps=6, save_to=path, **options)
    other = next(m for m in jaximp.tuning.METHODS if m != method)
    with pytest.raises(JaximpError, match="holds a different tuning run"):
        tune(sc, sc.gains, method=other, steps=6, save_to=path)


@pytest.mark.parametrize("method", ["cmaes", "gradient"])
def test_a_state_file_without_step_times_resumes_with_nan_for_its_steps(planar, tmp_path, method):
    """Files saved before the step times (and, for the gradient, the restarts' counters) were kept
    still resume: their steps' times are NaN, the new steps' are the run's."""
    path = tmp_path / "tune.npz"
    options = {"cmaes": {"population": 6}, "gradient": {"starts": 2}}[method]
    sc = Scenario(planar, planar_reference(planar, 0.1), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    tune(sc, sc.gains, method=method, steps=2, save_to=path, **options)
    with np.load(path) as z:
        older = {k: z[k] for k in z.files if k not in ("times", "stalled", "restarts")}
    np.savez(path, **older)
    resumed = tune(sc, sc.gains, method=method, steps=3, save_to=path, **options)
    assert resumed.steps == 3 and np.all(np.isnan(resumed.time_history[:2])) and resumed.time_history[2] > 0


@pytest.mark.parametrize("kill_after", [1, 3], ids=["cmaes_phase", "gradient_phase"])
def test_killed_cmaes_then_gradient_run_resumes_in_the_phase_it_was_killed_in(planar, tmp_path, kill_after):
    """A cmaes+gradient run killed (SIGKILL) after its first generation, or after its first gradient step,
    resumes there: CMA-ES's generations are replayed from save_to, the gradient's steps continue
    from the file beside it (once it switched), and it ends as an uninterrupted run does
    (patience ends each phase after two steps)."""
    path = tmp_path / "tune.npz"
    options = dict(population=6, starts=2, patience=1, min_improvement=0.5, seed=1)
    run_killed(path, kill_after, method="cmaes+gradient", steps=10, save_every=1, **options)
    assert path.with_name("tune.gradient.npz").is_file() == (kill_after == 3)

    sc = Scenario(planar, planar_reference(planar, 0.1), jaximp.Gains(K=[50] * 6, B=[5] * 6), q0=Q0)
    steps_run = []
    resumed = tune(sc, sc.gains, method="cmaes+gradient", steps=10, save_to=path, save_every=1,
                   progress=lambda step, steps, best: steps_run.append(step), **options)
    assert steps_run == list(range(kill_after + 1, 5))
    whole = tune(sc, sc.gains, method="cmaes+gradient", steps=10, **options)
    assert whole.steps == resumed.steps == 4
    for result in (resumed, whole):  # both phases' step times, in order
        assert result.time_history.shape == (4,) and np.all(np.diff(result.time_history) >= 0)
    np.testing.assert_array_equal(resumed.loss_history_all, whole.loss_history_all)
    np.testing.assert_array_equal(np.asarray(resumed.gains.K), np.asarray(whole.gains.K))
    # A fresh run with the same save_to (its CMA-ES file deleted) drops the old gradient file.
    assert path.with_name("tune.gradient.npz").is_file()
    path.unlink()
    tune(sc, sc.gains, method="cmaes+gradient", steps=1, save_to=path, **options)
    assert not path.with_name("tune.gradient.npz").exists()


@pytest.mark.parametrize("solimp", [None, jaximp.scene.SOFT_ONSET_SOLIMP])
def test_tune_averages_over_payloads_and_wall_placements(planar, solimp):
    """Scenarios may differ in payload and wall placement (model parameters per scenario, on the
    fast path): the first loss is the mean of each scenario's loss run on its own. With MuJoCo's
    default solimp the contact's force jumps at touchdown, and tuning by gradient warns about it;
    with a soft onset it does not."""
    ref = planar_reference(planar, 0.1)
    gains = jaximp.Gains(K=[50] * 6, B=[5] * 6)
    walls = [wall_across(ref, d, solref=(0.02, 1.0), **({} if solimp is None else {"solimp": solimp})) for d in (0.005, 0.01)]
    scenarios = [Scenario(planar, ref, gains, q0=Q0, wall=w, payload=m) for w, m in zip(walls, (0.0, 0.5))]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = tune(scenarios, gains, method="gradient", steps=1, starts=1, scale_grid=False)
    onset = [w for w in caught if issubclass(w.category, jaximp.GradientWarning)]
    if solimp is None:
        assert len(onset) == 1 and "dmin = 0.9" in str(onset[0].message) and "SOFT_ONSET_SOLIMP" in str(onset[0].message)
    else:
        assert not onset, [str(w.message) for w in onset]
    objective = objectives.DEFAULT_CONTACT  # tune's default with a wall
    alone = []
    for sc in scenarios:
        arm = jaximp.with_payload(planar, sc.payload) if sc.payload else planar
        r = jaximp.simulate(arm, ref, gains, q0=Q0, scene=sc.wall, actuator=jaximp.Actuator(saturation="smooth"))
        alone.append(float(objective(r, gains.F_d)))
    assert alone[0] != pytest.approx(alone[1], rel=1e-3)
    np.testing.assert_allclose(result.loss_history[0], np.mean(alone), rtol=1e-4)


def test_default_objective_scores_the_contact_force_where_there_is_a_wall(planar):
    """Where a scenario has a wall, tune's and evaluate's default adds the contact force's error."""
    ref = planar_reference(planar, 0.1)
    gains = jaximp.Gains(K=[50] * 6, B=[5] * 6)
    sc = Scenario(planar, ref, gains, q0=Q0, wall=wall_across(ref, 0.005))
    default = jaximp.evaluate(sc, gains)
    np.testing.assert_allclose(default, jaximp.evaluate(sc, gains, objective=objectives.DEFAULT_CONTACT), rtol=1e-6)
    assert default[0] > jaximp.evaluate(sc, gains, objective=objectives.DEFAULT)[0] + 0.1


def test_tune_shards_starts_and_scenarios_across_devices():
    """In a process with two devices: three starts x two scenarios (six rows, three per device)
    give each start the history it gets alone on one device, three starts x one scenario (padded
    to four rows) the history of the one-device run, and CMA-ES the one-device run's scores. The
    sharded step compiles once: its outputs, passed back in, must not make jit compile it again."""
    script = textwrap.dedent(
        """
        import jax
        jax.config.update("jax_num_cpu_devices", 2)
        import json
        import numpy as np
        import jaximp
        compiled = []
        jax.monitoring.register_event_duration_secs_listener(
            lambda event, duration, **kw: compiled.append(kw.get("fun_name"))
            if event == "/jax/core/compile/backend_compile_duration" else None)
        from test_tune import Q0, planar_reference
        from jaximp.scenario import Scenario
        planar = jaximp.load_arm("planar2")
        ref = planar_reference(planar, 0.05)
        gains = jaximp.Gains(K=[50] * 6, B=[5] * 6)
        scenarios = [Scenario(planar, ref, gains, q0=Q0), Scenario(planar, ref, gains, q0=Q0 + 0.02)]
        starts = jaximp.Gains(K=np.array([[50.0] * 6, [20.0] * 6, [80.0] * 6]), B=np.array([[5.0] * 6, [2.0] * 6, [9.0] * 6]))
        last = jaximp.Gains(K=starts.K[2], B=starts.B[2])
        # A small fixed step: the check is on sharding, whose float32 sums differ in order.
        opt = jaximp.optim.adam(0.05)
        runs = dict(
            sharded=jaximp.tune(scenarios, starts, method="gradient", steps=4, devices=2, optimizer=opt).loss_history_all[:, 2],
            sharded_compiles=sum("descent_step" in str(name) for name in compiled),
            alone=jaximp.tune(scenarios, last, method="gradient", steps=4, devices=1, starts=1, optimizer=opt,
                              scale_grid=False).loss_history,
            padded=jaximp.tune(scenarios[:1], starts, method="gradient", steps=4, devices=2, optimizer=opt).loss_history_all,
            one_device=jaximp.tune(scenarios[:1], starts, method="gradient", steps=4, devices=1, optimizer=opt).loss_history_all,
            cma_sharded=jaximp.tune(scenarios, gains, steps=3, population=5, devices=2).loss_history_all,
            cma_one_device=jaximp.tune(scenarios, gains, steps=3, population=5, devices=1).loss_history_all,
        )
        print("RESULT", json.dumps({k: np.asarray(v).tolist() for k, v in runs.items()}))
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600, cwd=Path(__file__).parent)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = {k: np.array(v) for k, v in json.loads(out.stdout.split("RESULT", 1)[1]).items()}
    assert runs["sharded_compiles"] == 1
    np.testing.assert_allclose(runs["sharded"], runs["alone"], rtol=1e-5)
    np.testing.assert_allclose(runs["padded"], runs["one_device"], rtol=1e-5)
    assert runs["padded"].shape == (4, 3) and runs["alone"][-1] < runs["alone"][0]
    # CMA-ES: 5 candidates x 2 scenarios (10 rows, 5 per device) score as on one device (its
    # far-off candidates ring, and amplify float32 rounding of the other program to 2e-4).
    np.testing.assert_allclose(runs["cma_sharded"], runs["cma_one_device"], rtol=1e-3)
    np.testing.assert_allclose(runs["cma_sharded"].min(axis=1), runs["cma_one_device"].min(axis=1), rtol=1e-5)
    assert runs["cma_sharded"].shape == (3, 5)


def test_torque_rate_term_flags_chatter_and_has_a_correct_gradient(planar, x64):
    ref = planar_reference(planar)
    delayed = jaximp.Actuator(saturation="smooth", delay=2)
    objective = Objective(position=1.0, torque_rate=100.0)

    def run(K, B):
        return jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=B), q0=Q0, actuator=delayed)

    K, B = jnp.array([300.0, 200, 250, 10, 20, 15]), jnp.array([20.0, 15, 25, 1, 2, 1.5])
    fd_check(lambda K, B: objective(run(K, B), jnp.zeros(6)), K, B)
    # Stiff and lightly damped under a 2 ms delay the torque rings; the tracking term alone would
    # not tell (both errors are small over this short move).
    longer = planar_reference(planar, duration=0.3)
    calm, ringing = (float(objectives.torque_rate(jaximp.simulate(planar, longer, jaximp.Gains(K=k, B=b), q0=Q0, actuator=delayed)))
                     for k, b in ((K, B), (K * 100, B * 0.2)))
    assert ringing > 10 * calm, (calm, ringing)


def test_default_schedule_decays_over_the_steps_or_the_budget_left_after_compiling():
    """Without a budget the default step follows the cosine over ``steps`` that the optimiser's
    own schedule gave; with one it also falls from 1 once the step is compiled to 5 % at the
    budget's end, whichever is further along."""
    from jaximp.tuning import decay

    cosine = jaximp.optim.cosine(1.0, 40, 0.05)
    for k in (0, 10, 20, 40, 60):
        assert decay(k, 40) == pytest.approx(float(cosine(k)), rel=1e-6)
    assert decay(0, 10_000, elapsed=20.0, compiled=20.0, time_budget=60.0) == pytest.approx(1.0)
    assert decay(5, 10_000, elapsed=40.0, compiled=20.0, time_budget=60.0) == pytest.approx(0.525)
    assert decay(9, 10_000, elapsed=70.0, compiled=20.0, time_budget=60.0) == pytest.approx(0.05)
    assert decay(30, 40, elapsed=25.0, compiled=20.0, time_budget=60.0) == pytest.approx(float(cosine(30)), rel=1e-6)
    # Compiling spent the budget: the steps decide.
    assert decay(10, 40, elapsed=70.0, compiled=65.0, time_budget=60.0) == pytest.approx(float(cosine(10)), rel=1e-6)
