"""The task library (`jaximp.tasks`) on the realistic plant: each task tuned by `jaximp.tune`'s
two methods under the same wall-clock budget (compilation included), then checked on held-out
draws it was not tuned on, and profiled along each of its 12 gains.

  python experiments/task_library.py [--budget 60] [--draws 4] [--held-out 8] [--tasks ...] [--methods ...]

For every task and method: the loss of the original gains and of the tuned ones on the training
draws and on the held-out draws; and, through the CMA-ES result, the loss along each gain scaled
by 1/8 ... 8 (`tasks.profile`), with where its minimum lies (interior: worse on both sides).
Writes experiments/results/task_library.json and task_library.png (the profiles).
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from jaximp import tasks  # noqa: E402

OUT = Path(__file__).parent / "results"
NAMES = [f"K{i}" for i in range(6)] + [f"B{i}" for i in range(6)]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per task and method, compilation included")
    parser.add_argument("--draws", type=int, default=4, help="training scenarios per task")
    parser.add_argument("--held-out", type=int, default=8, help="held-out scenarios per task")
    parser.add_argument("--tasks", nargs="+", choices=list(tasks.TASKS), default=list(tasks.TASKS))
    parser.add_argument("--methods", nargs="+", choices=["cmaes", "gradient"], default=["cmaes", "gradient"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows, profiles = [], {}
    for name in args.tasks:
        task = tasks.TASKS[name](draws=args.draws, held_out=args.held_out, seed=args.seed)
        start_train, start_test = task.evaluate(task.gains, held_out=False).mean(), task.evaluate(task.gains).mean()
        for method in args.methods:
            start = time.perf_counter()
            result = task.tune(method=method, steps=100_000, time_budget=args.budget, progress=False, seed=args.seed)
            elapsed = time.perf_counter() - start
            row = dict(task=name, method=method, budget_s=args.budget, steps=int(result.steps), elapsed_s=elapsed,
                       start_train=float(start_train), start_held_out=float(start_test),
                       tuned_train=float(task.evaluate(result.gains, held_out=False).mean()),
                       tuned_held_out=float(task.evaluate(result.gains).mean()),
                       K=np.asarray(result.gains.K).tolist(), B=np.asarray(result.gains.B).tolist())
            if method == args.methods[0]:
                losses = tasks.profile(task, result.gains)
                profiles[name] = losses.tolist()
                where = np.argmin(losses, axis=1)
                row["interior"] = {n: bool(0 < w < losses.shape[1] - 1) for n, w in zip(NAMES, where)}
            rows.append(row)
            print(f"{task.name:34s} {method:8s} {row['steps']:4d} steps in {elapsed:5.0f} s: train {start_train:8.3g} -> "
                  f"{row['tuned_train']:8.3g}, held out {start_test:8.3g} -> {row['tuned_held_out']:8.3g}", flush=True)
            if "interior" in row:
                print("    interior along: " + " ".join(n for n, ok in row["interior"].items() if ok)
                      + "; minimum at an end of 1/8 ... 8: " + (" ".join(n for n, ok in row["interior"].items() if not ok) or "none"))
    OUT.mkdir(exist_ok=True)
    factors = (0.125, 0.25, 0.5, 0.8, 1.0, 1.25, 2.0, 4.0, 8.0)
    (OUT / "task_library.json").write_text(json.dumps({"args": vars(args), "factors": factors, "runs": rows,
                                                       "profiles": profiles}, indent=2) + "\n")
    plot(profiles, factors, OUT / "task_library.png")


def plot(profiles, factors, path):
    """Each task's loss along each gain through its tuned gains (relative to the tuned loss)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(profiles), figsize=(4 * len(profiles), 3.6), squeeze=False)
    for ax, (name, losses) in zip(axes[0], profiles.items()):
        losses = np.asarray(losses)
        for i, label in enumerate(NAMES):
            ax.plot(factors, losses[i] / losses[i, factors.index(1.0)], "-" if i < 6 else "--", label=label)
        ax.set(xscale="log", yscale="log", xlabel="gain scale (through the tuned gains)", title=name)
        ticks = [f for f in factors if np.log2(f) == round(np.log2(f))]
        ax.set_xticks(ticks, [f"1/{1 / f:g}" if f < 1 else f"{f:g}" for f in ticks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    axes[0, 0].set_ylabel("loss / tuned loss")
    axes[0, -1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
