"""Gradient tuning against CMA-ES and random search on the realistic plant, each under the same
wall-clock budget (compilation included), on the same loss.

  python experiments/realistic_tuning.py [--budget 60]

Default 5 s scenario, law "jt", `Actuator.realistic(arm)`; the 12 diagonal gains in the box
K in [1, 1e5], B in [0.01, 1e4] (log scale); loss = RMS position error (mm) + RMS orientation error
(deg) + 10 x the torque-limit penalty (+1e4 if the run diverged), from the original's gains.
- tune: Adam, learning rate 2 on the bounded log-gains with a cosine decay over 200 steps;
- CMA-ES (`cmaes`, the optional `baselines` extra): population 64, sigma 0.2 in the unit box of
  log-gains, each generation one `sweep`;
- random search: Latin-hypercube batches of 256 through `sweep`.
Writes experiments/results/realistic_tuning.json (best loss against elapsed time per method).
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
from jaximp import Actuator, optim, param, sampling, scenario  # noqa: E402
from jaximp.objectives import Objective  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"
K_BOX, B_BOX = (1.0, 1e5), (0.01, 1e4)
OBJECTIVE = Objective(position=1.0, orientation=1.0, torque_limit=10.0)
METRICS = ("rms_position_error", "rms_orientation_error", "torque_limit_penalty")


class Budget(Exception):
    pass


def loss_of(table):
    """The objective's value per setting, from a sweep's metrics (the same terms as OBJECTIVE)."""
    m = table.metrics
    return (m["rms_position_error"] / 1e-3 + m["rms_orientation_error"] / (np.pi / 180) + 10 * m["torque_limit_penalty"]
            + OBJECTIVE.divergence * table.diverged)


def to_gains(u):
    """Gains from points ``u (n, 12)`` of the unit box of log-gains."""
    lo = np.log(np.r_[[K_BOX[0]] * 6, [B_BOX[0]] * 6])
    hi = np.log(np.r_[[K_BOX[1]] * 6, [B_BOX[1]] * 6])
    g = np.exp(lo + np.clip(u, 0, 1) * (hi - lo))
    return jaximp.Gains(K=g[:, :6], B=g[:, 6:])


def to_unit(gains):
    lo = np.log(np.r_[[K_BOX[0]] * 6, [B_BOX[0]] * 6])
    hi = np.log(np.r_[[K_BOX[1]] * 6, [B_BOX[1]] * 6])
    return (np.log(np.r_[np.asarray(gains.K), np.asarray(gains.B)]) - lo) / (hi - lo)


def run_tune(sc, actuator, budget):
    curve, start = [], time.perf_counter()

    def progress(step, steps, best):
        curve.append((time.perf_counter() - start, best))
        if curve[-1][0] > budget:
            raise Budget

    optimizer = optim.chain(optim.clip_by_global_norm(100.0), optim.adam(optim.cosine(2.0, 200, 0.02)))
    try:
        jaximp.tune(sc, sc.gains, objective=OBJECTIVE, steps=200, optimizer=optimizer, actuator=actuator,
                    param=param.Diagonal(K_bounds=K_BOX, B_bounds=B_BOX), progress=progress)
    except Budget:
        pass
    return curve


def run_cma(sc, actuator, budget):
    curve, start, best = [], time.perf_counter(), np.inf
    es = CMA(mean=to_unit(sc.gains), sigma=0.2, bounds=np.tile([0.0, 1.0], (12, 1)), population_size=64, seed=0)
    while time.perf_counter() - start < budget:
        xs = np.array([es.ask() for _ in range(es.population_size)])
        values = loss_of(sweep(sc.arm, sc.reference, to_gains(xs), actuator=actuator, metrics=METRICS))
        es.tell(list(zip(xs, values)))
        best = min(best, float(values.min()))
        curve.append((time.perf_counter() - start, best))
    return curve


def run_random(sc, actuator, budget):
    curve, start, best, seed = [], time.perf_counter(), np.inf, 0
    while time.perf_counter() - start < budget:
        g = sampling.latin_hypercube(256, K_BOX, B_BOX, seed=seed)
        best = min(best, float(loss_of(sweep(sc.arm, sc.reference, g, actuator=actuator, metrics=METRICS)).min()))
        curve.append((time.perf_counter() - start, best))
        seed += 1
    return curve


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per method, compilation included")
    args = parser.parse_args()
    sc = scenario.default()
    actuator = Actuator.realistic(sc.arm)
    curves = {name: fn(sc, actuator, args.budget) for name, fn in
              (("tune (Adam)", run_tune), ("CMA-ES via sweep", run_cma), ("random search via sweep", run_random))}
    marks = [args.budget / 4, args.budget / 2, args.budget]
    print(f"best loss by elapsed time (budget {args.budget:g} s): " + ", ".join(f"{t:g} s" for t in marks))
    for name, curve in curves.items():
        at = [min([b for t, b in curve if t <= mark], default=np.inf) for mark in marks]
        print(f"{name:26s}" + "".join(f"{v:>12.4g}" for v in at))
    OUT.mkdir(exist_ok=True)
    (OUT / "realistic_tuning.json").write_text(json.dumps({"budget_s": args.budget, "curves": curves}, indent=2) + "\n")


if __name__ == "__main__":
    main()
