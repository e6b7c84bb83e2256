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

import numpy as np

from jaximp.arm import Arm, load_arm
from jaximp.control import Gains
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
    return load_arm("puma560", armature=True)


def default(arm: Arm | None = None, duration: float = DURATION, dt: float = DT) -> Scenario:
    """The original's free-space scenario.

    Example:
      >>> sc = default(duration=1.0)
      >>> len(sc.reference), np.asarray(sc.gains.K).tolist()
      (1001, [100.0, 100.0, 100.0, 10.0, 10.0, 10.0])
    """
    arm = default_arm() if arm is None else arm
    return Scenario(arm, quintic(START, END, duration, dt), Gains(K=K_DEFAULT, B=B_DEFAULT))


def wall(
    arm: Arm | None = None, duration: float = DURATION, dt: float = DT, force: float = WALL_FORCE, settle: float = WALL_SETTLE
) -> Scenario:
    """The move along a table 2 cm below the free-space path, pressing down with ``force`` N,
    then ``settle`` s holding the end pose.

    Example:
      >>> sc = wall(duration=1.0, settle=0.5)
      >>> sc.wall.normal, np.asarray(sc.gains.F_d)[2].item()
      ((0.0, 0.0, 1.0), -10.0)
    """
    arm = default_arm() if arm is None else arm
    table = Wall(point=(0.55, -0.15, START[2] - 0.02), normal=(0.0, 0.0, 1.0))
    # The ee contact sphere (radius r) touches the table when the ee site is r above it.
    z = table.point[2] + table.radius
    start, end = list(START), list(END)
    start[2] = end[2] = z
    gains = Gains(K=K_DEFAULT, B=B_DEFAULT, F_d=(0.0, 0.0, -force, 0.0, 0.0, 0.0))
    move = quintic(start, end, duration, dt)
    reference = concatenate(move, hold((move.position[-1], move.rotation[-1]), settle, dt)) if settle > 0 else move
    return Scenario(arm, reference, gains, table)
