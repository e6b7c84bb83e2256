"""The default 5 s scenario under the realistic plant (`Actuator.realistic`): a K x B sweep shows a
stability boundary and an interior optimum, where the ideal plant only rewards stiffer gains.

  python experiments/realistic_plant.py [--quick]

Every stiffness and every damping of the original's gains are scaled by factors in [1, 1e4] (K)
and [0.1, 3162] (B), 24 x 24 log-spaced. Three sweeps: the ideal plant (the original's blocks,
hard clipping); the realistic plant (1 period of delay, 16-bit encoder, 50 Hz velocity filter,
0.5 ms motor lag, smooth saturation, the PUMA's published joint friction); and the realistic plant
without saturation, where the unstable settings diverge instead of settling into a limit cycle
at the torque limits, which draws the stability boundary. Writes
experiments/results/realistic_plant.json, realistic_plant_heatmap.png and
realistic_plant_stability.png.
"""

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from jaximp import Actuator, plots, sampling, scenario  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"


def best_of(table, k_factors, b_factors, allowed):
    """The allowed setting with the least RMS position error, and whether it is inside the grid."""
    error = np.where(allowed, table.metrics["rms_position_error"], np.inf)
    best = int(np.argmin(error))
    i, j = divmod(best, len(b_factors))
    return {"K_scale": float(k_factors[i]), "B_scale": float(b_factors[j]), "rms_position_error_mm": float(error[best] * 1e3),
            "rms_orientation_error_rad": float(table.metrics["rms_orientation_error"][best]),
            "peak_torque_Nm": float(table.metrics["peak_torque"][best]),
            "saturation_fraction": float(table.metrics["saturation_fraction"][best]),
            "interior": bool(0 < i < len(k_factors) - 1 and 0 < j < len(b_factors) - 1)}


def summary(table, k_factors, b_factors):
    stable = ~np.asarray(table.diverged)
    return {
        "best": best_of(table, k_factors, b_factors, stable),
        # Settings that never touch the torque limits: unstable ones chatter there instead of diverging.
        "best_off_the_limits": best_of(table, k_factors, b_factors, stable & (table.metrics["saturation_fraction"] == 0)),
        "diverged": int(np.sum(table.diverged)),
        "touching_the_limits": int(np.sum(stable & (table.metrics["saturation_fraction"] > 0))),
        "settings": len(table),
        "wall_time_s": table.wall_time,
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="1 s move, 8 x 8 settings")
    args = parser.parse_args()
    n, duration = (8, 1.0) if args.quick else (24, scenario.DURATION)
    sc = scenario.default(duration=duration)
    k_factors, b_factors = np.logspace(0, 4, n), np.logspace(-1, 3.5, n)
    grid = sampling.scaled_grid(sc.gains.K, sc.gains.B, k_factors, b_factors)
    realistic = Actuator.realistic(sc.arm)
    plants = {"ideal": Actuator(), "realistic": realistic, "realistic_unsaturated": Actuator.realistic(sc.arm, saturation=None)}
    results, tables = {}, {}
    for name, actuator in plants.items():
        tables[name] = sweep(sc.arm, sc.reference, grid, actuator=actuator, progress=True)
        results[name] = summary(tables[name], k_factors, b_factors)
        print(name, json.dumps(results[name]))
    OUT.mkdir(exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (OUT / f"realistic_plant{suffix}.json").write_text(json.dumps({"plant": str(realistic), "results": results}, indent=2) + "\n")
    plots.sweep_heatmaps(tables["realistic"], k_factors, b_factors).savefig(OUT / f"realistic_plant_heatmap{suffix}.png", dpi=80)
    plots.sweep_heatmaps(tables["realistic_unsaturated"], k_factors, b_factors).savefig(OUT / f"realistic_plant_stability{suffix}.png", dpi=80)


if __name__ == "__main__":
    main()
