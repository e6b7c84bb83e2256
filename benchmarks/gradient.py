"""Time of one gradient of a rollout loss relative to one forward rollout, and peak memory of
reverse mode with and without checkpointing, measured in one process.

  python -m benchmarks.gradient [--T 5000] [--B 1 64]

Prints a table and writes benchmarks/results/gradient.json. Memory is XLA's own accounting of the
compiled program (temporary buffers), read with ``compiled.memory_analysis()``.
"""

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

import jaximp
from jaximp import compile as _compile
from jaximp import metrics, rollout, scenario
from jaximp.engine import make_engine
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
    args = parser.parse_args()
    results = [measure(args.T, B, args.engine) for B in args.B]
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "gradient.json").write_text(json.dumps({"T": args.T, "runs": results}, indent=2) + "\n")


def measure(T, B, engine_name):
    sc = scenario.default(duration=T * 1e-3)
    arm = sc.arm
    config = make_config(actuator=jaximp.Actuator(saturation="smooth"))
    ref, q0, dq0, f_ext, dt = prepare_inputs(arm, sc.reference, None, None, None, None)
    engine = make_engine(arm, dt, None, engine_name)
    gains = cast_gains(jaximp.Gains(K=np.tile(scenario.K_DEFAULT, (B, 1)), B=np.tile(scenario.B_DEFAULT, (B, 1))))

    def loss(g, checkpoint):
        r = rollout.rollout(engine, config, ref, g, q0, dq0, f_ext, checkpoint=checkpoint)
        return metrics.rms_position_error(r)

    forward = jax.vmap(lambda g: loss(g, False))
    rows = {}
    fwd = _compile.jit(forward)
    t0 = time.perf_counter()
    lowered = jax.jit(forward, compiler_options=_compile.CPU_COMPILER_OPTIONS).lower(gains)
    fwd_mem = lowered.compile().memory_analysis().temp_size_in_bytes
    rows["forward"] = {"time_s": timed(fwd, gains), "temp_bytes": int(fwd_mem), "compile_s": time.perf_counter() - t0}
    for ckpt in (False, True):
        grad = jax.vmap(jax.grad(lambda g: loss(g, ckpt)))
        t0 = time.perf_counter()
        compiled = jax.jit(grad, compiler_options=_compile.CPU_COMPILER_OPTIONS).lower(gains).compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis().temp_size_in_bytes
        rows[f"gradient{'_checkpoint' if ckpt else ''}"] = {"time_s": timed(compiled, gains), "temp_bytes": int(mem), "compile_s": compile_s}
    f = rows["forward"]
    print(f"T = {T}, B = {B}, float32, engine {type(engine).__name__}, {jax.devices()[0].platform}")
    print(f"{'program':<22}{'time (s)':>10}{'x forward':>11}{'temp MB':>10}{'x forward':>11}{'compile (s)':>13}")
    for name, r in rows.items():
        print(f"{name:<22}{r['time_s']:>10.3f}{r['time_s'] / f['time_s']:>11.2f}{r['temp_bytes'] / 1e6:>10.1f}"
              f"{r['temp_bytes'] / max(f['temp_bytes'], 1):>11.2f}{r['compile_s']:>13.1f}", flush=True)
    return {"B": B, "rows": rows}


if __name__ == "__main__":
    main()
