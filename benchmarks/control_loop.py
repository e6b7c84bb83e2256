"""Env-steps/s of jaximp's full control loop (impedance law + physics) against C MuJoCo, in one
process started with two JAX CPU devices (as C MuJoCo gets two threads).

  python -m benchmarks.control_loop [--T 1000] [--B 1 64 1024 4096] [--precisions f32 f64] [--laws jt full]
                                    [--scenes free wall friction friction_wall]

Rows: jaximp ``sweep`` (laws "jt" and "full", default scenario, one chunk per call, sharded over the devices)
for each batch size and precision: run time of a compiled call, compile time (first call minus a
compiled call), XLA's temporary memory for the program. Baselines: ``mujoco.rollout`` with 2
threads (open loop, physics only, same model and steps) and a Python ``mj_step`` loop with the same
law in NumPy. Scene "wall": the wall scenario (pressing on a table along the move) on the fast
path (frictionless, with friction 0.5, and with a payload and table per setting) and on MJX,
against ``mujoco.rollout`` of the same (frictionless) contact model (MuJoCo's default solver,
gravity-holding torques plus a push into the table). Scene "friction": the free move on the PUMA 560
with its published joint friction (``load_arm("puma560", friction=True)``: Coulomb as MuJoCo's
frictionloss constraints, and viscous damping) on the fast path and on MJX, against
``mujoco.rollout`` of the same model. Scene "friction_wall": that arm in the wall scenario (joint
friction and contact in one solve), likewise. Writes benchmarks/results/control_loop.json, keeping
the rows of scenes not run.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import jaximp  # noqa: E402
from jaximp import engines, sampling, scenario  # noqa: E402
from jaximp.sweeping import _compiled_chunk, sweep  # noqa: E402


def jaximp_row(arm, ref, q0, B, T, law, wall=None, engine="auto", per_setting=False):
    """B = 1: one jitted rollout (``simulate``); larger B: a sharded ``sweep`` in one chunk.
    ``per_setting``: every setting with its own payload (0-2 kg) and table (+-5 mm, stiffness)."""
    gains = sampling.random(B, (50, 500), (5, 50), seed=0)
    if wall is not None:  # press on the table with the wall scenario's force
        gains = jaximp.Gains(K=gains.K, B=gains.B, F_d=np.tile([0, 0, -scenario.WALL_FORCE, 0, 0, 0], (B, 1)))
    kw = dict(q0=q0, law=law, scene=wall, engine=engine)
    if per_setting:
        rng = np.random.default_rng(0)
        walls = [jaximp.Wall(point=np.add(wall.point, (0, 0, dz)), normal=wall.normal, solref=(tc, 1.0), friction=wall.friction)
                 for dz, tc in zip(rng.uniform(-5e-3, 5e-3, B), rng.uniform(0.005, 0.02, B))]
        kw.update(scene=walls, payload=rng.uniform(0.0, 2.0, B), in_axes=("payload", "scene"))
    if B == 1:
        one = jaximp.Gains(K=gains.K[0], B=gains.B[0], F_d=gains.F_d[0])
        run = lambda: jax.block_until_ready(jaximp.simulate(arm, ref, one, **kw).q)  # noqa: E731
    else:
        run = lambda: sweep(arm, ref, gains, chunk=B, metrics=("rms_position_error", "peak_torque"), **kw)  # noqa: E731
    t = time.perf_counter()
    run()
    first = time.perf_counter() - t
    best = np.inf
    for _ in range(2 if B * T >= 1e6 else 5):
        t = time.perf_counter()
        res = run()
        best = min(best, time.perf_counter() - t)
    return {"B": B, "T": T, "time_s": best, "steps_per_s": B * T / best, "compile_s": max(first - best, 0.0),
            "diverged": int(np.sum(res.diverged)) if B > 1 else 0}


def temp_bytes(arm, ref, q0, B, law):
    """XLA's temporary buffer size for the sweep chunk program of batch B."""
    import jax.numpy as jnp

    from jaximp.simulate import cast_gains, make_config, prepare_inputs

    config = make_config(law=law)
    r, q, dq, f, dt = prepare_inputs(arm, ref, q0, None, None, None)
    devices = len(jax.devices()) if B % len(jax.devices()) == 0 else 1
    fn = _compiled_chunk(arm, dt, config, ("rms_position_error", "peak_torque"), "metrics", 10, False, (), devices,
                         bool(jax.config.jax_enable_x64))
    g = cast_gains(sampling.random(B, (50, 500), (5, 50), seed=0))
    return int(fn.lower(r, g, jnp.asarray(q), jnp.asarray(dq), jnp.asarray(f)).compile().memory_analysis().temp_size_in_bytes)


def c_rollout_row(arm, q0, B, T, wall=None):
    """Open loop, gravity-holding torques, MuJoCo's default solver for the constraints (joint
    friction; with a wall, its contact model and a push of the wall scenario's force into it)."""
    if wall is not None:
        arm = jaximp.scene.contact_arm(arm, wall)
    m = engines.sim_model(arm, 1e-3, has_contact=wall is not None)
    defaults = mujoco.MjModel.from_xml_string("<mujoco/>").opt
    m.opt.iterations, m.opt.ls_iterations = defaults.iterations, defaults.ls_iterations
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    states = np.tile(state, (B, 1))
    tau = d.qfrc_bias.copy()
    if wall is not None:
        J = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, J, None, arm.ee_site_id)
        tau -= J.T @ (scenario.WALL_FORCE * np.asarray(wall.normal))
    control = np.tile(arm.dof_to_ctrl() @ tau, (B, T, 1))
    datas = [mujoco.MjData(m) for _ in range(2)]
    with mj_rollout.Rollout(nthread=2) as r:
        r.rollout(m, datas, states, control)
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            r.rollout(m, datas, states, control)
            best = min(best, time.perf_counter() - t)
    return {"B": B, "T": T, "time_s": best, "steps_per_s": B * T / best}


def python_loop_row(arm, ref, q0, T):
    """The same J^T impedance law in NumPy around mj_step, one rollout."""
    m = engines.sim_model(arm, 1e-3, has_contact=False)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    K, Bd = np.array(scenario.K_DEFAULT), np.array(scenario.B_DEFAULT)
    J = np.zeros((6, m.nv))
    limit = arm.torque_limit
    t = time.perf_counter()
    for k in range(T):
        mujoco.mj_forward(m, d)
        mujoco.mj_jacSite(m, d, J[:3], J[3:], arm.ee_site_id)
        R = d.site_xmat[arm.ee_site_id].reshape(3, 3)
        e = np.concatenate([ref.position[k] - d.site_xpos[arm.ee_site_id], Rotation.from_matrix(ref.rotation[k] @ R.T).as_rotvec()])
        de = ref.velocity[k] - J @ d.qvel
        d.ctrl[:] = np.clip(J.T @ (K * e + Bd * de) + d.qfrc_bias, -limit, limit)
        mujoco.mj_step(m, d)
    elapsed = time.perf_counter() - t
    return {"B": 1, "T": T, "time_s": elapsed, "steps_per_s": T / elapsed}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--T", type=int, default=1000)
    parser.add_argument("--B", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--precisions", nargs="+", default=["f32", "f64"])
    parser.add_argument("--laws", nargs="+", default=["jt", "full"])
    parser.add_argument("--scenes", nargs="+", default=["free", "wall", "friction", "friction_wall"])
    args = parser.parse_args()
    arm = scenario.default_arm()
    ref = jaximp.quintic(scenario.START, scenario.END, (args.T - 1) * 1e-3, 1e-3)
    q0 = jaximp.solve_ik(arm, scenario.START)
    T = len(ref)

    rows = []
    if "free" in args.scenes:
        for law in args.laws:
            for precision in args.precisions:
                jax.config.update("jax_enable_x64", precision == "f64")
                for B in args.B:
                    row = jaximp_row(arm, ref, q0, B, T, law)
                    row.update(law=law, precision=precision, scene="free", engine="chain",
                               temp_MB=temp_bytes(arm, ref, q0, B, law) / 1e6)
                    rows.append(row)
                    print(f"jaximp {law} {precision} B={B:<5} {row['steps_per_s']:>12,.0f} steps/s  compile {row['compile_s']:.1f} s  temp {row['temp_MB']:.1f} MB", flush=True)
    wall_sc = scenario.wall(arm, duration=(args.T - 1) * 1e-3, settle=0.0)
    wall_q0 = jaximp.solve_ik(arm, np.asarray(wall_sc.reference.position[0]), np.asarray(wall_sc.reference.rotation[0]))
    if "wall" in args.scenes:
        rough = dataclasses.replace(wall_sc.wall, friction=0.5)
        variants = [("chain", "", wall_sc.wall, False), ("chain", " friction", rough, False),
                    ("chain", " per-setting", wall_sc.wall, True), ("mjx", "", wall_sc.wall, False)]
        for precision in args.precisions:
            jax.config.update("jax_enable_x64", precision == "f64")
            for engine, variant, wall, per_setting in variants:
                for B in args.B:
                    if (engine == "mjx" and B > 1024) or (per_setting and B == 1):
                        continue  # MJX: minutes per call, the ratio is clear at 1024
                    row = jaximp_row(arm, wall_sc.reference, wall_q0, B, T, "jt", wall=wall, engine=engine, per_setting=per_setting)
                    row.update(law="jt", precision=precision, scene="wall", engine=engine + variant)
                    rows.append(row)
                    print(f"jaximp wall {engine}{variant} {precision} B={B:<5} {row['steps_per_s']:>12,.0f} steps/s  compile {row['compile_s']:.1f} s", flush=True)
    rough_arm = jaximp.load_arm("puma560", friction=True)
    rough_scenes = {"friction": (ref, q0, None), "friction_wall": (wall_sc.reference, wall_q0, wall_sc.wall)}
    for name in [n for n in rough_scenes if n in args.scenes]:
        reference, start, wall = rough_scenes[name]
        for precision in args.precisions:
            jax.config.update("jax_enable_x64", precision == "f64")
            for engine in ("chain", "mjx"):
                for B in args.B:
                    if engine == "mjx" and B > 1024:
                        continue
                    row = jaximp_row(rough_arm, reference, start, B, T, "jt", wall=wall, engine=engine)
                    row.update(law="jt", precision=precision, scene=name, engine=engine)
                    rows.append(row)
                    print(f"jaximp {name} {engine} {precision} B={B:<5} {row['steps_per_s']:>12,.0f} steps/s  compile {row['compile_s']:.1f} s", flush=True)
    jax.config.update("jax_enable_x64", False)
    batch_sizes = sorted({b for b in args.B if b >= 64} | {1024, 4096})
    baselines = [dict(c_rollout_row(arm, q0, B, T), scene="free") for B in batch_sizes]
    if "wall" in args.scenes:
        baselines += [dict(c_rollout_row(arm, wall_q0, B, T, wall_sc.wall), scene="wall") for B in batch_sizes]
    for name in [n for n in rough_scenes if n in args.scenes]:
        baselines += [dict(c_rollout_row(rough_arm, rough_scenes[name][1], B, T, rough_scenes[name][2]), scene=name) for B in batch_sizes]
    loop = python_loop_row(arm, ref, q0, T)

    print(f"\nT = {T} steps, {len(jax.devices())} JAX CPU devices, C MuJoCo {mujoco.__version__} rollout with 2 threads")
    print(f"{'engine':<40}{'B':>6}{'steps/s':>14}{'vs mujoco.rollout':>20}")
    c_by = {(r["scene"], r["B"]): r["steps_per_s"] for r in baselines}
    for r in rows:
        ratio = r["steps_per_s"] / c_by.get((r["scene"], r["B"]), float("nan"))
        name = f"jaximp {r['law']} + physics {r['precision']}" + ("" if r["scene"] == "free" else f" {r['scene']} {r['engine']}")
        print(f"{name:<40}{r['B']:>6}{r['steps_per_s']:>14,.0f}{ratio:>20.2f}")
    for r in baselines:
        print(f"{'mujoco.rollout physics only ' + r['scene']:<40}{r['B']:>6}{r['steps_per_s']:>14,.0f}{1.0:>20.2f}")
    print(f"{'python mj_step loop + law':<40}{1:>6}{loop['steps_per_s']:>14,.0f}")
    free = [r for r in rows if r["scene"] == "free"]
    jt = {(r["precision"], r["B"]): r["steps_per_s"] for r in free if r["law"] == "jt"}
    for r in free:
        if r["law"] == "full" and (r["precision"], r["B"]) in jt:
            print(f"full / jt, {r['precision']} B={r['B']}: {r['steps_per_s'] / jt[(r['precision'], r['B'])]:.2f}")
    for r in rows:
        if r["scene"] == "wall" and (r["precision"], r["B"]) in jt:
            print(f"wall {r['engine']} / free jt, {r['precision']} B={r['B']}: {r['steps_per_s'] / jt[(r['precision'], r['B'])]:.2f}")
    mjx = {(r["scene"], r["precision"], r["B"]): r["steps_per_s"] for r in rows if r["scene"] in rough_scenes and r["engine"] == "mjx"}
    for r in rows:
        if r["engine"] == "chain" and (r["scene"], r["precision"], r["B"]) in mjx:
            print(f"{r['scene']} chain / mjx, {r['precision']} B={r['B']}: {r['steps_per_s'] / mjx[(r['scene'], r['precision'], r['B'])]:.2f}")
    b1 = [r for r in free if r["B"] == 1 and r["precision"] == "f32" and r["law"] == "jt"]
    if b1:
        print(f"\njaximp B=1 f32 / python loop: {b1[0]['steps_per_s'] / loop['steps_per_s']:.2f}x")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    path = out / "control_loop.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    kept = lambda old, run: [r for r in old if r["scene"] not in run]  # noqa: E731
    path.write_text(json.dumps({"jaximp": kept(saved.get("jaximp", []), args.scenes) + rows,
                                "mujoco_rollout": kept(saved.get("mujoco_rollout", []), args.scenes)
                                + [r for r in baselines if r["scene"] in args.scenes],
                                "python_loop": loop if "free" in args.scenes else saved.get("python_loop", loop)}, indent=2) + "\n")


if __name__ == "__main__":
    main()
