"""A text summary of an arm model (the counterpart of the Robotics Toolbox's ``showdetails``)."""

from __future__ import annotations

import mujoco
import numpy as np

from jaximp.arm import Arm


def summary(arm: Arm) -> str:
    """Bodies, joints with limits, masses, torque limits, and the end-effector pose and Jacobian
    condition number at the home configuration, as printable text.

    Example:
      >>> print(summary(jaximp.load_arm("planar2")).splitlines()[1])
      2 bodies, 2 joints, 2 motors
    """
    m = arm.mj_model
    lines = [f"arm {arm.name!r} from {arm.source}", f"{m.nbody - 1} bodies, {arm.nv} joints, {m.nu} motors", ""]
    lines.append(f"{'body':<14}{'mass (kg)':>11}")
    for b in range(1, m.nbody):
        lines.append(f"{m.body(b).name or f'body{b}':<14}{m.body_mass[b]:>11.4g}")
    lines.append("")
    lines.append(f"{'joint':<10}{'type':<7}{'lower':>10}{'upper':>10}{'torque limit':>14}  (deg for hinges)")
    for i, name in enumerate(arm.joint_names):
        hinge = m.jnt_type[m.dof_jntid[i]] == mujoco.mjtJoint.mjJNT_HINGE
        lo, hi = np.degrees(arm.joint_range[i]) if hinge else arm.joint_range[i]
        lines.append(
            f"{name:<10}{'hinge' if hinge else 'slide':<7}{lo:>10.1f}{hi:>10.1f}{arm.torque_limit[i]:>12.4g} N m"
        )
    # C MuJoCo in float64: a summary needs exact numbers, not a JAX compile.
    d = mujoco.MjData(m)
    d.qpos[:] = arm.home
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    p = d.site_xpos[arm.ee_site_id]
    R = d.site_xmat[arm.ee_site_id].reshape(3, 3)
    J = np.zeros((6, arm.nv))
    mujoco.mj_jacSite(m, d, J[:3], J[3:], arm.ee_site_id)
    rpy = np.degrees([np.arctan2(R[2, 1], R[2, 2]), np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])), np.arctan2(R[1, 0], R[0, 0])])
    s = np.linalg.svd(J, compute_uv=False)
    cond = s[0] / s[-1] if s[-1] > 0 else np.inf
    lines += [
        "",
        f"home q (deg): {np.round(np.degrees(arm.home), 3).tolist()}",
        f"end effector {arm.ee_site!r} at home: position [{p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}] m, "
        f"rpy [{rpy[0]:.2f}, {rpy[1]:.2f}, {rpy[2]:.2f}] deg",
        f"Jacobian (6 x {arm.nv}) condition number at home: {cond:.4g}",
    ]
    return "\n".join(lines)
