"""The closed loop: against C MuJoCo, force signs and frames, passivity, the default scenarios,
divergence, batching and gradients, files."""

import shutil
import subprocess

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import jaximp
from jaximp import JaximpError, engines, metrics, scenario

T_SHORT = 0.3  # s: short runs share one compiled program per option set


@pytest.fixture(scope="session")
def arm():
    return scenario.default_arm()


@pytest.fixture(scope="session")
def q_start(arm):
    return jaximp.solve_ik(arm, scenario.START)


def short_ref(duration=T_SHORT):
    return jaximp.quintic(scenario.START, scenario.END, duration, 1e-3)


@pytest.mark.parametrize("engine", ["mjx", "chain"])
def test_steps_match_c_mujoco(arm, x64, engine):
    ref = jaximp.quintic(scenario.START, scenario.END, 0.05, 1e-3)
    f_ext = jaximp.external.step(ref.time, [5.0, -3.0, 8.0, 0.2, -0.1, 0.3], 0.01)
    gains = jaximp.Gains(K=[400, 300, 500, 20, 30, 10], B=[40, 30, 50, 2, 3, 1])
    q0 = jaximp.solve_ik(arm, scenario.START) + 0.02
    r = jaximp.simulate(arm, ref, gains, q0=q0, dq0=np.full(6, 0.1), f_ext=f_ext, engine=engine).numpy()
    m = engines.sim_model(arm, 1e-3, has_contact=False)
    d = mujoco.MjData(m)
    S = arm.dof_to_ctrl()
    for k in range(len(ref) - 1):
        d.qpos[:], d.qvel[:] = r.q[k], r.dq[k]
        mujoco.mj_forward(m, d)
        d.qfrc_applied[:] = 0
        site = d.site_xpos[arm.ee_site_id].copy()
        mujoco.mj_applyFT(m, d, f_ext[k, :3], f_ext[k, 3:], site, arm.ee_body_id, d.qfrc_applied)
        d.ctrl[:] = S @ r.tau[k]
        mujoco.mj_step(m, d)
        np.testing.assert_allclose(d.qpos, r.q[k + 1], atol=1e-10)
        np.testing.assert_allclose(d.qvel, r.dq[k + 1], atol=1e-9)
    np.testing.assert_allclose(r.F_ext, f_ext)
    assert r.q.dtype == np.float64


def test_external_force_pushes_the_right_way(arm, q_start):
    """Holding a pose, a constant wrench displaces the end effector by K^-1 F along it, in base axes."""
    ref = jaximp.hold(scenario.START, 1.5, 1e-3)
    wrench = np.array([20.0, -10.0, 15.0, 0.0, 0.0, 0.5])
    K = np.array([2000.0, 2000, 2000, 50, 50, 50])
    gains = jaximp.Gains(K=K, B=[300, 300, 300, 5, 5, 5])
    r = jaximp.simulate(arm, ref, gains, q0=q_start, f_ext=jaximp.external.step(ref.time, wrench, 0.0)).numpy()
    # At rest K e + F_ext = 0 with e = x_d - x, so x - x_d = K^-1 F_ext.
    np.testing.assert_allclose(-r.e[-1], wrench / K, rtol=0.03, atol=2e-5)
    np.testing.assert_allclose(r.F_ext[-1], wrench)


def test_passivity_energy_never_increases(arm, q_start):
    """Fixed reference, gravity compensated, no external force: kinetic plus spring energy decays."""
    ref = jaximp.hold(scenario.START, 1.5, 1e-3)
    K = np.array([300.0, 200, 400, 20, 20, 20])  # isotropic rotational stiffness: exact potential
    gains = jaximp.Gains(K=K, B=[20, 20, 20, 1, 1, 1])
    r = jaximp.simulate(
        arm, ref, gains, q0=q_start + 0.05, dq0=np.full(6, 0.3),
        law_config=jaximp.LawConfig(compensation="gravity"), actuator=jaximp.Actuator(saturation=None),
    ).numpy()
    m = arm.mj_model
    d = mujoco.MjData(m)
    M = np.zeros((6, 6))
    energy = []
    for q, dq, e in zip(r.q, r.dq, r.e.astype(float)):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        energy.append(0.5 * dq @ M @ dq + 0.5 * e[:3] @ (K[:3] * e[:3]) + 0.5 * K[3] * e[3:] @ e[3:])
    energy = np.array(energy)
    assert energy[-1] < 0.2 * energy[0]
    # Within float32 and semi-implicit Euler error, it never rises.
    assert np.max(np.diff(energy)) < 1e-4 * energy[0]


def test_chain_fast_path_equals_mjx(arm, x64):
    """The serial-chain engine against MJX over a whole run, both laws, in float64."""
    sc = scenario.default(arm, duration=0.2)
    q0 = jaximp.solve_ik(arm, scenario.START) + 0.02
    for law in ("jt", "full"):
        a = jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, dq0=np.full(6, 0.2), law=law, engine="mjx").numpy()
        b = jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, dq0=np.full(6, 0.2), law=law, engine="chain").numpy()
        for name in ("q", "dq", "ddq", "tau", "x", "dx", "cond_J"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-9, err_msg=f"{law} {name}")


def test_default_scenario_full_law_tracks_below_1mm_and_jt_reports(arm):
    sc = scenario.default(arm)
    full = jaximp.simulate(arm, sc.reference, sc.gains, law="full")
    jt = jaximp.simulate(arm, sc.reference, sc.gains, law="jt")
    assert float(metrics.rms_position_error(full)) < 1e-3
    assert not bool(full.diverged) and not bool(jt.diverged)
    # The J^T law without inertia compensation lags: a few millimetres, reported as is.
    assert 1e-3 < float(metrics.rms_position_error(jt)) < 5e-2
    assert full.q.shape == (5001, 6) and full.x.shape == (5001, 6) and full.F_ext.shape == (5001, 6)


def test_wall_contact_force_settles_at_F_d(arm):
    sc = scenario.wall(arm)
    # The J^T law leaves a slow, lightly damped sway after the move; the full law settles fast.
    for law, window, rtol in (("jt", 1500, 0.05), ("full", 1000, 0.01)):
        r = jaximp.simulate(arm, sc.reference, sc.gains, law=law, scene=sc.wall).numpy()
        # The table pushes up (+z) on the end effector with the force the arm presses down with.
        Fz = r.F_ext[-window:, 2]
        np.testing.assert_allclose(Fz, 10.0, rtol=rtol)
        assert np.all(np.abs(r.F_ext[-window:, :2]) < 1e-6)  # frictionless: normal force only
        assert np.max(np.abs(r.e[:, 0])) < 0.02  # still tracks along x


def test_diverging_run_is_flagged_and_finite(arm, q_start):
    gains = jaximp.Gains(K=[1e9] * 6, B=[1e-3] * 6)
    with pytest.warns(jaximp.SimulationWarning, match="diverged at step"):
        r = jaximp.simulate(arm, short_ref(), gains, q0=q_start, actuator=jaximp.Actuator(saturation=None)).numpy()
    assert bool(r.diverged) and 0 <= int(r.diverged_step) < len(r.time)
    for name in ("q", "dq", "ddq", "x", "dx", "tau", "e"):
        assert np.all(np.isfinite(getattr(r, name))), name
    assert "DIVERGED at step" in jaximp.health_check(r)


def test_delay_dead_zone_and_noise_in_the_loop(arm, q_start):
    ref = short_ref()
    gains = jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)
    delayed = jaximp.simulate(arm, ref, gains, q0=q_start, actuator=jaximp.Actuator(delay=4, dead_zone=0.5)).numpy()
    np.testing.assert_allclose(delayed.tau[:4], 0.0)
    assert np.all(np.abs(delayed.tau[4:, 1]) > 0)
    noisy = jaximp.Actuator(noise_q=1e-3, noise_dq=1e-2, seed=1)
    a = jaximp.simulate(arm, ref, gains, q0=q_start, actuator=noisy).numpy()
    b = jaximp.simulate(arm, ref, gains, q0=q_start, actuator=noisy).numpy()
    np.testing.assert_array_equal(a.q, b.q)  # deterministic for a seed
    clean = jaximp.simulate(arm, ref, gains, q0=q_start).numpy()
    assert not np.allclose(a.tau, clean.tau)


def test_vmap_and_grad_through_simulate(arm, q_start):
    ref = short_ref(0.1)
    base = jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)
    stacked = jaximp.Gains(K=np.array([scenario.K_DEFAULT]) * np.array([[1.0], [3.0], [10.0]]), B=[10, 10, 10, 1, 1, 1])

    run = jaximp.jit(jax.vmap(lambda g: metrics.rms_position_error(jaximp.simulate(arm, ref, g, q0=q_start))))
    errors = np.asarray(run(stacked))
    for i in range(3):
        alone = jaximp.Gains(K=stacked.K[i], B=stacked.B[i])
        np.testing.assert_allclose(errors[i], metrics.rms_position_error(jaximp.simulate(arm, ref, alone, q0=q_start)), rtol=1e-5)
    assert errors[0] > errors[2]  # stiffer tracks better

    loss = lambda g: metrics.rms_position_error(jaximp.simulate(arm, ref, g, q0=q_start))  # noqa: E731
    grads = jaximp.jit(jax.grad(loss))(base)
    assert np.all(np.isfinite(np.asarray(grads.K))) and np.all(np.isfinite(np.asarray(grads.B)))
    assert float(grads.K[0]) < 0  # stiffer along the move (x): less error


def test_runs_in_float64(arm, q_start, x64):
    r = jaximp.simulate(arm, short_ref(), jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT), q0=q_start)
    assert r.q.dtype == jnp.float64 and r.time.dtype == jnp.float64


def test_save_load_round_trip_and_bad_files(arm, q_start, tmp_path):
    r = jaximp.simulate(arm, short_ref(), jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT), q0=q_start).numpy()
    for suffix in (".npz", ".mat"):
        path = r.save(tmp_path / f"run{suffix}")
        back = jaximp.load_result(path)
        for name in ("time", "q", "dq", "ddq", "x", "dx", "F_ext", "tau", "e", "cond_J", "tau_limit"):
            np.testing.assert_allclose(getattr(back, name), getattr(r, name), err_msg=name)
        assert bool(back.diverged) == bool(r.diverged) and int(back.diverged_step) == int(r.diverged_step)
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporary files
    with pytest.raises(jaximp.ResultFileError, match="no result file at"):
        jaximp.load_result(tmp_path / "missing.npz")
    (tmp_path / "cut.npz").write_bytes((tmp_path / "run.npz").read_bytes()[:200])
    with pytest.raises(jaximp.ResultFileError, match="truncated or not a readable"):
        jaximp.load_result(tmp_path / "cut.npz")
    np.savez(tmp_path / "foreign.npz", q=np.zeros(3))
    with pytest.raises(jaximp.ResultFileError, match="is not a jaximp result"):
        jaximp.load_result(tmp_path / "foreign.npz")
    data = dict(np.load(tmp_path / "run.npz"))
    data["format_version"] = np.array(99)
    np.savez(tmp_path / "future.npz", **data)
    with pytest.raises(jaximp.ResultFileError, match="format version 99; this jaximp reads version 1"):
        jaximp.load_result(tmp_path / "future.npz")
    text = jaximp.health_check(r)
    assert "all signals agree in length" in text and "tau" in text


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(law="pd"), "unknown law 'pd'"),
        (dict(f_ext=np.zeros((10, 6))), "f_ext must have shape \\(T, 6\\) = \\(301, 6\\)"),
        (dict(q0=np.zeros(5)), "q0 must have shape \\(6,\\)"),
        (dict(q0=np.full(6, 3.5)), "q0 is outside the joint limits at \\['q1', 'q3', 'q4', 'q5'\\]"),
        (dict(dt=2e-3), "dt=0.002 differs from the reference's sample step"),
        (dict(scene="wall"), "scene must be a jaximp.Wall"),
        (dict(gains=jaximp.Gains(K=np.ones((2, 6)), B=np.ones((2, 6)))), "batch shape \\(2,\\): use jaximp.sweep"),
    ],
)
def test_simulate_bad_input(arm, kwargs, message):
    gains = kwargs.pop("gains", jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT))
    with pytest.raises(JaximpError, match=message):
        jaximp.simulate(arm, short_ref(), gains, **kwargs)


def test_unreachable_start_pose_is_reported(arm):
    ref = jaximp.quintic([2.0, 0, 0.5, 0, 0, 0], [2.2, 0, 0.5, 0, 0, 0], 0.1, 1e-3)
    with pytest.raises(jaximp.UnreachablePoseError, match="not reachable"):
        jaximp.simulate(arm, ref, jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT))


def test_reference_out_of_reach_is_reported(arm, q_start):
    """A reference that leaves the workspace after a reachable start runs, with a warning naming
    when; the arm's own error then only grows."""
    ref = jaximp.quintic(scenario.START, [3.0, 0, 0.5, 0, 0, 0], 0.2, 1e-3)
    with pytest.warns(jaximp.SimulationWarning, match=r"leaves puma560's reach during t = 0\.\d+-0\.200 s: it goes 3\.\d+ m"):
        jaximp.simulate(arm, ref, jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT), q0=q_start)


@pytest.mark.skipif(shutil.which("octave") is None, reason="GNU Octave is not installed")
def test_mat_file_loads_in_octave(arm, q_start, tmp_path):
    r = jaximp.simulate(arm, short_ref(), jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT), q0=q_start).numpy()
    path = r.save(tmp_path / "run.mat")
    script = (
        f"load('{path}'); printf('%d %d|%d %d|%d %d|%d %d|%d %d|%d %d|%s|%.9g\\n', size(time), size(q), size(dq), "
        "size(ddq), size(x), size(F_ext), format, q(end, 2));"
    )
    out = subprocess.run(["octave", "--no-gui", "--quiet", "--eval", script], capture_output=True, text=True, timeout=120)
    line = [s for s in out.stdout.splitlines() if "|" in s][0]
    sizes, fmt, q_last = line.rsplit("|", 2)[0], line.split("|")[-2], float(line.split("|")[-1])
    assert sizes == "301 1|301 6|301 6|301 6|301 6|301 6"
    assert fmt == "jaximp-result" and q_last == pytest.approx(float(r.q[-1, 1]), rel=1e-6)


def _joint_space_reference(arm, qa, qb, duration, dt=1e-3):
    """The end-effector poses (C MuJoCo forward kinematics) along a quintic joint-space move."""
    time = np.arange(round(duration / dt)) * dt
    s = time / time[-1]
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    pos, rot = [], []
    for q in qa + s[:, None] * (qb - qa):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos.append(d.site_xpos[arm.ee_site_id].copy())
        rot.append(d.site_xmat[arm.ee_site_id].reshape(3, 3).copy())
    return jaximp.from_arrays(time, np.array(pos), np.array(rot))


@pytest.mark.parametrize("joint, start, end", [(4, 0.25, -0.25), (2, np.radians(-110), np.radians(-65))], ids=["wrist", "elbow"])
def test_singularity_is_crossed_without_torque_blow_up_and_reported(arm, q_start, joint, start, end):
    """The reference passes through a singularity of the PUMA 560 halfway: the wrist (q5 = 0,
    joints 4 and 6 aligned) or the stretched elbow (q3 near -88 deg). The "full" law's damped least
    squares keeps the torques within the motor limits; the result reports the condition number,
    and a warning names the window."""
    qa, qb = q_start.copy(), q_start.copy()
    qa[joint], qb[joint] = start, end
    ref = _joint_space_reference(arm, qa, qb, 1.0)
    gains = jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)
    with pytest.warns(jaximp.SimulationWarning, match=r"ill-conditioned .* during t = 0\.\d+-0\.\d+ s") as record:
        r = jaximp.simulate(arm, ref, gains, q0=qa, law="full", actuator=jaximp.Actuator(saturation=None)).numpy()
    assert not r.diverged and np.all(np.isfinite(r.tau))
    assert np.max(np.abs(r.tau) / r.tau_limit) < 1.0
    assert r.cond_J.max() > 1e3 and r.cond_J[0] < 50
    (t0, t1), = jaximp.result.ill_conditioned_windows(r)
    assert t0 < 0.5 < t1 and t1 - t0 < 0.5
    assert str(t0)[:4] in str(record[0].message)
    assert "ill-conditioned Jacobian" in jaximp.health_check(r)


@pytest.fixture(scope="module")
def default_metrics_f32(arm, q_start):
    sc = scenario.default(arm)
    return {law: metrics.summary(jaximp.simulate(arm, sc.reference, sc.gains, q0=q_start, law=law)) for law in ("jt", "full")}


def test_float32_and_float64_agree_on_the_default_scenario(arm, q_start, default_metrics_f32, x64):
    """The stated precision of the default (float32) runs on the 5 s default scenario: "jt" metrics
    within 2e-4 relative of float64 (measured: <= 7e-5); with "full" the errors are micrometres,
    where float32 resolves about 1e-7 m, so they agree to 1e-6 m absolute, torques to 1e-6 relative."""
    sc = scenario.default(arm)
    for law, f32 in default_metrics_f32.items():
        f64 = metrics.summary(jaximp.simulate(arm, sc.reference, sc.gains, q0=q_start, law=law))
        for name, value in f64.items():
            if law == "jt" or "torque" in name or name == "saturation_fraction":
                np.testing.assert_allclose(f32[name], value, rtol=2e-4, atol=1e-30, err_msg=f"{law} {name}")
            else:
                np.testing.assert_allclose(f32[name], value, atol=1e-6, err_msg=f"{law} {name}")


def test_runs_are_deterministic_for_the_same_inputs_and_seed(arm, q_start):
    ref = short_ref()
    gains = jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)
    noisy = [jaximp.simulate(arm, ref, gains, q0=q_start, actuator=jaximp.Actuator(noise_q=1e-4, seed=seed)).numpy()
             for seed in (3, 3, 4)]
    np.testing.assert_array_equal(noisy[0].q, noisy[1].q)
    np.testing.assert_array_equal(noisy[0].tau, noisy[1].tau)
    assert not np.array_equal(noisy[0].q, noisy[2].q)
