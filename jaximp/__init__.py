"""jaximp: differentiable, batched impedance control of robot arms on JAX and MuJoCo MJX.

The three verbs: :func:`simulate` (one run), :func:`sweep` (many settings at once) and
:func:`tune` (gains tuned through the rollout, by CMA-ES or gradient descent).

Importing jaximp changes no global JAX setting.
"""

from jaximp import external, metrics, rotation, schedule, tasks, trajectory
from jaximp.actuator import Actuator
from jaximp.arm import Arm, load_arm, with_payload
from jaximp.compile import jit
from jaximp.devices import use_cpu_cores
from jaximp.control import Gains, LawConfig
from jaximp.errors import (ArmError, CompileWarning, GradientWarning, JaximpError, ResultFileError, SimulationWarning,
                           UnreachablePoseError)
from jaximp.ik import solve_ik
from jaximp.kinematics import ee_jacobian, ee_pose
from jaximp.result import Result, health_check, load_result
from jaximp.schedule import ContactGains, GainSchedule
from jaximp.scene import Wall
from jaximp.simulate import simulate
from jaximp.sweeping import SweepResult, load_sweep, sweep
from jaximp.tuning import TuneResult, evaluate, tune
from jaximp.trajectory import Reference, arc, from_arrays, hold, quintic, waypoints

__version__ = "0.1.0"

__all__ = [
    "Actuator",
    "Arm",
    "ArmError",
    "CompileWarning",
    "ContactGains",
    "GainSchedule",
    "Gains",
    "GradientWarning",
    "JaximpError",
    "LawConfig",
    "Reference",
    "Result",
    "ResultFileError",
    "SimulationWarning",
    "SweepResult",
    "TuneResult",
    "UnreachablePoseError",
    "Wall",
    "arc",
    "ee_jacobian",
    "ee_pose",
    "evaluate",
    "external",
    "from_arrays",
    "health_check",
    "hold",
    "jit",
    "load_arm",
    "load_result",
    "load_sweep",
    "metrics",
    "quintic",
    "rotation",
    "schedule",
    "simulate",
    "solve_ik",
    "sweep",
    "tasks",
    "trajectory",
    "tune",
    "use_cpu_cores",
    "waypoints",
    "with_payload",
]
