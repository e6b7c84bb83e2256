"""The laws side by side on the wall scenario (force tracking, force peak at contact) and on the
default free-space move (RMS position error), with the original's gains and each law's defaults.

  python experiments/three_laws.py

Prints the table the README's "Three laws on the wall" section quotes.
"""

import warnings

import numpy as np

import jaximp
from jaximp import metrics, scenario


def main():
    wall, free = scenario.wall(), scenario.default()
    print(f"{'law':<12}{'force, last 1 s (N): mean [min, max]':>40}{'peak (N)':>10}{'free-space RMS (mm)':>22}")
    for law in ("jt", "full", "hybrid", "admittance"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jaximp.SimulationWarning)
            r = jaximp.simulate(wall.arm, wall.reference, wall.gains, scene=wall.wall, law=law)
            # The hybrid law controls force along z: in free space it has no z position to track.
            rms = None if law == "hybrid" else float(metrics.rms_position_error(jaximp.simulate(free.arm, free.reference, free.gains, law=law)))
        Fz = np.asarray(r.F_ext)[:, 2]
        last = Fz[-1000:]
        shown = "n/a" if rms is None else f"{rms * 1e3:.4f}"
        print(f"{law:<12}{f'{last.mean():.3f} [{last.min():.3f}, {last.max():.3f}]':>40}{Fz.max():>10.2f}{shown:>22}"
              f"{'  (diverged)' if bool(r.diverged) else ''}", flush=True)


if __name__ == "__main__":
    main()
