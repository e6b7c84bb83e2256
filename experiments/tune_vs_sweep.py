"""Gradient tuning (`tune(method="gradient")`) against a dense grid sweep on the original's default 5 s scenario.

From K = diag(100, 100, 100, 10, 10, 10), B = diag(10, 10, 10, 1, 1, 1) with the "jt" law, tune
all 12 diagonal gains for 100 Adam steps (learning rate 2 on the bounded log-gains, cosine-decayed
to 0.04) on loss = RMS position error (mm) + 10 x the smooth torque-limit penalty, with every gain
kept in the box
K in [1, 1e4], B in [0.01, 1e3] by construction. Compare with the best point of a 32 x 32 grid over
the translational K and B scale factors in [0.1, 100] (the same box: up to K = 1e4 N/m and
B = 1e3 N s/m; 1024 rollouts, >10x the tuning's 100) under the same loss.

  python experiments/tune_vs_sweep.py [--quick]

Writes experiments/results/tune_vs_sweep.json, tune_loss.png, tune_gains.png, tune_before_after.png.
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import metrics, optim, param, plots, sampling, scenario  # noqa: E402
from jaximp.objectives import Objective  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402
from jaximp.tuning import tune  # noqa: E402

OUT = Path(__file__).parent / "results"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="1 s move, 10 steps, 8 x 8 grid")
    args = parser.parse_args()
    duration, steps, n_grid = (1.0, 10, 8) if args.quick else (scenario.DURATION, 100, 32)
    sc = scenario.default(duration=duration)
    objective = Objective(position=1.0, torque_limit=10.0)

    t = time.perf_counter()
    optimizer = optim.chain(optim.clip_by_global_norm(100.0), optim.adam(optim.cosine(2.0, steps, 0.02)))
    box = param.Diagonal(K_bounds=(1.0, 1e4), B_bounds=(0.01, 1e3))
    # One start, as the README's table was measured (tune's default runs 8).
    tuned = tune(sc, sc.gains, objective=objective, steps=steps, optimizer=optimizer, param=box, progress=True,
                 method="gradient", starts=1)
    tune_time = time.perf_counter() - t
    rms_before = float(metrics.rms_position_error(tuned.before))
    rms_after = float(metrics.rms_position_error(tuned.after))
    loss_after = float(objective(tuned.after, tuned.gains.F_d))

    factors = np.logspace(-1, 2, n_grid)
    K_settings = [np.r_[np.full(3, f * 100.0), np.full(3, 10.0)] for f in factors]
    B_settings = [np.r_[np.full(3, f * 10.0), np.full(3, 1.0)] for f in factors]
    grid = sampling.grid(K_settings, B_settings)
    t = time.perf_counter()
    table = sweep(sc.arm, sc.reference, grid, metrics=("rms_position_error", "torque_limit_penalty", "peak_torque"),
                  actuator=jaximp.Actuator(saturation="smooth"), progress=True)
    sweep_time = time.perf_counter() - t
    grid_loss = table.metrics["rms_position_error"] / 1e-3 + 10.0 * table.metrics["torque_limit_penalty"]
    grid_loss = np.where(table.diverged, np.inf, grid_loss)
    best = int(np.argmin(grid_loss))

    peak_frac = float(np.max(np.abs(tuned.after.tau) / tuned.after.tau_limit))
    summary = {
        "scenario": f"default, {duration} s, law jt, smooth saturation, gains box K [1, 1e4], B [0.01, 1e3]",
        "tune": {"loss_before": float(tuned.loss_history[0]), "loss_after": loss_after,
                 "rms_position_error_before_m": rms_before, "rms_position_error_after_m": rms_after,
                 "reduction": rms_before / rms_after, "rollouts": tuned.rollouts, "steps": tuned.steps,
                 "wall_time_s": tune_time, "peak_torque_over_limit": peak_frac,
                 "K": np.diag(tuned.gains.K).tolist() if tuned.gains.K.ndim == 2 else tuned.gains.K.tolist(),
                 "B": np.diag(tuned.gains.B).tolist() if tuned.gains.B.ndim == 2 else tuned.gains.B.tolist(),
                 "nonfinite_gradients": tuned.nonfinite_gradients},
        "grid": {"loss_best": float(grid_loss[best]), "rms_position_error_best_m": float(table.metrics["rms_position_error"][best]),
                 "rollouts": len(table), "wall_time_s": sweep_time, "diverged": int(table.diverged.sum()),
                 "best_K_scale": float(factors[best // n_grid]), "best_B_scale": float(factors[best % n_grid])},
    }
    OUT.mkdir(exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (OUT / f"tune_vs_sweep{suffix}.json").write_text(json.dumps(summary, indent=2) + "\n")
    for name, fig in (("tune_loss", plots.loss_curve(tuned)), ("tune_gains", plots.gain_history(tuned)),
                      ("tune_before_after", plots.before_after(tuned.before, tuned.after))):
        fig.savefig(OUT / f"{name}{suffix}.png", dpi=90)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
