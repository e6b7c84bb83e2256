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
    integrator = mujoco.mjtIntegrator(m.opt.integrator).name.removeprefix("mjINT_").lower()
    lines = [f"arm {arm.name!r} from {arm.source}", f"{m.nbody - 1} bodies, {arm.nv} joints, {m.nu} motors",
             f"model integrator {integrator}, timestep {m.opt.timestep:g} s (simulate runs its own step with "
             "semi-implicit Euler, joint limits off)", ""]
    names = [m.body(b).name or f"body{b}" for b in range(1, m.nbody)]
    width = max([4, *map(len, names)]) + 2
    lines.append(f"{'body':<{width}}{'mass (kg)':>11}")
    for b, name in enumerate(names, start=1):
        lines.append(f"{name:<{width}}{m.body_mass[b]:>11.4g}")
    lines.append("")
    width = max([5, *map(len, arm.joint_names)]) + 2
    lines.append(f"{'joint':<{width}}{'type':<7}{'lower':>9}{'upper':>9}{'torque limit':>14}{'armature':>10}{'damping':>9}"
                 f"{'friction':>10}  (deg for hinges; kg m^2, N m s/rad, N m)")
    for i, name in enumerate(arm.joint_names):
        hinge = m.jnt_type[m.dof_jntid[i]] == mujoco.mjtJoint.mjJNT_HINGE
        lo, hi = np.degrees(arm.joint_range[i]) if hinge else arm.joint_range[i]
        limit = f"{arm.torque_limit[i]:.4g} N m" if np.isfinite(arm.torque_limit[i]) else "none"
        lines.append(f"{name:<{width}}{'hinge' if hinge else 'slide':<7}{lo:>9.1f}{hi:>9.1f}{limit:>14}"
                     f"{m.dof_armature[i]:>10.4g}{m.dof_damping[i]:>9.4g}{m.dof_frictionloss[i]:>10.4g}")
    if arm.servos:
        title = ("servos kept, evaluated by jaximp; only law='admittance' drives them (actuators='keep'; Arm.servos):"
                 if arm.servo_driven else "servos replaced by torque motors (actuators='replace'; Arm.servos):")
        lines += ["", title]
        for sv in arm.servos:
            forces = "none" if sv.forcerange is None else f"{sv.forcerange[0]:g}..{sv.forcerange[1]:g}"
            lines.append(f"  {sv.name} on {sv.joint}: {sv.kind}, kp {sv.kp:g}, kv {sv.kv:g}, forcerange {forces}")
    if arm.welded:
        held = ", ".join(f"{j} at {v:g}" for j, v in zip(arm.welded.joints, arm.welded.values))
        lines += ["", f"welded off the chain to the end effector: {held}"]
        if arm.welded.dropped:
            lines.append(f"  dropped with them: {', '.join(arm.welded.dropped)}")
    # C MuJoCo in float64: a summary needs exact numbers, not a JAX compile.
    p, R, J = arm.site_kinematics(arm.home)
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
