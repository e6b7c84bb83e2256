"""`jaximp.tune`'s two methods against random search on the realistic plant, each under the same
wall-clock budget (compilation included), on the same loss, for several seeds.

  python experiments/realistic_tuning.py [--budget 60] [--gains diagonal|full|schedule] [--seeds 1]

Default 5 s scenario, law "jt", `Actuator.realistic(arm)`; loss = RMS position error (mm) + RMS
orientation error (deg) + 10 x the torque-limit penalty (+1e4 if the run diverged), from the
original's gains. The gains:
- ``diagonal`` (12 parameters): K in [1, 1e5], B in [0.01, 1e4] (`param.Diagonal`); random search
  by Latin-hypercube batches of 256 in the same box;
- ``full`` (42 parameters): SPD K and B through their Cholesky factors (`param.Cholesky`, K >= 1,
  B >= 0.01); random search by batches of 256 normal draws (standard deviation 0.5) around the
  initial factors;
- ``schedule`` (198 parameters): variable impedance K(t), B(t) on 16 knots, stable by construction
  (`param.VariableImpedance`; inertia bound 1.5 x the largest task-space inertia seen along the
  default run, alpha = B0 / (2 m) per axis); no random search (`sweep` takes constant gains).
Methods: `jaximp.tune` with its defaults (CMA-ES, each generation one batch of rollouts of
`tuning.default_population` candidates: 256 for 12 parameters, 64 for 42 and 198); `jaximp.tune(method="gradient")` with its defaults (8 starts, Adam); random search
through `sweep`. Writes experiments/results/realistic_tuning[_full].json (best loss against elapsed
time per method and seed) and a .png figure (seed 0).
"""

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import Actuator, param, sampling, scenario  # noqa: E402
from jaximp.objectives import Objective  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"
K_BOX, B_BOX = (1.0, 1e5), (0.01, 1e4)
OBJECTIVE = Objective(position=1.0, orientation=1.0, torque_limit=10.0)
METRICS = ("rms_position_error", "rms_orientation_error", "torque_limit_penalty")
BATCH = 256


class Budget(Exception):
    pass


def loss_of(table):
    """The objective's value per setting, from a sweep's metrics (the same terms as OBJECTIVE)."""
    m = table.metrics
    return (m["rms_position_error"] / 1e-3 + m["rms_orientation_error"] / (np.pi / 180) + 10 * m["torque_limit_penalty"]
            + OBJECTIVE.divergence * table.diverged)


class DiagonalGains:
    """12 diagonal gains in the box."""

    param = param.Diagonal(K_bounds=K_BOX, B_bounds=B_BOX)

    def __init__(self, gains0):
        self.size = 12

    def random(self, seed):
        return sampling.latin_hypercube(BATCH, K_BOX, B_BOX, seed=seed)


class FullGains:
    """SPD K and B as the 42 parameters of their Cholesky factors (param.Cholesky)."""

    param = param.Cholesky()

    def __init__(self, gains0):
        leaves, self.treedef = jax.tree_util.tree_flatten(self.param.init(gains0))
        self.sizes = [np.size(a) for a in leaves]
        self.size = sum(self.sizes)
        self.x0 = np.concatenate([np.ravel(a) for a in leaves])
        self.F_d = np.asarray(gains0.F_d)

    def random(self, seed):
        xs = self.x0 + 0.5 * np.random.default_rng(seed).normal(size=(BATCH, self.size))
        parts = np.split(np.asarray(xs, np.float32), np.cumsum(self.sizes)[:-1], axis=1)
        g = jax.vmap(lambda th: self.param.gains(th, self.F_d))(jax.tree_util.tree_unflatten(self.treedef, list(parts)))
        return jaximp.Gains(K=np.asarray(g.K, float), B=np.asarray(g.B, float))


class ScheduledGains:
    """Variable impedance on 16 knots (param.VariableImpedance), from the constant initial gains."""

    def __init__(self, gains0, sc):
        run = jaximp.simulate(sc.arm, sc.reference, gains0)
        masses = np.array([param.task_mass(sc.arm, q) for q in np.asarray(run.q)[::250]])
        mass = 1.5 * masses.max(axis=0)
        alpha = 0.5 * np.asarray(gains0.B) / mass
        self.param = param.VariableImpedance(periods=len(sc.reference), mass=mass, alpha=alpha, knots=16)
        self.size = 6 + 12 * 16


def run_tune(sc, actuator, budget, problem, seed, method):
    curve, start = [], time.perf_counter()

    def progress(step, steps, best):
        curve.append((time.perf_counter() - start, best))
        if curve[-1][0] > budget:
            raise Budget

    try:
        jaximp.tune(sc, sc.gains, method=method, objective=OBJECTIVE, steps=100_000, actuator=actuator,
                    param=problem.param, seed=seed, progress=progress)
    except Budget:
        pass
    return curve


def run_random(sc, actuator, budget, problem, seed):
    curve, start, best, seed = [], time.perf_counter(), np.inf, 1000 * seed
    while time.perf_counter() - start < budget:
        values = loss_of(sweep(sc.arm, sc.reference, problem.random(seed), actuator=actuator, metrics=METRICS))
        best = min(best, float(values.min()))
        curve.append((time.perf_counter() - start, best))
        seed += 1
    return curve


METHODS = {
    "cmaes": ("tune (defaults: CMA-ES)", lambda *a: run_tune(*a, method="cmaes")),
    "gradient": ('tune(method="gradient")', lambda *a: run_tune(*a, method="gradient")),
    "random": ("random search via sweep", run_random),
}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per method, compilation included")
    parser.add_argument("--gains", choices=["diagonal", "full", "schedule"], default="diagonal",
                        help="12 diagonal gains, full SPD K and B (42 Cholesky parameters) or K(t), B(t) (198)")
    parser.add_argument("--seeds", type=int, default=1, help="runs per method, seeds 0, 1, ...")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS),
                        help="methods to run; the others' curves are kept from the last run with this budget and gains")
    args = parser.parse_args()
    sc = scenario.default()
    actuator = Actuator.realistic(sc.arm)
    problem = ScheduledGains(sc.gains, sc) if args.gains == "schedule" else {"diagonal": DiagonalGains, "full": FullGains}[args.gains](sc.gains)
    stem = "realistic_tuning" + {"diagonal": "", "full": "_full", "schedule": "_schedule"}[args.gains]
    saved = json.loads((OUT / f"{stem}.json").read_text()) if (OUT / f"{stem}.json").exists() else {}
    curves = saved.get("curves", {}) if (saved.get("budget_s"), saved.get("gains")) == (args.budget, args.gains) else {}
    for key in args.methods:
        name, fn = METHODS[key]
        if args.gains != "schedule" or fn is not run_random:
            curves[name] = [fn(sc, actuator, args.budget, problem, seed) for seed in range(args.seeds)]
    marks = [args.budget / 4, args.budget / 2, args.budget]
    best_at = lambda curve, mark: min([b for t, b in curve if t <= mark], default=np.inf)  # noqa: E731
    print(f"{args.gains} gains ({problem.size} parameters); median over seeds of the best loss by elapsed time "
          f"(budget {args.budget:g} s): " + ", ".join(f"{t:g} s" for t in marks))
    for name, runs in curves.items():
        print(f"{name:26s}" + "".join(f"{np.median([best_at(c, mark) for c in runs]):>12.4g}" for mark in marks)
              + "   per seed at the end: " + ", ".join(f"{best_at(c, args.budget):.4g}" for c in runs))
    # Time each method took to reach the best loss of the others, seed by seed.
    for seed in range(min(len(runs) for runs in curves.values())):
        for name, runs in curves.items():
            target = min(best_at(curves[other][seed], args.budget) for other in curves if other != name)
            reached = [t for t, b in runs[seed] if b <= target]
            print(f"  seed {seed}: {name} reached the others' best {target:.4g} after "
                  + (f"{reached[0]:.1f} s" if reached else "never, within the budget"))
    OUT.mkdir(exist_ok=True)
    (OUT / f"{stem}.json").write_text(json.dumps({"budget_s": args.budget, "gains": args.gains, "curves": curves}, indent=2) + "\n")
    plot({name: runs[0] for name, runs in curves.items()}, args.budget, OUT / f"{stem}.png",
         f"Tuning {problem.size} gain parameters on the realistic plant")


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
