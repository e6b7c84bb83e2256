"""`jaximp.tune`'s methods against random search, each under the same wall-clock budget
(compilation included), on the same problems and losses, for several seeds.

  python -m benchmarks.tuning [--problems default free_space ...] [--gains diagonal full schedule] [--knots 16]
                              [--budget 60] [--seeds 2] [--methods cmaes gradient random]

Problems, all on `Actuator.realistic` (the PUMA 560):
- ``default``: the default 5 s move; loss = RMS position error (mm) + RMS orientation error (deg)
  + 10 x the torque-limit penalty; diagonal box K in [1, 1e5], B in [0.01, 1e4];
- the tasks of `jaximp.tasks` (``free_space``, ``contact``, ``collision``, ``payload``): their
  training draws (4, 1 s moves), objectives and boxes; the loss is the mean over the draws;
- ``contact_soft``, ``collision_soft`` (not run unless named): those tasks with the same draws but
  a soft contact onset, `jaximp.scene.SOFT_ONSET_SOLIMP`, where the contact force rises
  continuously from zero penetration (MuJoCo's default makes it jump at touchdown).
Parameterisations, each starting from the original's gains:
- ``diagonal`` (12 parameters, `param.Diagonal` in the problem's box); random search by
  Latin-hypercube batches of 256 in the same box;
- ``full`` (42, SPD K and B through their Cholesky factors, `param.Cholesky`); random search by
  batches of 256 normal draws (standard deviation 0.5) around the initial factors;
- ``schedule`` (198, K(t) and B(t) on 16 knots, ``--knots`` to change that; `param.VariableImpedance`, stable by construction;
  inertia bound 1.5 x the largest task-space inertia along the first scenario's run with the
  initial gains, alpha = B0 / (2 m) per axis); random search as for ``full``, in its parameters;
- ``contact`` (24, free-space and in-contact diagonal gains in the problem's box, blended on the
  measured contact force between 1 and 3 N, `param.ContactSwitch`), for the problems with contact;
  random search by two independent Latin hypercubes in the box, one per set.
Methods: `jaximp.tune` with its defaults (CMA-ES), `jaximp.tune(method="gradient")` and
`jaximp.tune(method="cmaes+gradient")` with their defaults, and random search, all scoring through
jaximp's batched rollouts (`tune`'s rows; random search through `jaximp.evaluate`).

Prints, per problem and parameterisation, the median over seeds of the best loss at a quarter,
half and all of the budget, per seed when each method reached the best loss of the
derivative-free ones, and (on the tasks) the loss of each run's final gains on HELD_OUT draws it
was not tuned on, scored after the run, outside its budget. Writes benchmarks/results/tuning.json
(best loss against elapsed time and the held-out loss, per problem, parameterisation, budget,
method and seed; a rerun replaces only what it ran) and tuning.png.
"""

import argparse
import json
import threading
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

import jaximp  # noqa: E402
from jaximp import Actuator, objectives, param, sampling, scenario, tasks  # noqa: E402

OUT = Path(__file__).parent / "results"
BATCH = 256
DERIVATIVE_FREE = ("cmaes", "random")
LABELS = {"cmaes": "tune (default: CMA-ES)", "gradient": 'tune(method="gradient")', "cmaes+gradient": 'tune(method="cmaes+gradient")',
          "random": "random search"}
KINDS = ("diagonal", "full", "schedule", "contact")
HELD_OUT = 16  # a task's held-out draws (its training draws are the same whatever their number)
SOFT = "_soft"  # the suffix of a wall task's soft-onset problem
SOFT_PROBLEMS = ("contact" + SOFT, "collision" + SOFT)


class Problem:
    """Scenarios, objective, plant and diagonal box of one tuning problem."""

    def __init__(self, name):
        self.name = name
        if name == "default":
            sc = scenario.default()
            self.scenarios, self.gains0, self.held_out = [sc], sc.gains, None
            self.objective = objectives.DEFAULT  # tune's own default: what a user gets
            self.actuator = Actuator.realistic(sc.arm)
            self.box = param.Diagonal(K_bounds=(1.0, 1e5), B_bounds=(0.01, 1e4))
        else:
            impedance = {"solimp": jaximp.scene.SOFT_ONSET_SOLIMP} if name in SOFT_PROBLEMS else {}
            task = tasks.TASKS[name.removesuffix(SOFT)](draws=4, held_out=HELD_OUT, **impedance)
            self.scenarios, self.gains0, self.held_out = list(task.train), task.gains, list(task.held_out)
            self.objective, self.actuator, self.box = task.objective, task.actuator, task.param

    def loss(self, gains, scenarios=None):
        """Mean loss over the scenarios (the training ones unless given) of each of a batch of
        constant gains, ``(G,)``, or of one setting, a float."""
        losses = jaximp.evaluate(scenarios or self.scenarios, gains, objective=self.objective, actuator=self.actuator)
        return losses.mean(axis=-1) if losses.ndim > 1 else float(losses.mean())

    def held_out_loss(self, gains):
        """Mean loss of one setting over the held-out draws; None for the default move, which has none."""
        return None if self.held_out is None else self.loss(gains, self.held_out)


def settings(batch):
    """A pytree of BATCH stacked settings as a list of them (what `jaximp.evaluate` scores)."""
    return [jax.tree_util.tree_map(lambda a: np.asarray(a[i], float), batch) for i in range(BATCH)]


def around(p, gains0, spread=0.5):
    """Random search for a parameterisation without a box: ``random(seed)``, BATCH normal draws
    (standard deviation ``spread``) around ``gains0``'s unconstrained parameters."""
    x0, unravel = ravel_pytree(p.init(gains0))
    to_gains = jax.jit(jax.vmap(lambda x: p.gains(unravel(x), gains0.F_d)))
    return lambda seed: settings(to_gains(np.asarray(x0 + spread * np.random.default_rng(seed).normal(size=(BATCH, x0.size)),
                                                     np.float32)))


def search_space(problem, kind, knots=16):
    """``(param, random(seed) -> BATCH settings)`` for a parameterisation (``knots``: the
    schedule's)."""
    box = problem.box
    F_d = np.tile(np.asarray(problem.gains0.F_d, float), (BATCH, 1))
    lhs = lambda seed: sampling.latin_hypercube(BATCH, box.K_bounds, box.B_bounds, seed=seed, F_d=F_d)  # noqa: E731
    if kind == "diagonal":
        return box, lhs
    if kind == "full":
        p = param.Cholesky()
        return p, around(p, problem.gains0)
    if kind == "contact":
        p = param.ContactSwitch(inner=box, threshold=2.0, width=1.0)
        # Both sets from Latin hypercubes in the box, drawn independently.
        return p, lambda seed: [jaximp.ContactGains(free=free, contact=contact, threshold=p.threshold, width=p.width)
                                for free, contact in zip(settings(lhs(seed)), settings(lhs(seed + 500)))]
    sc = problem.scenarios[0]
    run = jaximp.simulate(sc.arm, sc.reference, problem.gains0, q0=sc.q0, f_ext=sc.f_ext, scene=sc.wall,
                          actuator=problem.actuator)
    q = np.asarray(run.q)
    mass = 1.5 * np.max([param.task_mass(sc.arm, qi) for qi in q[:: max(len(q) // 20, 1)]], axis=0)
    alpha = 0.5 * np.diagonal(np.asarray(problem.gains0.matrices()[1])) / mass
    p = param.VariableImpedance(periods=len(sc.reference), mass=mass, alpha=alpha, knots=knots)
    return p, around(p, problem.gains0)


def run_tune(problem, space, budget, seed, method):
    """``(curve, gains)``: the best loss against elapsed time ``[(s, loss), ...]`` and the gains found."""
    curve, start = [], time.perf_counter()

    def progress(step, steps, best):
        curve.append((time.perf_counter() - start, float(best)))

    result = jaximp.tune(problem.scenarios, problem.gains0, method=method, objective=problem.objective, steps=100_000,
                         time_budget=budget, actuator=problem.actuator, param=space[0], seed=seed, progress=progress)
    # A cmaes+gradient run that ended before its gradient program compiled leaves that compilation
    # running: let it finish before the next run starts its clock.
    for thread in threading.enumerate():
        if thread.name == jaximp.tuning.COMPILE_THREAD:
            thread.join()
    return curve, result.gains


def run_random(problem, space, budget, seed):
    """As :func:`run_tune`, for random search."""
    curve, start, best, gains, seed = [], time.perf_counter(), np.inf, None, 1000 * seed
    while time.perf_counter() - start < budget:
        batch = space[1](seed)
        losses = problem.loss(batch)
        if np.min(losses) < best:
            i = int(np.argmin(losses))
            # A batch is a list of settings or one batched Gains (Latin hypercubes).
            best, gains = float(losses[i]), batch[i] if isinstance(batch, list) else jax.tree_util.tree_map(lambda a: a[i], batch)
        curve.append((time.perf_counter() - start, best))
        seed += 1
    return curve, gains


def best_at(curve, t):
    return min([b for s, b in curve if s <= t], default=np.inf)


def reached(curve, target):
    """When a curve first got to ``target`` (s), or None."""
    return next((s for s, b in curve if b <= target), None)


def report(key, budget, runs, held_out):
    """Print one problem's table: median best loss by elapsed time, then per seed who reached the
    derivative-free methods' best loss when, then the held-out losses (``{method: [per seed]}``)."""
    marks = [budget / 4, budget / 2, budget]
    print(f"\n{key} (budget {budget:g} s); median over seeds of the best loss at " + ", ".join(f"{t:g} s" for t in marks))
    for method, curves in runs.items():
        print(f"  {LABELS[method]:26s}" + "".join(f"{np.median([best_at(c, t) for c in curves]):>11.4g}" for t in marks)
              + "   per seed: " + ", ".join(f"{best_at(c, budget):.4g}" for c in curves))
    free = [m for m in DERIVATIVE_FREE if m in runs]
    for seed in range(min(len(c) for c in runs.values())):
        target = min(best_at(runs[m][seed], budget) for m in free) if free else None
        if target is None:
            continue
        times = {m: reached(c[seed], target) for m, c in runs.items()}
        print(f"  seed {seed}: best derivative-free loss {target:.4g}, reached after "
              + ", ".join(f"{m} {'never' if t is None else f'{t:.1f} s'}" for m, t in times.items()))
    for method, losses in held_out.items():
        print(f"  held out ({HELD_OUT} draws), {LABELS[method]}: " + ", ".join(f"{v:.4g}" for v in losses))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--problems", nargs="+", choices=["default", *tasks.TASKS, *SOFT_PROBLEMS],
                        default=["default", *tasks.TASKS])
    parser.add_argument("--gains", nargs="+", choices=KINDS, default=["diagonal"])
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per method and seed, compilation included")
    parser.add_argument("--seeds", type=int, default=2, help="runs per method: seeds 0, 1, ...")
    parser.add_argument("--knots", type=int, default=16, help="knots of the schedule parameterisation")
    parser.add_argument("--methods", nargs="+", choices=list(LABELS), default=list(LABELS))
    args = parser.parse_args()
    path = OUT / "tuning.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    for name in args.problems:
        problem = Problem(name)
        for kind in args.gains:
            space = search_space(problem, kind, args.knots)
            size = ravel_pytree(space[0].init(problem.gains0))[0].size
            key = f"{name}, {kind} ({size} parameters), {args.budget:g} s"
            runs, held_out = {}, {}
            for method in args.methods:
                runs[method], held_out[method] = [], []
                for seed in range(args.seeds):
                    jax.clear_caches()  # every run pays its own compilation, as a fresh process would
                    curve, gains = (run_random(problem, space, args.budget, seed) if method == "random" else
                                    run_tune(problem, space, args.budget, seed, method))
                    runs[method].append(curve)
                    held_out[method].append(problem.held_out_loss(gains))
            old = saved.get(key, {})
            # A method rerun replaces its held-out losses; one not rerun keeps them (if it had any).
            held_out = {**old.get("held_out", {}), **held_out} if problem.held_out is not None else {}
            saved[key] = {"budget_s": args.budget, "runs": {**old.get("runs", {}), **runs}, "held_out": held_out}
            report(key, args.budget, saved[key]["runs"], held_out)
            OUT.mkdir(exist_ok=True)
            path.write_text(json.dumps(saved, indent=1) + "\n")
    plot(saved, OUT / "tuning.png")


def plot(saved, path):
    """Best loss against elapsed time, one panel per problem, one line per method and seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(saved)
    cols = min(n, 3)
    fig, axes = plt.subplots(-(-n // cols), cols, figsize=(4.5 * cols, 3.4 * -(-n // cols)), squeeze=False)
    for ax, (key, entry) in zip(axes.flat, saved.items()):
        for method, curves in entry["runs"].items():
            for seed, curve in enumerate(curves):
                if curve:
                    t, best = np.array(curve).T
                    # One colour per method in every panel, whichever methods a panel has.
                    ax.step(t, best, where="post", color=f"C{list(LABELS).index(method)}", alpha=1.0 if seed == 0 else 0.5,
                            label=LABELS[method] if seed == 0 else None)
        ax.set(xlabel="elapsed time, compilation included (s)", ylabel="best loss", yscale="log",
               xlim=(0, entry["budget_s"]), title=key)
        ax.title.set_fontsize(9)
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
