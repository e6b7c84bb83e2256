"""Inverse-kinematics success rate on reachable poses: forward kinematics of random joint vectors
inside the limits, then ``jaximp.solve_ik`` with its defaults, in float64; a pose counts as solved
when the returned joints reach it within 1e-6 m and 1e-6 rad (checked with C MuJoCo).

  python -m benchmarks.ik [--poses 200] [--seed 0]

Arms: the bundled PUMA 560 and a 7-joint arm with the Franka Panda's kinematics
(tests/data/panda7_like.xml). Prints a table and writes benchmarks/results/ik.json.
"""

import argparse
import json
import time
from pathlib import Path

import jax
import mujoco
import numpy as np

import jaximp
from jaximp.errors import UnreachablePoseError

ARMS = {"puma560": ("puma560", {}), "panda7_like": (Path(__file__).parent.parent / "tests" / "data" / "panda7_like.xml", {})}


def pose_error(arm, q, p_d, R_d):
    data = mujoco.MjData(arm.mj_model)
    data.qpos[:] = q
    mujoco.mj_kinematics(arm.mj_model, data)
    R = data.site_xmat[arm.ee_site_id].reshape(3, 3)
    dR = R_d @ R.T
    angle = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))
    return np.linalg.norm(data.site_xpos[arm.ee_site_id] - p_d), angle


def measure(name, poses, seed):
    path, kwargs = ARMS[name]
    arm = jaximp.load_arm(path, **kwargs)
    lo, hi = arm.joint_range[:, 0], arm.joint_range[:, 1]
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(arm.mj_model)
    solved, misses, times = 0, [], []
    for _ in range(poses):
        q = rng.uniform(lo, hi)
        data.qpos[:] = q
        mujoco.mj_kinematics(arm.mj_model, data)
        p_d, R_d = data.site_xpos[arm.ee_site_id].copy(), data.site_xmat[arm.ee_site_id].reshape(3, 3).copy()
        t = time.perf_counter()
        try:
            q_ik = jaximp.solve_ik(arm, p_d, R_d)
            dp, dr = pose_error(arm, q_ik, p_d, R_d)
            ok = dp <= 1e-6 and dr <= 1e-6 and np.all(q_ik >= lo - 1e-12) and np.all(q_ik <= hi + 1e-12)
        except UnreachablePoseError as exc:
            ok, dp, dr = False, np.nan, np.nan
            misses.append(str(exc)[-80:])
        times.append(time.perf_counter() - t)
        solved += bool(ok)
        if not ok and not np.isnan(dp):
            misses.append(f"returned joints off by {dp:.3g} m, {dr:.3g} rad")
    row = {"arm": name, "nv": arm.nv, "poses": poses, "solved": solved, "rate": solved / poses,
           "median_s": float(np.median(times[1:])) if poses > 1 else float(times[0]), "first_s": times[0], "misses": misses[:5]}
    print(f"{name:<14}{arm.nv:>4}{poses:>7}{solved:>8}{100 * solved / poses:>9.1f} %{row['median_s']:>11.3f}{row['first_s']:>10.1f}", flush=True)
    return row


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--poses", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    print(f"{'arm':<14}{'nv':>4}{'poses':>7}{'solved':>8}{'rate':>11}{'median (s)':>11}{'first (s)':>10}")
    rows = [measure(name, args.poses, args.seed) for name in ARMS]
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "ik.json").write_text(json.dumps({"poses": args.poses, "seed": args.seed, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
