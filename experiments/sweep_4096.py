"""4096 K x B settings of the original's default 5 s scenario in one sweep: heatmaps of RMS error,
peak torque and the stable region, and the Pareto front of error vs effort.

  python experiments/sweep_4096.py [--quick]

K and B scale the translational diagonals of the default gains (100 N/m, 10 N s/m) over 64 x 64
log-spaced factors in [0.1, 1000]; rotational gains stay at the defaults. Writes
experiments/results/sweep_4096.json, sweep_4096.csv, sweep_heatmap.png and sweep_pareto.png.
"""

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from jaximp import plots, sampling, scenario  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="1 s move, 16 x 16 settings")
    args = parser.parse_args()
    n, duration = (16, 1.0) if args.quick else (64, scenario.DURATION)
    sc = scenario.default(duration=duration)
    factors = np.logspace(-1, 3, n)
    K = [np.r_[np.full(3, 100.0 * f), np.full(3, 10.0)] for f in factors]
    B = [np.r_[np.full(3, 10.0 * f), np.full(3, 1.0)] for f in factors]
    table = sweep(sc.arm, sc.reference, sampling.grid(K, B), progress=True)
    best = table.best("rms_position_error")
    summary = {
        "settings": len(table), "steps": len(sc.reference), "wall_time_s": table.wall_time,
        "steps_per_s": len(table) * len(sc.reference) / table.wall_time, "devices": len(jax.devices()),
        "diverged": int(table.diverged.sum()),
        "best": {"K_scale": float(factors[best // n]), "B_scale": float(factors[best % n]),
                 "rms_position_error_m": float(table.metrics["rms_position_error"][best]),
                 "peak_torque_Nm": float(table.metrics["peak_torque"][best])},
    }
    near = int(np.argmin(np.abs(np.log(factors))))
    summary["near_default"] = {"K_scale": float(factors[near]), "B_scale": float(factors[near]),
                               "rms_position_error_m": float(table.metrics["rms_position_error"][near * n + near])}
    OUT.mkdir(exist_ok=True)
    suffix = "_quick" if args.quick else ""
    table.save(OUT / f"sweep_4096{suffix}.csv")
    (OUT / f"sweep_4096{suffix}.json").write_text(json.dumps(summary, indent=2) + "\n")
    plots.sweep_heatmaps(table, factors, factors).savefig(OUT / f"sweep_heatmap{suffix}.png", dpi=90)
    plots.pareto_front(table).savefig(OUT / f"sweep_pareto{suffix}.png", dpi=90)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
