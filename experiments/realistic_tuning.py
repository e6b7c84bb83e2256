"""Gradient tuning against CMA-ES and random search on the realistic plant, each under the same
wall-clock budget (compilation included), on the same loss.

  python experiments/realistic_tuning.py [--budget 60] [--gains diagonal|full]

Default 5 s scenario, law "jt", `Actuator.realistic(arm)`; loss = RMS position error (mm) + RMS
orientation error (deg) + 10 x the torque-limit penalty (+1e4 if the run diverged), from the
original's gains. The gains:
- ``diagonal`` (12 parameters): K in [1, 1e5], B in [0.01, 1e4] (log scale); CMA-ES in the unit
  box of log-gains (sigma 0.2), random search by Latin-hypercube batches of 256;
- ``full`` (42 parameters): SPD K and B through their Cholesky factors (`param.Cholesky`, K >= 1,
  B >= 0.01); CMA-ES on the 42 factor parameters (sigma 0.5), random search by batches of 256
  normal draws (standard deviation 0.5) around the initial factors.
Methods: `jaximp.tune` with its defaults (the parameterisation above); CMA-ES (`cmaes`, the
optional `baselines` extra, population 64, each generation one `sweep`); random search through
`sweep`. Writes experiments/results/realistic_tuning[_full].json (best loss against elapsed time
per method) and the same as a .png figure.
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402
from cmaes import CMA  # noqa: E402

import jaximp  # noqa: E402
from jaximp import Actuator, param, sampling, scenario  # noqa: E402
from jaximp.objectives import Objective  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"
K_BOX, B_BOX = (1.0, 1e5), (0.01, 1e4)
OBJECTIVE = Objective(position=1.0, orientation=1.0, torque_limit=10.0)
METRICS = ("rms_position_error", "rms_orientation_error", "torque_limit_penalty")
POPULATION, BATCH = 64, 256


class Budget(Exception):
    pass


def loss_of(table):
    """The objective's value per setting, from a sweep's metrics (the same terms as OBJECTIVE)."""
    m = table.metrics
    return (m["rms_position_error"] / 1e-3 + m["rms_orientation_error"] / (np.pi / 180) + 10 * m["torque_limit_penalty"]
            + OBJECTIVE.divergence * table.diverged)


class DiagonalGains:
    """12 diagonal gains as a point of the unit box of log-gains."""

    param = param.Diagonal(K_bounds=K_BOX, B_bounds=B_BOX)
    sigma = 0.2
    lo = np.log(np.r_[[K_BOX[0]] * 6, [B_BOX[0]] * 6])
    hi = np.log(np.r_[[K_BOX[1]] * 6, [B_BOX[1]] * 6])

    def __init__(self, gains0):
        self.x0 = (np.log(np.r_[np.asarray(gains0.K), np.asarray(gains0.B)]) - self.lo) / (self.hi - self.lo)
        self.bounds = np.tile([0.0, 1.0], (len(self.x0), 1))

    def gains(self, xs):
        g = np.exp(self.lo + np.clip(xs, 0, 1) * (self.hi - self.lo))
        return jaximp.Gains(K=g[:, :6], B=g[:, 6:])

    def random(self, seed):
        return sampling.latin_hypercube(BATCH, K_BOX, B_BOX, seed=seed)


class FullGains:
    """SPD K and B as the 42 parameters of their Cholesky factors (param.Cholesky)."""

    param = param.Cholesky()
    sigma = 0.5
    bounds = None

    def __init__(self, gains0):
        leaves, self.treedef = jax.tree_util.tree_flatten(self.param.init(gains0))
        self.sizes = [np.size(a) for a in leaves]
        self.x0 = np.concatenate([np.ravel(a) for a in leaves])
        self.F_d = np.asarray(gains0.F_d)

    def gains(self, xs):
        parts = np.split(np.asarray(xs, np.float32), np.cumsum(self.sizes)[:-1], axis=1)
        theta = jax.tree_util.tree_unflatten(self.treedef, list(parts))
        g = jax.vmap(lambda th: self.param.gains(th, self.F_d))(theta)
        return jaximp.Gains(K=np.asarray(g.K, float), B=np.asarray(g.B, float))

    def random(self, seed):
        return self.gains(self.x0 + 0.5 * np.random.default_rng(seed).normal(size=(BATCH, len(self.x0))))


def run_tune(sc, actuator, budget, problem):
    curve, start = [], time.perf_counter()

    def progress(step, steps, best):
        curve.append((time.perf_counter() - start, best))
        if curve[-1][0] > budget:
            raise Budget

    try:
        jaximp.tune(sc, sc.gains, objective=OBJECTIVE, steps=200, actuator=actuator, param=problem.param, progress=progress)
    except Budget:
        pass
    return curve


def run_cma(sc, actuator, budget, problem):
    curve, start, best = [], time.perf_counter(), np.inf
    es = CMA(mean=problem.x0, sigma=problem.sigma, bounds=problem.bounds, population_size=POPULATION, seed=0)
    while time.perf_counter() - start < budget:
        xs = np.array([es.ask() for _ in range(es.population_size)])
        values = loss_of(sweep(sc.arm, sc.reference, problem.gains(xs), actuator=actuator, metrics=METRICS))
        es.tell(list(zip(xs, values)))
        best = min(best, float(values.min()))
        curve.append((time.perf_counter() - start, best))
    return curve


def run_random(sc, actuator, budget, problem):
    curve, start, best, seed = [], time.perf_counter(), np.inf, 0
    while time.perf_counter() - start < budget:
        values = loss_of(sweep(sc.arm, sc.reference, problem.random(seed), actuator=actuator, metrics=METRICS))
        best = min(best, float(values.min()))
        curve.append((time.perf_counter() - start, best))
        seed += 1
    return curve


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per method, compilation included")
    parser.add_argument("--gains", choices=["diagonal", "full"], default="diagonal",
                        help="12 diagonal gains, or full SPD K and B (42 Cholesky parameters)")
    args = parser.parse_args()
    sc = scenario.default()
    actuator = Actuator.realistic(sc.arm)
    problem = (DiagonalGains if args.gains == "diagonal" else FullGains)(sc.gains)
    curves = {name: fn(sc, actuator, args.budget, problem) for name, fn in
              (("tune (defaults)", run_tune), ("CMA-ES via sweep", run_cma), ("random search via sweep", run_random))}
    marks = [args.budget / 4, args.budget / 2, args.budget]
    print(f"{args.gains} gains ({len(problem.x0)} parameters); best loss by elapsed time (budget {args.budget:g} s): "
          + ", ".join(f"{t:g} s" for t in marks))
    for name, curve in curves.items():
        at = [min([b for t, b in curve if t <= mark], default=np.inf) for mark in marks]
        print(f"{name:26s}" + "".join(f"{v:>12.4g}" for v in at))
    # Time each method took to reach the best loss the derivative-free methods reached.
    target = min(min(b for _, b in curves[name]) for name in ("CMA-ES via sweep", "random search via sweep"))
    for name, curve in curves.items():
        reached = [t for t, b in curve if b <= target]
        print(f"  {name} reached {target:.4g} after " + (f"{reached[0]:.1f} s" if reached else "never, within the budget"))
    OUT.mkdir(exist_ok=True)
    stem = "realistic_tuning" + ("" if args.gains == "diagonal" else "_full")
    (OUT / f"{stem}.json").write_text(json.dumps({"budget_s": args.budget, "gains": args.gains, "curves": curves}, indent=2) + "\n")
    plot(curves, args.budget, OUT / f"{stem}.png", f"Tuning {len(problem.x0)} gain parameters on the realistic plant")


def plot(curves, budget, path, title):
    """Best loss against elapsed time, one line per method (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, curve in curves.items():
        if curve:
            t, best = np.array(curve).T
            ax.step(t, best, where="post", label=name)
    ax.set(xlabel="elapsed time, compilation included (s)", ylabel="best loss", yscale="log", xlim=(0, budget),
           title=title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
