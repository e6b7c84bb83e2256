"""Exceptions raised by jaximp. All derive from ValueError so callers can catch bad input broadly."""


class JaximpError(ValueError):
    """Base class of jaximp's input and model errors."""


class ArmError(JaximpError):
    """The arm model cannot be loaded or is not a fixed-base serial arm jaximp can drive."""


class UnreachablePoseError(JaximpError):
    """Inverse kinematics found no joint configuration within the limits for a task-space pose."""


class ResultFileError(JaximpError):
    """A results file is missing, truncated, of an unknown format version, or not jaximp's."""


class SimulationWarning(UserWarning):
    """A run finished but something in it deserves a look: it diverged, or its Jacobian was
    ill-conditioned for a while."""


class CompileWarning(UserWarning):
    """This process's settings will make a program compile far longer than it needs to (say which,
    and what to do instead)."""


class GradientWarning(UserWarning):
    """A gradient through this problem is exact but can mislead a descent (say why, and what to do
    instead)."""
