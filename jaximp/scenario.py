"""The original package's default scenario on the bundled PUMA 560.

A 5 s quintic move of 0.2 m along x at constant height (z = 0.5 m) with a 45 deg turn about z,
K = diag(100, 100, 100, 10, 10, 10), B = diag(10, 10, 10, 1, 1, 1), F_d = 0, at 1 ms.

Start pose [0.45, -0.15, 0.5] m with the tool pointing along +x (rpy = [-90, 0, -90] deg), end
pose [0.65, -0.15, 0.5] m, rpy [-90, 0, -45] deg: y = -0.15 m keeps the wrist centre over the
shoulder offset d3, the tool is horizontal (no roll-pitch-yaw gimbal lock in the plots), the
inverse kinematics is elbow up with q5 from 74 to 51 deg (away from the wrist singularity at
q5 = 0), the Jacobian condition number stays between 7 and 10, and every joint keeps 25 deg from
its limits. The arm includes the motors' reflected inertia (armature Jm G^2), as the Robotics
Toolbox model behind the original does: without it the wrist links (4e-5 kg m^2) make the
rotational damping B = 1 N m s/rad unstable at a 1 ms explicit step.

The wall scene places a frictionless table 2 cm below the free-space path (z = 0.48 m); the
reference slides along its surface (the ee contact sphere touching it) and F_d presses down with
10 N, so the normal force should settle at 10 N while x and the orientation are tracked; the
move is followed by a 2 s hold for the force to settle.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np
import scipy.optimize

from jaximp.arm import Arm, bundled_path, load_arm
from jaximp.control import Gains
from jaximp.errors import UnreachablePoseError
from jaximp.ik import solve_ik
from jaximp.rotation import matrix_to_rpy
from jaximp.scene import Wall
from jaximp.trajectory import Reference, concatenate, hold, quintic

START = (0.45, -0.15, 0.5, -np.pi / 2, 0.0, -np.pi / 2)
END = (0.65, -0.15, 0.5, -np.pi / 2, 0.0, -np.pi / 4)
DURATION = 5.0
DT = 1e-3
K_DEFAULT = (100.0, 100.0, 100.0, 10.0, 10.0, 10.0)
B_DEFAULT = (10.0, 10.0, 10.0, 1.0, 1.0, 1.0)
WALL_FORCE = 10.0
WALL_SETTLE = 2.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything a run needs besides the law: arm, reference, gains, and optionally a wall, the
    initial joints ``q0 (nv,)`` (default: inverse kinematics), an applied ``f_ext (T, 6)`` and a
    ``payload`` mass (kg) at the end effector (as :func:`jaximp.with_payload`).

    Example:
      >>> sc = Scenario(default_arm(), quintic(START, END, 1.0), Gains(K=K_DEFAULT, B=B_DEFAULT))
    """

    arm: Arm
    reference: Reference
    gains: Gains
    wall: Wall | None = None
    q0: np.ndarray | None = None
    f_ext: np.ndarray | None = None
    payload: float = 0.0


@functools.cache
def default_arm() -> Arm:
    """The bundled PUMA 560 with motor inertia (one shared instance, so compiled runs are reused)."""
    return load_arm("puma560")


def endpoints(arm: Arm) -> tuple[tuple, tuple, np.ndarray | None]:
    """Start and end poses ``[x, y, z, roll, pitch, yaw]`` of the default move, and its initial
    joints (None: inverse kinematics): the original's for the bundled PUMA 560 (any variant of
    it), else a move of 10 cm (at most a fifth of the arm's reach) from the home configuration at
    constant orientation, along the first of +x, -x, +y, -y, +z, -z that the arm reaches within
    its joint limits.

    Example:
      >>> start, end, q0 = endpoints(load_arm("planar2"))
      >>> round(float(np.linalg.norm(np.subtract(end, start))), 3)
      0.1
    """
    if Path(arm.source) == bundled_path("puma560"):
        return START, END, None
    p, R, _ = arm.site_kinematics(arm.home)
    start = np.concatenate([p, matrix_to_rpy(R)])
    data = mujoco.MjData(arm.mj_model)
    data.qpos[:] = arm.home
    mujoco.mj_kinematics(arm.mj_model, data)
    base = data.xanchor[arm.mj_model.dof_jntid[0]]
    step = min(0.1, 0.2 * float(np.linalg.norm(p - base)))
    for direction in np.vstack([np.eye(3), -np.eye(3)])[[0, 3, 1, 4, 2, 5]]:
        end = start + np.concatenate([step * direction, np.zeros(3)])
        if _reachable(arm, end, data):
            return tuple(start.tolist()), tuple(end.tolist()), arm.home.copy()
    raise UnreachablePoseError(f"{arm.name}: no move of {step:.3g} m from the home configuration stays reachable; "
                               "give the start and end poses")


def _reachable(arm: Arm, pose: np.ndarray, data: mujoco.MjData) -> bool:
    """Whether the arm reaches ``pose`` within its limits: the whole pose with 6 joints or more,
    the position only with fewer (such an arm cannot hold an orientation while it moves)."""
    if arm.nv >= 6:
        try:
            solve_ik(arm, pose, restarts=4)
            return True
        except UnreachablePoseError:
            return False

    def miss(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(arm.mj_model, data)
        return data.site_xpos[arm.ee_site_id] - pose[:3]

    lo, hi = np.clip(arm.joint_range[:, 0], -2 * np.pi, None), np.clip(arm.joint_range[:, 1], None, 2 * np.pi)
    # Home itself may be singular (a stretched planar arm): bent starts too.
    for bend in (0.0, 0.5, -0.5):
        start = np.clip(arm.home + bend, lo + 1e-6, hi - 1e-6)
        fit = scipy.optimize.least_squares(miss, start, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
        if np.linalg.norm(fit.fun) < 1e-6:
            return True
    return False


def default(arm: Arm | None = None, duration: float = DURATION, dt: float = DT) -> Scenario:
    """The original's free-space scenario (for an arm other than the PUMA 560, the move of
    :func:`endpoints`).

    Example:
      >>> sc = default(duration=1.0)
      >>> len(sc.reference), np.asarray(sc.gains.K).tolist()
      (1001, [100.0, 100.0, 100.0, 10.0, 10.0, 10.0])
    """
    arm = default_arm() if arm is None else arm
    start, end, q0 = endpoints(arm)
    return Scenario(arm, quintic(start, end, duration, dt), Gains(K=K_DEFAULT, B=B_DEFAULT), q0=q0)


def wall(
    arm: Arm | None = None, duration: float = DURATION, dt: float = DT, force: float = WALL_FORCE, settle: float = WALL_SETTLE
) -> Scenario:
    """The move along a table 2 cm below the free-space path (:func:`endpoints`), pressing down
    with ``force`` N, then ``settle`` s holding the end pose.

    Example:
      >>> sc = wall(duration=1.0, settle=0.5)
      >>> sc.wall.normal, np.asarray(sc.gains.F_d)[2].item()
      ((0.0, 0.0, 1.0), -10.0)
    """
    arm = default_arm() if arm is None else arm
    start, end, _ = (list(pose) if pose is not None else None for pose in endpoints(arm))
    table = Wall(point=((start[0] + end[0]) / 2, (start[1] + end[1]) / 2, start[2] - 0.02), normal=(0.0, 0.0, 1.0))
    # The ee contact sphere (radius r) touches the table when the ee site is r above it.
    z = table.point[2] + table.radius
    start[2] = end[2] = z
    gains = Gains(K=K_DEFAULT, B=B_DEFAULT, F_d=(0.0, 0.0, -force, 0.0, 0.0, 0.0))
    move = quintic(start, end, duration, dt)
    reference = concatenate(move, hold((move.position[-1], move.rotation[-1]), settle, dt)) if settle > 0 else move
    return Scenario(arm, reference, gains, table)
