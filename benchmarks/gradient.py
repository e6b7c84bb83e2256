"""Time of one gradient of a rollout loss relative to one forward rollout, and peak memory of
reverse mode with and without checkpointing, measured in one process; then the JAX idioms a user
writes with ``simulate`` inside (time to the first result, mostly compilation, and a second call).

  python -m benchmarks.gradient [--T 5000] [--B 1 64] [--idiom-T 300] [--precisions f32 f64] [--idioms-only]

Prints tables and writes benchmarks/results/gradient.json. Memory is XLA's own accounting of the
compiled program (temporary buffers), read with ``compiled.memory_analysis()``. The idioms run
twice: in this process, and in a fresh one under jaximp's process flags
(``jaximp.compile.PROCESS_FLAGS``; XLA reads its flags once, at start), where every ``jax.jit``
compiles as ``jaximp.jit`` does.
"""

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaximp
from jaximp import compile as _compile
from jaximp import metrics, rollout, scenario
from jaximp.engines import make_engine
from jaximp.simulate import cast_gains, make_config, prepare_inputs


def timed(fn, *args, repeat=3):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--T", type=int, default=5000)
    parser.add_argument("--B", type=int, nargs="+", default=[1, 64], help="settings vmapped in one call (one table each)")
    parser.add_argument("--engine", choices=["auto", "mjx", "chain"], default="auto")
    parser.add_argument("--idiom-T", type=int, default=300, help="steps of the run in the idiom rows")
    parser.add_argument("--precisions", nargs="+", default=["f32", "f64"])
    parser.add_argument("--idioms-only", action="store_true", help="only the idiom table (the file's other rows are kept)")
    parser.add_argument("--idioms-json", action="store_true", help=argparse.SUPPRESS)  # the child process's mode
    args = parser.parse_args()
    if args.idioms_json:
        print(json.dumps(idioms(args.idiom_T)))
        return
    path = Path(__file__).parent / "results" / "gradient.json"
    saved = json.loads(path.read_text()) if args.idioms_only and path.exists() else {}
    results = saved.get("runs", [])
    if not args.idioms_only:
        for precision in args.precisions:
            jax.config.update("jax_enable_x64", precision == "f64")
            results += [dict(measure(args.T, B, args.engine), precision=precision) for B in args.B]
        jax.config.update("jax_enable_x64", False)
    rows = idioms(args.idiom_T)
    flagged = idioms_with_process_flags(args.idiom_T)
    print(f"\n{f'idiom, T = {args.idiom_T}, float32 (s)':<36}{'first call':>15}{'later call':>12}"
          f"{'flags: first':>18}{'later':>8}")
    for row, other in zip(rows, flagged):
        row.update(flags_first_s=other["first_s"], flags_later_s=other["later_s"])
        print(f"{row['idiom']:<36}{row['first_s']:>15.1f}{row['later_s']:>12.3f}{row['flags_first_s']:>18.1f}"
              f"{row['flags_later_s']:>8.3f}", flush=True)
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps({"T": saved.get("T", args.T), "runs": results, "idioms": rows}, indent=2) + "\n")


def idioms(T):
    """Each idiom on ``loss(s)``: mean squared position error of ``simulate`` (PUMA 560, T steps,
    f32) with gains ``K0 s[0]``, ``B0 s[1]``; each idiom is a fresh function, so it compiles."""
    arm = scenario.default_arm()
    ref = jaximp.quintic(scenario.START, scenario.END, (T - 1) * 1e-3, 1e-3)
    q0 = jaximp.solve_ik(arm, scenario.START)
    K0, B0 = np.array(scenario.K_DEFAULT), np.array(scenario.B_DEFAULT)

    def loss(s):
        r = jaximp.simulate(arm, ref, jaximp.Gains(K=K0 * s[0], B=B0 * s[1]), q0=q0)
        return jax.numpy.mean(jax.numpy.sum(r.e[:, :3] ** 2, -1))

    s = jax.numpy.array([1.0, 1.0])
    forms = {
        "jaximp.jit(jax.grad(loss))": lambda: jaximp.jit(jax.grad(loss)),
        "jax.jit(jax.grad(loss))": lambda: jax.jit(jax.grad(loss)),
        "jax.grad(loss)": lambda: jax.grad(loss),
        "jax.jit(jax.value_and_grad(loss))": lambda: jax.jit(jax.value_and_grad(loss)),
        "jax.jit(jax.jacfwd(loss))": lambda: jax.jit(jax.jacfwd(loss)),
        "jax.jit(jax.vmap(jax.grad(loss)))": lambda: jax.jit(jax.vmap(jax.grad(loss))),
    }
    rows = []
    for name, make in forms.items():
        fn = make()
        x = jax.numpy.stack([s, s]) if "vmap" in name else s
        t = time.perf_counter()
        jax.block_until_ready(fn(x))
        first = time.perf_counter() - t
        rows.append({"idiom": name, "first_s": first, "later_s": timed(fn, x)})
    return rows


def idioms_with_process_flags(T):
    """:func:`idioms` in a fresh process under jaximp's process flags."""
    flags = " ".join(_compile.PROCESS_FLAGS)
    out = subprocess.run([sys.executable, "-m", "benchmarks.gradient", "--idioms-json", "--idiom-T", str(T)],
                         env=dict(os.environ, XLA_FLAGS=flags), cwd=Path(__file__).parent.parent,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def setup(T, B, engine_name):
    """``(gains, loss, engine)``: B copies of the default gains and ``loss(g, checkpoint[, engine])``,
    the RMS position error of one row's T-step rollout of the default scenario."""
    sc = scenario.default(duration=T * 1e-3)
    config = make_config(actuator=jaximp.Actuator(saturation="smooth"))
    ref, q0, dq0, f_ext, dt = prepare_inputs(sc.arm, sc.reference, None, None, None, None)
    engine = make_engine(sc.arm, dt, None, engine_name)
    gains = cast_gains(jaximp.Gains(K=np.tile(scenario.K_DEFAULT, (B, 1)), B=np.tile(scenario.B_DEFAULT, (B, 1))))

    def loss(g, checkpoint, engine=engine):
        r = rollout.rollout(engine, config, ref, g, q0, dq0, f_ext, checkpoint=checkpoint)
        return metrics.rms_position_error(r)

    return gains, loss, engine


def measure(T, B, engine_name):
    gains, loss, engine = setup(T, B, engine_name)
    forward = jax.vmap(lambda g: loss(g, False))
    rows = {}
    fwd = _compile.jit(forward)
    t0 = time.perf_counter()
    lowered = jax.jit(forward, compiler_options=_compile.CPU_COMPILER_OPTIONS).lower(gains)
    fwd_mem = lowered.compile().memory_analysis().temp_size_in_bytes
    rows["forward"] = {"time_s": timed(fwd, gains), "temp_bytes": int(fwd_mem), "compile_s": time.perf_counter() - t0}
    # Derivatives staged (the form plain jax.jit gets, and tune's from 48 rows per device) and
    # not (jaximp.jit's default): the before and after of choosing by batch size. The serial
    # chain's derivative by its bodies' motion, and (rows "_operations") by its operations.
    variants = [(False, False, True), (True, True, True), (True, False, True)]
    if hasattr(engine, "kinematic_derivative"):
        variants += [(True, True, False), (True, False, False)]
    for ckpt, stage, kinematic in variants:
        eng = dataclasses.replace(engine, kinematic_derivative=kinematic) if not kinematic else engine
        grad = jax.vmap(jax.grad(lambda g: loss(g, ckpt, eng)))
        t0 = time.perf_counter()
        with _compile.staged_derivatives(stage):
            compiled = jax.jit(grad, compiler_options=_compile.CPU_COMPILER_OPTIONS).lower(gains).compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis().temp_size_in_bytes
        name = f"gradient{'_checkpoint' if ckpt else ''}{'_staged' if stage else ''}{'' if kinematic else '_operations'}"
        rows[name] = {"time_s": timed(compiled, gains), "temp_bytes": int(mem), "compile_s": compile_s}
    f = rows["forward"]
    print(f"T = {T}, B = {B}, {'float64' if jax.config.jax_enable_x64 else 'float32'}, engine {type(engine).__name__}, {jax.devices()[0].platform}")
    print(f"{'program':<42}{'time (s)':>10}{'x forward':>11}{'temp MB':>10}{'x forward':>11}{'compile (s)':>13}")
    for name, r in rows.items():
        print(f"{name:<42}{r['time_s']:>10.3f}{r['time_s'] / f['time_s']:>11.2f}{r['temp_bytes'] / 1e6:>10.1f}"
              f"{r['temp_bytes'] / max(f['temp_bytes'], 1):>11.2f}{r['compile_s']:>13.1f}", flush=True)
    return {"B": B, "rows": rows}


if __name__ == "__main__":
    main()
