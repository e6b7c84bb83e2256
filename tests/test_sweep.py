"""Sweeps: equal to single runs, chunking and sharding invariant, unstable settings flagged, files,
and a guard against the XLA fusion slowdown of vmapped steps."""

import re
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximp
from jaximp import JaximpError, metrics, rollout, sampling, scenario
from jaximp.engines import make_engine
from jaximp.simulate import cast_gains, make_config, prepare_inputs
from jaximp.sweeping import _compiled_chunk, load_sweep, sweep

DURATION = 0.3


@pytest.fixture(scope="session")
def arm():
    return scenario.default_arm()


@pytest.fixture(scope="session")
def setup(arm):
    ref = jaximp.quintic(scenario.START, scenario.END, DURATION, 1e-3)
    q0 = jaximp.solve_ik(arm, scenario.START)
    gains = sampling.scaled_grid(scenario.K_DEFAULT, scenario.B_DEFAULT, [0.3, 1.0, 3.0], [0.5, 2.0])
    return ref, q0, gains


def test_swept_setting_equals_simulate_and_chunking_is_invariant(arm, setup):
    ref, q0, gains = setup
    whole = sweep(arm, ref, gains, q0=q0, chunk=6)
    chunked = sweep(arm, ref, gains, q0=q0, chunk=4)  # 4 + 2 padded
    for name in whole.metrics:
        np.testing.assert_allclose(whole.metrics[name], chunked.metrics[name], rtol=1e-6, atol=1e-9)
    for i in (0, 5):
        alone = jaximp.simulate(arm, ref, jaximp.Gains(K=gains.K[i], B=gains.B[i]), q0=q0)
        np.testing.assert_allclose(whole.metrics["rms_position_error"][i], metrics.rms_position_error(alone), rtol=1e-5)
        np.testing.assert_allclose(whole.metrics["peak_torque"][i], metrics.peak_torque(alone), rtol=1e-5)
    assert whole.best() == int(np.argmin(whole.metrics["rms_position_error"]))


def test_unstable_and_absurd_gains_are_flagged_and_the_rest_unchanged(arm, setup):
    ref, q0, _ = setup
    K = np.array([scenario.K_DEFAULT, [1e9] * 6, scenario.K_DEFAULT, scenario.K_DEFAULT])
    B = np.array([scenario.B_DEFAULT, scenario.B_DEFAULT, [1e-9] * 6, [1e6] * 6])
    res = sweep(arm, ref, jaximp.Gains(K=K, B=B), q0=q0, actuator=jaximp.Actuator(saturation=None), chunk=4)
    assert res.diverged.tolist() == [False, True, False, True]
    assert np.all(res.diverged_step[[1, 3]] >= 0) and np.all(res.diverged_step[[0, 2]] == -1)
    for v in res.metrics.values():
        assert np.all(np.isfinite(v))
    alone = sweep(arm, ref, jaximp.Gains(K=K[:1].repeat(4, 0), B=B[:1].repeat(4, 0)), q0=q0, actuator=jaximp.Actuator(saturation=None), chunk=4)
    np.testing.assert_array_equal(res.metrics["rms_position_error"][0], alone.metrics["rms_position_error"][0])


def test_per_setting_scenarios_and_trajectories(arm, setup):
    ref, q0, gains = setup
    T = len(ref)
    f_ext = np.zeros((6, T, 6))
    f_ext[3, :, 2] = -20.0  # push one setting down
    res = sweep(arm, ref, gains, q0=np.tile(q0, (6, 1)), f_ext=f_ext, in_axes=("q0", "f_ext"), keep="trajectories", stride=10, chunk=6)
    assert res.trajectories.q.shape == (6, (T + 9) // 10, 6)
    np.testing.assert_allclose(res.trajectories.F_ext[3, :, 2], -20.0)
    plain = sweep(arm, ref, gains, q0=q0, chunk=6)
    assert res.metrics["rms_position_error"][3] > plain.metrics["rms_position_error"][3]
    np.testing.assert_allclose(res.metrics["rms_position_error"][2], plain.metrics["rms_position_error"][2], rtol=1e-6)


def test_save_csv_and_npz(arm, setup, tmp_path):
    ref, q0, gains = setup
    res = sweep(arm, ref, gains, q0=q0, chunk=6)
    res.save(tmp_path / "t.csv")
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0].startswith("K0,K1,") and "rms_position_error" in lines[0] and len(lines) == 7
    back = load_sweep(res.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(back.metrics["overshoot"], res.metrics["overshoot"])
    np.testing.assert_array_equal(back.gains.K, res.gains.K)
    with pytest.raises(jaximp.ResultFileError, match="is not a jaximp sweep"):
        np.savez(tmp_path / "other.npz", a=1)
        load_sweep(tmp_path / "other.npz")


def test_sampling_helpers():
    g = sampling.latin_hypercube(10, (1, 1000), (0.1, 100), seed=1)
    K = np.diagonal(g.K, axis1=1, axis2=2)
    assert g.K.shape == (10, 6, 6) and np.all((K >= 1) & (K <= 1000))
    # Each of the 10 strata of the log range is hit exactly once per axis.
    strata = np.floor(np.log(K / 1) / np.log(1000) * 10).astype(int)
    assert all(sorted(strata[:, i]) == list(range(10)) for i in range(6))
    r = sampling.random(5, (1, 10), (1, 10), seed=0)
    assert r.B.shape == (5, 6, 6)
    z = sampling.damping_ratio_grid(scenario.K_DEFAULT, [1.0, 4.0], [0.5, 1.0], mass=[2.0] * 6)
    np.testing.assert_allclose(np.diag(z.B[1]), 2 * 1.0 * np.sqrt(np.array(scenario.K_DEFAULT) * 2.0))
    with pytest.raises(JaximpError, match="K_range must be a positive"):
        sampling.random(3, (-1, 10), (1, 2))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(gains=jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)), "one leading batch axis"),
        (dict(in_axes=("wall",)), "in_axes may name"),
        (dict(in_axes=("payload",)), "payload holds one mass per setting"),
        (dict(in_axes=("payload",), payload=[1.0, -1.0, 0, 0, 0, 0]), "payload must be 6 finite masses >= 0"),
        (dict(in_axes=("scene",), scene=[jaximp.Wall()] * 2), "needs 6 walls, one per setting"),
        (dict(in_axes=("scene",), scene=[1, 2]), "sequence of jaximp.Wall, one per setting"),
        (dict(save_to="sweep.csv"), "save_to must be a .npz path"),
        (dict(metrics=("rms_error",)), "unknown metrics \\['rms_error'\\]"),
        (dict(in_axes=("f_ext",)), "f_ext is named in in_axes, so it needs a leading axis of 6"),
        (dict(keep="all"), "keep must be 'metrics' or 'trajectories'"),
    ],
)
def test_sweep_bad_input(arm, setup, kwargs, message):
    ref, q0, gains = setup
    gains = kwargs.pop("gains", gains)
    with pytest.raises(JaximpError, match=message):
        sweep(arm, ref, gains, q0=q0, **kwargs)


def test_vmapped_step_cost_scales_with_batch(arm, setup):
    """Regression guard for XLA CPU fusion blow-ups. Measured here: with jaximp's compiler options
    a vmapped control step costs 0.12x per setting at B=64 what it costs at B=1; compiled with
    plain jax.jit (fusion emitters on) every setting costs 7x more and batching gains nothing
    (1.16x). Batching must at least halve the per-setting cost."""
    ref, q0, _ = setup
    engine = make_engine(arm, 1e-3, None, "mjx")
    config = rollout.SimConfig()
    gains = cast_gains(jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT))
    rest = jnp.asarray(arm.home, jnp.float32)
    sample = (jnp.asarray(ref.position[0], jnp.float32), jnp.asarray(ref.rotation[0], jnp.float32), jnp.zeros(6), jnp.zeros(6))

    def one(q):
        carry = rollout.initial_carry(engine, config, q, jnp.zeros(6))
        return engine.dq(rollout.step(engine, config, jax.random.PRNGKey(0), rest, gains, carry, (0, sample, jnp.zeros(6)))[0].state)

    def per_setting_seconds(B):
        fn = jaximp.jit(jax.vmap(one))
        qs = jnp.tile(jnp.asarray(q0, jnp.float32), (B, 1))
        jax.block_until_ready(fn(qs))
        best = np.inf
        for _ in range(20):
            t = time.perf_counter()
            jax.block_until_ready(fn(qs))
            best = min(best, time.perf_counter() - t)
        return best / B

    assert per_setting_seconds(64) < 0.5 * per_setting_seconds(1)


@pytest.mark.parametrize("law", ["jt", "full"])
def test_compiled_sweep_computes_the_chain_once_per_step(arm, setup, law):
    """The fast path's guard, on the compiled program rather than a clock: every joint's sine and
    cosine appear once (one vectorised op each) in the sweep's whole program. When XLA's CPU fusion
    copied the unrolled chain into each consumer, the same program held 208 sines (law "jt") and
    the sweep ran 7x slower."""
    ref, q0, _ = setup
    config = make_config(law=law)
    r, q, dq, f, dt = prepare_inputs(arm, ref, q0, None, None, None)
    fn = _compiled_chunk(arm, dt, config, ("rms_position_error",), "metrics", 10, False, (), 1, False)
    g = cast_gains(sampling.random(8, (50, 500), (5, 50), seed=0))
    hlo = fn.lower(r, g, jnp.asarray(q), jnp.asarray(dq), jnp.asarray(f)).compile().as_text()
    assert len(re.findall(r" sine\(", hlo)) == 1 and len(re.findall(r" cosine\(", hlo)) == 1
    assert len(re.findall(r" conditional\(", hlo)) >= arm.mj_model.nbody  # each body staged


def test_sharded_sweep_equals_unsharded(tmp_path):
    """Two host devices in a fresh process (the device count is fixed when JAX starts)."""
    script = textwrap.dedent(
        """
        import jax
        jax.config.update("jax_num_cpu_devices", 2)
        import numpy as np
        import jaximp
        from jaximp import sampling, scenario
        from jaximp.sweeping import sweep
        assert len(jax.devices()) == 2
        arm = scenario.default_arm()
        ref = jaximp.quintic(scenario.START, scenario.END, 0.2, 1e-3)
        q0 = jaximp.solve_ik(arm, scenario.START)
        g = sampling.scaled_grid(scenario.K_DEFAULT, scenario.B_DEFAULT, [0.3, 1.0, 3.0], [0.5, 2.0])
        a = sweep(arm, ref, g, q0=q0, devices=2, chunk=6)
        b = sweep(arm, ref, g, q0=q0, devices=1, chunk=6)
        for k in a.metrics:
            np.testing.assert_allclose(a.metrics[k], b.metrics[k], rtol=1e-6, atol=1e-9)
        print("SHARDED_OK")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert "SHARDED_OK" in out.stdout, out.stderr[-3000:]


def test_killed_sweep_resumes_to_the_uninterrupted_table(arm, setup, tmp_path):
    """A sweep killed (SIGKILL) after two of its three chunks keeps them in its save_to file;
    the same call then runs only the last chunk, and the table equals an uninterrupted run's."""
    path = tmp_path / "sweep.npz"
    script = textwrap.dedent(
        f"""
        import os, signal
        import jaximp
        from jaximp import sampling, scenario
        from jaximp.sweeping import sweep
        arm = scenario.default_arm()
        ref = jaximp.quintic(scenario.START, scenario.END, {DURATION}, 1e-3)
        q0 = jaximp.solve_ik(arm, scenario.START)
        g = sampling.scaled_grid(scenario.K_DEFAULT, scenario.B_DEFAULT, [0.3, 1.0, 3.0], [0.5, 2.0])
        def kill_after_two_chunks(done, total):
            if done == 4:
                os.kill(os.getpid(), signal.SIGKILL)
        sweep(arm, ref, g, q0=q0, chunk=2, save_to={str(path)!r}, progress=kill_after_two_chunks)
        print("NOT_KILLED")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert out.returncode == -9 and "NOT_KILLED" not in out.stdout, out.stderr[-3000:]
    ref, q0, gains = setup
    partial = load_sweep(path)
    assert len(partial) == 4

    calls = []
    resumed = sweep(arm, ref, gains, q0=q0, chunk=2, save_to=path, progress=lambda done, total: calls.append(done))
    assert calls == [6]
    whole = sweep(arm, ref, gains, q0=q0, chunk=2)
    for name in whole.metrics:
        np.testing.assert_array_equal(resumed.metrics[name], whole.metrics[name])
        np.testing.assert_array_equal(load_sweep(path).metrics[name], whole.metrics[name])
    np.testing.assert_array_equal(resumed.diverged_step, whole.diverged_step)

    other = sampling.scaled_grid(scenario.K_DEFAULT, scenario.B_DEFAULT, [0.3, 1.0, 3.0], [0.5, 2.5])
    with pytest.raises(JaximpError, match="holds a different sweep"):
        sweep(arm, ref, other, q0=q0, chunk=2, save_to=path)


def test_per_setting_payloads_equal_runs_with_the_payload_in_the_model(arm, setup):
    """payload=(B,) masses sweep one model whose payload body's mass differs per setting (on the
    fast path); each equals MJX's simulate on jaximp.with_payload(arm, m), and 0 kg the bare arm."""
    ref, q0, _ = setup
    masses = np.array([0.0, 1.0, 4.0])
    gains = jaximp.Gains(K=np.tile(scenario.K_DEFAULT, (3, 1)), B=np.tile(scenario.B_DEFAULT, (3, 1)))
    res = sweep(arm, ref, gains, q0=q0, payload=masses, in_axes=("payload",), keep="trajectories", stride=1)
    one = jaximp.Gains(K=scenario.K_DEFAULT, B=scenario.B_DEFAULT)
    for i, m in enumerate(masses):
        loaded = jaximp.with_payload(arm, m) if m > 0 else arm
        alone = jaximp.simulate(loaded, ref, one, q0=q0, engine="mjx")
        np.testing.assert_allclose(res.trajectories.q[i], alone.q, atol=2e-5)
        np.testing.assert_allclose(res.trajectories.tau[i], alone.tau, rtol=1e-4, atol=1e-3)
    assert res.metrics["peak_torque"][2] > res.metrics["peak_torque"][0] + 10  # 4 kg is felt
    with pytest.raises(JaximpError, match="payload holds one mass per setting"):
        sweep(arm, ref, gains, q0=q0, payload=masses)


@pytest.mark.parametrize("engine", ["auto", "mjx"])
def test_per_setting_walls_equal_runs_with_each_wall(arm, engine):
    """Three tables (1 cm apart, of different stiffness, one tilted) in one sweep (in_axes
    "scene") reproduce simulate with each table alone, on both engines; walls differing in
    friction are refused."""
    sc = scenario.wall(arm, duration=0.1, settle=0.0)
    low = sc.wall
    high = jaximp.Wall(point=np.add(low.point, (0, 0, 0.01)), normal=low.normal, solref=(0.02, 1.0))
    tilted = jaximp.Wall(point=low.point, normal=(0.0, 0.2, 1.0))
    walls = [low, high, tilted]
    gains = jaximp.Gains(K=np.tile(scenario.K_DEFAULT, (3, 1)), B=np.tile(scenario.B_DEFAULT, (3, 1)),
                         F_d=np.tile(sc.gains.F_d, (3, 1)))
    res = sweep(arm, sc.reference, gains, q0=sc.q0, scene=walls, in_axes=("scene",), keep="trajectories", stride=1,
                engine=engine)
    for i, wall in enumerate(walls):
        alone = jaximp.simulate(arm, sc.reference, sc.gains, q0=sc.q0, scene=wall, engine=engine)
        # float32 contact transients: batched and single programs round differently (~1e-3 N)
        np.testing.assert_allclose(res.trajectories.F_ext[i], alone.F_ext, rtol=2e-3, atol=1e-2)
    assert not np.allclose(res.trajectories.F_ext[0], res.trajectories.F_ext[1], atol=0.1)
    assert not np.allclose(res.trajectories.F_ext[0], res.trajectories.F_ext[2], atol=0.1)
    rough = jaximp.Wall(point=low.point, friction=0.5)
    with pytest.raises(JaximpError, match="may only differ in point, normal and solref"):
        sweep(arm, sc.reference, gains, q0=sc.q0, scene=[low, rough, high], in_axes=("scene",), engine=engine)


def test_sweep_across_processes_with_jax_distributed(arm, setup):
    """The README's multi-host recipe with two local processes: each initialises jax.distributed,
    sweeps every second setting on its own devices, and the union equals one process's sweep."""
    import json
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    script = textwrap.dedent(
        f"""
        import json, sys
        import jax
        jax.distributed.initialize(coordinator_address="localhost:{port}", num_processes=2, process_id=int(sys.argv[1]))
        import jaximp
        from jaximp import sampling, scenario
        from jaximp.sweeping import sweep
        arm = scenario.default_arm()
        ref = jaximp.quintic(scenario.START, scenario.END, {DURATION}, 1e-3)
        q0 = jaximp.solve_ik(arm, scenario.START)
        g = sampling.scaled_grid(scenario.K_DEFAULT, scenario.B_DEFAULT, [0.3, 1.0, 3.0], [0.5, 2.0])
        mine = jax.tree_util.tree_map(lambda a: a[jax.process_index()::jax.process_count()], g)
        print("RESULT", json.dumps(sweep(arm, ref, mine, q0=q0).metrics["rms_position_error"].tolist()))
        """
    )
    procs = [subprocess.Popen([sys.executable, "-c", script, str(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    parts = []
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
        parts.append(json.loads(out.split("RESULT", 1)[1]))
    ref, q0, gains = setup
    whole = sweep(arm, ref, gains, q0=q0).metrics["rms_position_error"]
    np.testing.assert_allclose(whole[0::2], parts[0], rtol=1e-6)
    np.testing.assert_allclose(whole[1::2], parts[1], rtol=1e-6)


@pytest.mark.parametrize("devices", [1, 2])
def test_no_law_engine_or_device_count_hangs(devices):
    """Every law on both engines, B = 512, in a fresh process with ``devices`` host devices and a
    time limit. Sharded over two devices, law "full" used to hang (LAPACK custom calls in the
    step); the laws now call none."""
    script = textwrap.dedent(
        f"""
        import jax
        jax.config.update("jax_num_cpu_devices", {devices})
        import numpy as np
        import jaximp
        from jaximp import sampling, scenario
        arm = scenario.default_arm()
        ref = jaximp.quintic(scenario.START, scenario.END, 0.01, 1e-3)
        q0 = jaximp.solve_ik(arm, scenario.START)
        g = sampling.random(512, (50, 500), (5, 50), seed=0)
        for law in ("jt", "full"):
            for engine in ("chain", "mjx"):
                table = jaximp.sweep(arm, ref, g, q0=q0, law=law, engine=engine, devices={devices})
                assert np.all(np.isfinite(table.metrics["rms_position_error"]))
                print("DONE", law, engine, flush=True)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=420)
    assert out.stdout.count("DONE") == 4, out.stdout + out.stderr[-3000:]
