"""The hybrid law's force gains swept as inputs of one compiled program: an 8 x 8 grid of
``force_kp`` x ``force_ki`` (given per setting in ``jaximp.Gains``) on the wall scenario with the
table 1 cm lower than the path expects, against one simulate per ``LawConfig(force_ki=...)``
value, each a program of its own.

  python experiments/force_gain_sweep.py [--quick]

Writes experiments/results/force_gain_sweep.json and .png (the force error over the last 0.5 s
and the peak force at contact, per setting).
"""

import argparse
import dataclasses
import json
import time
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaximp  # noqa: E402
from jaximp import scenario  # noqa: E402

KP = (-1.0, 0.5)  # log10 range of force_kp (N per N)
KI = (0.0, 3.0)  # log10 range of force_ki (1/s)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="a 3 x 3 grid on a 0.5 s run")
    args = parser.parse_args()
    n = 3 if args.quick else 8
    arm = jaximp.load_arm("puma560")
    sc = scenario.wall(arm, duration=0.2 if args.quick else 1.0, settle=0.3 if args.quick else 1.0)
    lower = dataclasses.replace(sc.wall, point=tuple(np.subtract(sc.wall.point, (0.0, 0.0, 0.01))))
    q0 = jaximp.solve_ik(arm, np.asarray(sc.reference.position[0]), np.asarray(sc.reference.rotation[0]))
    kp, ki = (a.ravel() for a in np.meshgrid(np.logspace(*KP, n), np.logspace(*KI, n), indexing="ij"))
    tile = lambda a: np.tile(a, (kp.size, 1))  # noqa: E731
    gains = jaximp.Gains(K=tile(sc.gains.K), B=tile(sc.gains.B), F_d=tile(sc.gains.F_d),
                         force_kp=np.repeat(kp[:, None], 6, 1), force_ki=np.repeat(ki[:, None], 6, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jaximp.SimulationWarning)
        t = time.perf_counter()
        table = jaximp.sweep(arm, sc.reference, gains, q0=q0, scene=lower, law="hybrid", keep="trajectories", stride=1)
        sweep_s = time.perf_counter() - t
        per_config = []
        for value in ki[:3]:
            t = time.perf_counter()
            jaximp.simulate(arm, sc.reference, sc.gains, q0=q0, scene=lower, law="hybrid",
                            law_config=jaximp.LawConfig(law="hybrid", force_ki=float(value)))
            per_config.append(time.perf_counter() - t)
    F = np.asarray(table.trajectories.F_ext)[:, :, 2]
    target = -float(sc.gains.F_d[2])
    error = np.abs(F[:, -500:] - target).mean(axis=1)
    peak = F.max(axis=1)
    best = int(np.argmin(np.where(table.diverged, np.inf, error)))
    out = {"T": len(sc.reference), "settings": int(kp.size), "sweep_s": sweep_s, "simulate_per_config_s": per_config,
           "force_kp": kp.tolist(), "force_ki": ki.tolist(), "error_N": error.tolist(), "peak_N": peak.tolist(),
           "diverged": np.asarray(table.diverged).tolist(),
           "best": {"force_kp": float(kp[best]), "force_ki": float(ki[best]), "error_N": float(error[best])}}
    print(f"{kp.size} settings of {len(sc.reference)} steps: sweep {sweep_s:.1f} s, compilation included; "
          f"simulate with a LawConfig per value: {', '.join(f'{s:.1f}' for s in per_config)} s each")
    print(f"best: force_kp {kp[best]:.3g}, force_ki {ki[best]:.3g} 1/s, mean |F_z - {target:g} N| over the last 0.5 s "
          f"{error[best]:.3g} N (worst {error.max():.3g} N); peak force {peak.min():.0f}-{peak.max():.0f} N")
    results = Path(__file__).parent / "results"
    results.mkdir(exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (results / f"force_gain_sweep{suffix}.json").write_text(json.dumps(out, indent=2) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, values, title in ((axes[0], error, "mean |F_z - F_d| over the last 0.5 s (N)"), (axes[1], peak, "peak F_z (N)")):
        im = ax.pcolormesh(np.logspace(*KI, n), np.logspace(*KP, n), values.reshape(n, n), shading="nearest", cmap="viridis",
                           norm=matplotlib.colors.LogNorm())
        ax.set(xscale="log", yscale="log", xlabel="force_ki (1/s)", ylabel="force_kp (N per N)", title=title)
        fig.colorbar(im, ax=ax)
    axes[0].plot(ki[best], kp[best], "r*", markersize=12)
    fig.savefig(results / f"force_gain_sweep{suffix}.png", dpi=120)


if __name__ == "__main__":
    main()
