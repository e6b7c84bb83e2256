"""The original package's two scenarios on the PUMA 560, with its six standard figures each.

  python experiments/original_scenarios.py [--quick]

"default": the 5 s free-space quintic move with K = diag(100, 100, 100, 10, 10, 10),
B = diag(10, 10, 10, 1, 1, 1), laws "jt" (the original's) and "full". "wall": the same move along a
table 2 cm lower while pressing down with F_d = 10 N, then 2 s holding the end pose. Writes the six
figures and the 3D path of each run ("jt") to experiments/results/<scenario>/ and the metrics of
every run to experiments/results/original_scenarios.json.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import jaximp
from jaximp import metrics, plots, scenario

OUT = Path(__file__).parent / "results"


def contact_metrics(result, gains, settle_steps):
    """Normal-force tracking: RMS force error over the run and the mean normal force while holding."""
    return {"contact_force_rms_error_N": float(metrics.contact_force_rms_error(result, gains.F_d)),
            "normal_force_hold_N": float(np.mean(np.asarray(result.F_ext)[-settle_steps:, 2]))}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="1 s moves, 0.5 s hold")
    args = parser.parse_args()
    duration, settle = (1.0, 0.5) if args.quick else (scenario.DURATION, scenario.WALL_SETTLE)
    suffix = "_quick" if args.quick else ""
    scenes = {"default": scenario.default(duration=duration), "wall": scenario.wall(duration=duration, settle=settle)}
    summary = {}
    for name, sc in scenes.items():
        for law in ("jt", "full"):
            t = time.perf_counter()
            result = jaximp.simulate(sc.arm, sc.reference, sc.gains, law=law, scene=sc.wall, q0=sc.q0)
            row = {"wall_time_s": time.perf_counter() - t, "diverged": bool(result.diverged), **metrics.summary(result)}
            if sc.wall is not None:
                row.update(contact_metrics(result, sc.gains, int(round(settle / scenario.DT))))
            summary[f"{name}/{law}"] = row
            if law == "jt":
                plots.save_standard_figures(result, sc.gains, OUT / f"{name}{suffix}", dpi=72)
    OUT.mkdir(exist_ok=True)
    (OUT / f"original_scenarios{suffix}.json").write_text(json.dumps(summary, indent=2) + "\n")
    for key, row in summary.items():
        extra = f", normal force while holding {row['normal_force_hold_N']:.2f} N" if "normal_force_hold_N" in row else ""
        print(f"{key:13s} RMS position error {1e3 * row['rms_position_error']:.4f} mm, "
              f"peak torque {row['peak_torque']:.1f} N m{extra}")


if __name__ == "__main__":
    main()
