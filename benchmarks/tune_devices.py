"""Time per ``tune`` step with its (start, scenario) rows on one device and sharded over two, in
one process started with two JAX CPU devices.

  python -m benchmarks.tune_devices [--T 500] [--starts 64] [--scenarios 4] [--steps 5]

Default scenario (PUMA 560, f32), ``starts`` initial gains x ``scenarios`` copies of the move
with shifted start poses. Prints the time per step after compilation (the first step's time minus
that is the compile time) and the ratio; writes benchmarks/results/tune_devices.json. ``tune``'s
default shards only from 64 rows per device, where this ratio passes 1.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import scenario  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--T", type=int, default=500)
    parser.add_argument("--starts", type=int, default=64)
    parser.add_argument("--scenarios", type=int, default=4)
    parser.add_argument("--steps", type=int, default=5)
    args = parser.parse_args()
    base = scenario.default(duration=args.T * 1e-3)
    q0 = jaximp.solve_ik(base.arm, scenario.START)
    scenarios = [dataclasses.replace(base, q0=q0 + 0.01 * i) for i in range(args.scenarios)]
    scale = np.geomspace(0.5, 2.0, args.starts)[:, None]
    starts = jaximp.Gains(K=np.asarray(scenario.K_DEFAULT) * scale, B=np.asarray(scenario.B_DEFAULT) * scale)
    rows = []
    for devices in (1, 2):
        stamps = []
        jaximp.tune(scenarios, starts, method="gradient", steps=args.steps, devices=devices, progress=lambda *_: stamps.append(time.perf_counter()))
        per_step = float(np.median(np.diff(stamps)))
        rows.append({"devices": devices, "step_s": per_step, "rows": args.starts * args.scenarios, "T": args.T})
        print(f"devices {devices}: {per_step:.3f} s per step ({args.starts} starts x {args.scenarios} scenarios, T = {args.T})", flush=True)
    print(f"two devices / one: {rows[0]['step_s'] / rows[1]['step_s']:.2f}x faster")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "tune_devices.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
