"""`jaximp.tune` (its default, CMA-ES) against the dense grid one would run by hand, on the default
5 s move on the realistic plant.

The problem is the tuning benchmark's default one (benchmarks/tuning.py): `Actuator.realistic`,
loss = RMS position error (mm) + RMS orientation error (deg) + 10 x the torque-limit penalty, all
12 diagonal gains in K in [1, 1e5], B in [0.01, 1e4], from the original's K = (100, 100, 100, 10,
10, 10), B = (10, 10, 10, 1, 1, 1). The grid scales every stiffness by one factor and every damping
by another, n x n log-spaced factors (K x [1, 1e3], B x [0.1, 1e3], inside the same box), scored
by `jaximp.evaluate` as `tune` scores its candidates. Both are timed with compilation; the tuner's
best loss is also read at the grid's wall time.

  python experiments/tune_vs_sweep.py [--budget 120] [--grid 32] [--quick]

Writes experiments/results/tune_vs_sweep.json, tune_loss.png, tune_gains.png,
tune_before_after.png (`--quick`: a 1 s move, an 8 x 8 grid, 20 s, files with the suffix _quick).
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import metrics, param, plots, scenario  # noqa: E402
from jaximp.objectives import Objective  # noqa: E402

OUT = Path(__file__).parent / "results"
OBJECTIVE = Objective(position=1.0, orientation=1.0, torque_limit=10.0)
BOX = param.Diagonal(K_bounds=(1.0, 1e5), B_bounds=(0.01, 1e4))
K_FACTORS, B_FACTORS = (1.0, 1e3), (0.1, 1e3)
CHUNK = 256  # grid settings per batch of rollouts, as many as one CMA-ES generation


def grid_search(sc, actuator, n):
    """Every (K factor, B factor) pair scored; ``(losses (n, n), K factors, B factors)``."""
    k, b = np.logspace(*np.log10(K_FACTORS), n), np.logspace(*np.log10(B_FACTORS), n)
    K0, B0 = np.asarray(sc.gains.K, float), np.asarray(sc.gains.B, float)
    K, B = np.repeat(k, n)[:, None] * K0, np.tile(b, n)[:, None] * B0
    F_d = np.tile(np.asarray(sc.gains.F_d, float), (n * n, 1))
    losses = np.concatenate([
        jaximp.evaluate(sc, jaximp.Gains(K=K[i:i + CHUNK], B=B[i:i + CHUNK], F_d=F_d[i:i + CHUNK]),
                        objective=OBJECTIVE, actuator=actuator)[:, 0]
        for i in range(0, n * n, CHUNK)])
    return np.where(np.isfinite(losses), losses, np.inf).reshape(n, n), k, b


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=120.0, help="tuning seconds, compilation included")
    parser.add_argument("--grid", type=int, default=32, help="factors per axis of the grid")
    parser.add_argument("--quick", action="store_true", help="1 s move, 8 x 8 grid, 20 s")
    args = parser.parse_args()
    duration, n, budget = (1.0, 8, 20.0) if args.quick else (scenario.DURATION, args.grid, args.budget)
    sc = scenario.default(duration=duration)
    actuator = jaximp.Actuator.realistic(sc.arm)
    start_loss = float(jaximp.evaluate(sc, sc.gains, objective=OBJECTIVE, actuator=actuator)[0])

    t = time.perf_counter()
    losses, k, b = grid_search(sc, actuator, n)
    grid_time = time.perf_counter() - t
    i, j = np.unravel_index(np.argmin(losses), losses.shape)
    grid_gains = jaximp.Gains(K=k[i] * np.asarray(sc.gains.K), B=b[j] * np.asarray(sc.gains.B), F_d=sc.gains.F_d)
    grid_run = jaximp.simulate(sc.arm, sc.reference, grid_gains, actuator=actuator)

    curve, t = [], time.perf_counter()
    tuned = jaximp.tune(sc, sc.gains, objective=OBJECTIVE, actuator=actuator, param=BOX, steps=100_000,
                        time_budget=budget, progress=lambda step, steps, best: curve.append((time.perf_counter() - t, best)))
    tune_time = time.perf_counter() - t
    at_grid_time = min([best for s, best in curve if s <= grid_time], default=None)

    def summary_of(run, gains):
        return {"rms_position_error_m": float(metrics.rms_position_error(run)),
                "rms_orientation_error_deg": float(np.degrees(metrics.rms_orientation_error(run))),
                "peak_torque_over_limit": float(np.max(np.abs(run.tau) / run.tau_limit)),
                "K": np.asarray(gains.K, float).tolist(), "B": np.asarray(gains.B, float).tolist()}

    summary = {
        "problem": f"default {duration} s move, Actuator.realistic, loss = RMS position (mm) + RMS orientation (deg) "
                   "+ 10 x torque-limit penalty, 12 diagonal gains in K [1, 1e5], B [0.01, 1e4]",
        "initial": {"loss": start_loss, **summary_of(tuned.before, sc.gains)},
        "tune": {"method": tuned.method, "loss": float(tuned.loss_history.min()), "generations": tuned.steps,
                 "rollouts": tuned.rollouts, "wall_time_s": tune_time, "budget_s": budget,
                 "loss_at_grid_wall_time": at_grid_time, **summary_of(tuned.after, tuned.gains)},
        "grid": {"loss": float(losses[i, j]), "rollouts": n * n, "wall_time_s": grid_time,
                 "diverged_or_unscored": int(np.sum(~np.isfinite(losses))), "best_K_scale": float(k[i]),
                 "best_B_scale": float(b[j]), "interior": bool(0 < i < n - 1 and 0 < j < n - 1),
                 **summary_of(grid_run, grid_gains)},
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
