"""The laws side by side on the wall scenario (force tracking, force peak at contact, bounces), on a
stiffer wall, and on the default free-space move (RMS position error), with the original's gains
and each law's defaults; then admittance on an arm that keeps its own position servos.

  python experiments/three_laws.py

Prints the tables the README's "Three laws on the wall" section quotes.
"""

import dataclasses
import warnings
from pathlib import Path

import numpy as np

import jaximp
from jaximp import metrics, scenario

STIFF = (0.002, 1.0)  # solref of the stiff wall: a 2 ms contact time constant instead of 10 ms
UR_LIKE = Path(__file__).parent.parent / "tests" / "data" / "ur_like.xml"


def contact(F):
    """``(peak, bounces)`` of the normal force ``F (T,)``: bounces count the times contact is lost
    after the first touch."""
    after = F[np.flatnonzero(F > 0.5)[0]:]
    return F.max(), int(np.sum((after[1:] < 1e-6) & (after[:-1] >= 1e-6)))


def run(sc, law, config=None, wall=None, gains=None, q0=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jaximp.SimulationWarning)
        return jaximp.simulate(sc.arm, sc.reference, gains or sc.gains, q0=q0, scene=wall or sc.wall, law=law,
                               law_config=config)


def puma_table():
    sc, free = scenario.wall(), scenario.default()
    stiff = dataclasses.replace(sc.wall, solref=STIFF)
    laws = {"jt": None, "full": None, "hybrid": None, "hybrid, full motion": jaximp.LawConfig(law="hybrid", motion_law="full"),
            "admittance": None}
    print("PUMA 560, wall scenario (F_d = 10 N into the table), the original's gains")
    print(f"{'law':<21}{'force, last 1 s (N): mean [min, max]':>38}{'peak (N)':>10}{'bounces':>9}"
          f"{'stiff wall: peak':>18}{'bounces':>9}{'free-space RMS (mm)':>21}")
    for name, config in laws.items():
        law = name.split(",")[0]
        Fz = np.asarray(run(sc, law, config).F_ext)[:, 2]
        peak, bounces = contact(Fz)
        stiff_peak, stiff_bounces = contact(np.asarray(run(sc, law, config, wall=stiff).F_ext)[:, 2])
        # The hybrid law controls force along z: in free space it has no z position to track.
        shown = "n/a" if law == "hybrid" else f"{float(metrics.rms_position_error(run(free, law, config))) * 1e3:.4f}"
        last = Fz[-1000:]
        print(f"{name:<21}{f'{last.mean():.3f} [{last.min():.3f}, {last.max():.3f}]':>38}{peak:>10.2f}{bounces:>9}"
              f"{stiff_peak:>18.2f}{stiff_bounces:>9}{shown:>21}", flush=True)


def servo_table():
    arm = jaximp.load_arm(UR_LIKE, ee_body="wrist_3_link", actuators="keep")
    sc, free = scenario.wall(arm), scenario.default(arm)
    print("\nUR-like arm driven by its own position servos (actuators='keep'), law='admittance'")
    print(f"{'admittance damping B (N s/m)':<30}{'force, last 1 s (N): mean [min, max]':>38}{'peak (N)':>10}{'bounces':>9}"
          f"{'free-space RMS (mm)':>21}")
    for B in (float(np.asarray(sc.gains.B)[0]), 300.0):
        gains = jaximp.Gains(K=sc.gains.K, B=[B] * 3 + list(np.asarray(sc.gains.B)[3:]), F_d=sc.gains.F_d)
        Fz = np.asarray(run(sc, "admittance", gains=gains, q0=arm.home).F_ext)[:, 2]
        peak, bounces = contact(Fz)
        in_free_space = dataclasses.replace(gains, F_d=free.gains.F_d)
        rms = float(metrics.rms_position_error(run(free, "admittance", gains=in_free_space, q0=free.q0))) * 1e3
        last = Fz[-1000:]
        print(f"{B:<30g}{f'{last.mean():.3f} [{last.min():.3f}, {last.max():.3f}]':>38}{peak:>10.2f}{bounces:>9}{rms:>21.4f}",
              flush=True)


if __name__ == "__main__":
    puma_table()
    servo_table()
