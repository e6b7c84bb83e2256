"""Why gradient tuning stalls on the contact task, and what a soft contact onset changes.

With MuJoCo's default ``solimp`` (impedance 0.9 from zero penetration) the contact's damping acts
in full from the first step the sphere is inside the table, so the force at touchdown jumps from
zero to about ``b v`` (``b = 2 / (dmax timeconst)``, ``v`` the approach speed). In a 1 ms
rollout the touchdown happens at a whole step: as the gains change, the loss follows a smooth
piece while the touchdown step stays, and jumps when it moves by one step. The pathwise gradient
is exact on each piece but cannot see the jumps, so it can point uphill on average. A soft onset
(``dmin`` small, the impedance rising over the first ``width`` m of penetration, which MuJoCo
models natively) makes the force continuous at touchdown.

For each table (the task's, MuJoCo's default ``solimp``; and `jaximp.scene.SOFT_ONSET_SOLIMP`, the same
with ``dmin = 1e-4``), on
`jaximp.tasks.contact` (4 training draws) with `param.Cholesky` (42 parameters):
1. `jaximp.tune(method="gradient")` for ``--budget`` s;
2. at its result, each draw's loss at ``POINTS`` steps along the mean loss's negative gradient,
   in float64 with the encoder's quantisation off (so that only the contact can jump), written as a
   user would (`jaximp.simulate` inside `jax.grad`), with the step at which the draw first
   touches; per draw the slope on the pieces (median change), the slope over the whole scan,
   and the jumps (changes further than ``JUMP`` times the median change from it);
3. `jaximp.tune` (CMA-ES, the default) for the same budget;
4. the scan of 2. from the first table's gradient result again, on tables with ``dmin`` in
   ``--dmin`` (0.01 and 0.001 by default), to see how the jumps shrink with it.
The tunes run on the task's plant in float32; their losses are the mean over the training draws,
and over 16 held-out draws with the same table.

  python experiments/contact_onset.py [--budget 60] [--dmin 0.01 0.001]

Prints a summary and writes experiments/results/contact_onset.json.
"""

import argparse
import dataclasses
import json
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

import jaximp  # noqa: E402
from jaximp import param, tasks  # noqa: E402
from jaximp.scene import SOFT_ONSET_SOLIMP  # noqa: E402

OUT = Path(__file__).parent / "results"
POINTS, SPAN = 61, 3e-3  # the scan along the negative gradient (unconstrained values)
JUMP = 10.0


def with_solimp(scenarios, solimp):
    return [dataclasses.replace(sc, wall=dataclasses.replace(sc.wall, solimp=solimp)) for sc in scenarios]


def scan(draws, actuator, objective, chol, F_d, params):
    """Each draw's loss and first contact step along the mean loss's negative gradient, from
    ``params``, in float64: ``(steps (POINTS,), losses (POINTS, draws), first (POINTS, draws), |g|)``."""
    x0, unravel = ravel_pytree(jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params))

    def per_draw(x):
        gains = chol.gains(unravel(x), F_d)
        results = [jaximp.simulate(sc.arm, sc.reference, gains, q0=sc.q0, f_ext=sc.f_ext, scene=sc.wall, actuator=actuator)
                   for sc in draws]
        touching = [jnp.linalg.norm(r.F_ext[:, :3], axis=-1) > 0 for r in results]
        # The first step in contact (-1: none).
        first = [jnp.where(jnp.any(t), jnp.argmax(t), -1) for t in touching]
        return jnp.stack([objective(r, gains.F_d) for r in results]), jnp.stack(first)

    g = np.asarray(jaximp.jit(jax.grad(lambda x: per_draw(x)[0].mean()))(jnp.asarray(x0)))
    u = -g / np.linalg.norm(g)
    steps = np.linspace(0.0, SPAN, POINTS)
    losses, first = jaximp.jit(jax.vmap(per_draw))(jnp.asarray(x0 + steps[:, None] * u))
    return steps, np.asarray(losses, float), np.asarray(first), float(np.linalg.norm(g))


def summary(steps, losses, first):
    """Per draw: slope on the pieces, slope over the scan, jumps and the first contact steps seen."""
    h = steps[1] - steps[0]
    out = []
    for d in range(losses.shape[1]):
        change = np.diff(losses[:, d])
        median = float(np.median(change))
        jumps = change[np.abs(change - median) > JUMP * max(abs(median), 1e-12)]
        out.append(dict(piece_slope=median / h, net_slope=float((losses[-1, d] - losses[0, d]) / (steps[-1] - steps[0])),
                        jumps=[float(j) for j in jumps], first_contact_steps=sorted({int(f) for f in first[:, d]})))
    return out


def scanned(task, draws, chol, params):
    """:func:`scan` on the task's plant without quantisation, summarised."""
    jax.config.update("jax_enable_x64", True)
    steps, losses, first, norm = scan(draws, dataclasses.replace(task.actuator, quantization=0.0), task.objective, chol,
                                      jnp.asarray(task.gains.F_d, jnp.float64), params)
    return dict(grad_norm=norm, draws=summary(steps, losses, first),
                mean_piece_slope=float(np.median(np.diff(losses.mean(axis=1))) / (steps[1] - steps[0])),
                mean_net_slope=float((losses[-1].mean() - losses[0].mean()) / (steps[-1] - steps[0])))


def show(s):
    print(f"  along -g from the gradient's result (|g| = {s['grad_norm']:.3g}): mean loss's slope on the pieces "
          f"{s['mean_piece_slope']:+.3f}, over the scan {s['mean_net_slope']:+.3f}")
    for d, draw in enumerate(s["draws"]):
        print(f"    draw {d}: pieces {draw['piece_slope']:+.3f}, scan {draw['net_slope']:+.3f}, {len(draw['jumps'])} jumps "
              f"{[round(j, 5) for j in draw['jumps']]}, first contact at steps {draw['first_contact_steps']}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per tuning run")
    parser.add_argument("--dmin", type=float, nargs="*", default=[0.01, 0.001], help="further tables, scanned only")
    args = parser.parse_args()
    task = tasks.contact(draws=4, held_out=16)
    chol = param.Cholesky()
    default = task.train[0].wall.solimp
    tables = {"default solimp": default, "soft onset": SOFT_ONSET_SOLIMP}
    report = {"budget_s": args.budget, "tables": {}}
    start = None  # the first table's gradient result, where the further tables are scanned
    for name, solimp in tables.items():
        train, held_out = with_solimp(task.train, solimp), with_solimp(task.held_out, solimp)
        row = {"solimp": solimp}
        tuned = {}
        for method in ("gradient", "cmaes"):
            jax.config.update("jax_enable_x64", False)
            jax.clear_caches()  # every run pays its own compilation, as in benchmarks/tuning.py
            r = jaximp.tune(train, task.gains, method=method, objective=task.objective, actuator=task.actuator, param=chol,
                            steps=10_000, time_budget=args.budget, progress=False)
            held = jaximp.evaluate(held_out, r.gains, objective=task.objective, actuator=task.actuator)
            tuned[method] = r
            row[method] = dict(loss=float(np.min(r.loss_history)), held_out=float(np.mean(held)), steps=r.steps,
                               first_step_s=float(r.time_history[0]))
        row["scan"] = scanned(task, train, chol, tuned["gradient"].params)
        report["tables"][name] = row
        print(f"{name} {solimp}:")
        for method in ("gradient", "cmaes"):
            m = row[method]
            print(f"  tune({method}): loss {m['loss']:.3f}, held out {m['held_out']:.3f}, {m['steps']} steps, "
                  f"first at {m['first_step_s']:.1f} s")
        show(row["scan"])
        start = tuned["gradient"].params if start is None else start
    for dmin in args.dmin:
        solimp = (dmin, *default[1:])
        report["tables"][f"dmin {dmin:g}"] = row = {"solimp": solimp, "scan": scanned(task, with_solimp(task.train, solimp), chol, start)}
        print(f"dmin {dmin:g} {solimp}, from the default table's gradient result:")
        show(row["scan"])
    OUT.mkdir(exist_ok=True)
    path = OUT / "contact_onset.json"
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
