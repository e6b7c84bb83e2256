"""jaximp's process flags (``jaximp.compile.use_process_flags``: the fusion emitters off, the
rollout's loop compiled into one kernel) against XLA's defaults, each in a fresh process (XLA reads
its flags once): compile and run time of ``simulate`` (B = 1, the default scenario), of the forward
loss of a vmapped batch, and of its checkpointed gradient, at a few batch sizes, one JAX device.

  python -m benchmarks.process_flags [--T 1000] [--B 1 64 1024]

Prints the table with the ratios and writes benchmarks/results/process_flags.json.
"""

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax

import jaximp
from benchmarks.gradient import setup, timed
from jaximp import compile as _compile
from jaximp import scenario


def measure(T, batch_sizes):
    """The rows of this process: ``[{program, B, compile_s, run_s}]``."""
    rows = []
    sc = scenario.default(duration=T * 1e-3)
    q0 = jaximp.solve_ik(sc.arm, scenario.START)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = lambda: jax.block_until_ready(jaximp.simulate(sc.arm, sc.reference, sc.gains, q0=q0).q)  # noqa: E731
        run()
        first = time.perf_counter() - t0
        best = min(timed_once(run) for _ in range(5))
    rows.append({"program": "simulate", "B": 1, "compile_s": first - best, "run_s": best})
    for B in batch_sizes:
        gains, loss, _ = setup(T, B, "auto")
        programs = {"forward": jax.vmap(lambda g: loss(g, False))}
        if B <= 64:
            programs["gradient"] = jax.vmap(jax.grad(lambda g: loss(g, True)))
        for name, fn in programs.items():
            with _compile.staged_derivatives(_compile.stage_derivatives_for(B)):
                t0 = time.perf_counter()
                compiled = jax.jit(fn, compiler_options=_compile.CPU_COMPILER_OPTIONS).lower(gains).compile()
                compile_s = time.perf_counter() - t0
            rows.append({"program": name, "B": B, "compile_s": compile_s, "run_s": timed(compiled, gains)})
    return rows


def timed_once(run):
    t = time.perf_counter()
    run()
    return time.perf_counter() - t


def child(T, batch_sizes, flags):
    """:func:`measure` in a fresh process with ``XLA_FLAGS=flags``."""
    out = subprocess.run([sys.executable, "-m", "benchmarks.process_flags", "--child", "--T", str(T), "--B", *map(str, batch_sizes)],
                         env=dict(os.environ, XLA_FLAGS=flags), cwd=Path(__file__).parent.parent,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--T", type=int, default=1000)
    parser.add_argument("--B", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.T, args.B)))
        return
    flags = " ".join(_compile.PROCESS_FLAGS)
    default = child(args.T, args.B, "")
    flagged = child(args.T, args.B, flags)
    print(f"T = {args.T}, float32, one device; XLA defaults against jaximp's process flags ({flags})")
    print(f"{'program':<10}{'B':>6}{'run, default':>14}{'run, flags':>12}{'speed-up':>10}{'compile, default':>18}{'compile, flags':>16}")
    rows = []
    for d, f in zip(default, flagged):
        rows.append({"program": d["program"], "B": d["B"], "default": d, "flags": f})
        print(f"{d['program']:<10}{d['B']:>6}{d['run_s']:>13.4f}s{f['run_s']:>11.4f}s{d['run_s'] / f['run_s']:>9.2f}x"
              f"{d['compile_s']:>17.1f}s{f['compile_s']:>15.1f}s", flush=True)
    path = Path(__file__).parent / "results" / "process_flags.json"
    path.write_text(json.dumps({"T": args.T, "flags": list(_compile.PROCESS_FLAGS), "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
