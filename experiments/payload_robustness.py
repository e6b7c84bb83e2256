"""Robustness of tuned gains across payloads, on the default 5 s move on the realistic plant.

  python experiments/payload_robustness.py [--quick]

Takes the gains of experiments/results/tune_vs_sweep.json (run experiments/tune_vs_sweep.py
first): the original gains, the tuned gains and the grid's best gains, all found without a
payload on `Actuator.realistic`. Runs each there with a payload of 0-5 kg at the end-effector
site, two ways: "known", the
payload is part of the model (jaximp.with_payload), so the gravity and bias compensation include
it; "unknown", the controller's model has no payload and its weight acts as an external force at
the end effector (its inertia neglected). Writes experiments/results/payload_robustness.json and
payload_robustness.png.
"""

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import scenario  # noqa: E402
from jaximp.sweeping import sweep  # noqa: E402

OUT = Path(__file__).parent / "results"
METRICS = ("rms_position_error", "peak_torque")


def gain_sets(found: dict) -> dict:
    return {name: (np.asarray(found[key]["K"]), np.asarray(found[key]["B"]))
            for name, key in (("original", "initial"), ("tuned", "tune"), ("grid best", "grid"))}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="1 s move, payloads 0 and 2 kg")
    args = parser.parse_args()
    suffix = "_quick" if args.quick else ""
    source = OUT / f"tune_vs_sweep{suffix}.json"
    if not source.exists():
        raise SystemExit(f"{source} is missing: run experiments/tune_vs_sweep.py{' --quick' if args.quick else ''} first")
    duration, payloads = (1.0, [0.0, 2.0]) if args.quick else (scenario.DURATION, [0.0, 1.0, 2.0, 3.0, 5.0])
    sc = scenario.default(duration=duration)
    sets = gain_sets(json.loads(source.read_text()))
    actuator = jaximp.Actuator.realistic(sc.arm)
    names = list(sets)
    batch = jaximp.Gains(K=np.stack([sets[n][0] for n in names]), B=np.stack([sets[n][1] for n in names]))
    q0 = jaximp.solve_ik(sc.arm, scenario.START)
    T = len(sc.reference)

    rows = []
    for m in payloads:
        arm = jaximp.with_payload(sc.arm, m) if m > 0 else sc.arm
        known = sweep(arm, sc.reference, batch, q0=q0, metrics=METRICS, actuator=actuator)
        weight = np.zeros((len(names), T, 6))
        weight[:, :, 2] = m * sc.arm.mj_model.opt.gravity[2]
        unknown = sweep(sc.arm, sc.reference, batch, q0=q0, f_ext=weight, in_axes=("f_ext",), metrics=METRICS,
                        actuator=actuator)
        for i, name in enumerate(names):
            for model, table in (("known", known), ("unknown", unknown)):
                rows.append({"payload_kg": m, "gains": name, "payload": model, "diverged": bool(table.diverged[i]),
                             **{k: float(table.metrics[k][i]) for k in METRICS}})
                print(f"{m:4.1f} kg {model:8s} {name:10s} RMS {1e3 * rows[-1]['rms_position_error']:9.4f} mm, "
                      f"peak torque {rows[-1]['peak_torque']:6.1f} N m{'  DIVERGED' if rows[-1]['diverged'] else ''}")

    OUT.mkdir(exist_ok=True)
    (OUT / f"payload_robustness{suffix}.json").write_text(json.dumps(rows, indent=2) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, model in zip(axes, ("known", "unknown")):
        for name, style in zip(names, ("o-", "s--", "^:")):
            sel = [r for r in rows if r["gains"] == name and r["payload"] == model]
            ax.semilogy([r["payload_kg"] for r in sel], [1e3 * r["rms_position_error"] for r in sel], style, label=name)
        ax.set(title=f"payload {model} to the compensation", xlabel="payload (kg)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS position error (mm)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(OUT / f"payload_robustness{suffix}.png", dpi=90)


if __name__ == "__main__":
    main()
