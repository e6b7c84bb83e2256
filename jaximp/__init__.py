"""jaximp: differentiable, batched impedance control of robot arms on JAX and MuJoCo MJX."""

from jaximp.arm import Arm, load_arm
from jaximp.errors import ArmError, JaximpError, ResultFileError, UnreachablePoseError
from jaximp.ik import solve_ik
from jaximp.kinematics import ee_jacobian, ee_pose

__version__ = "0.1.0"

__all__ = [
    "Arm",
    "ArmError",
    "JaximpError",
    "ResultFileError",
    "UnreachablePoseError",
    "ee_jacobian",
    "ee_pose",
    "load_arm",
    "solve_ik",
]
