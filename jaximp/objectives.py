"""Tuning objectives: weighted sums of normalised, differentiable terms of a run.

Terms (each dimensionless): ``position`` RMS position error / 1 mm; ``orientation`` RMS
orientation error / 1 deg; ``effort`` RMS of tau / tau_limit; ``torque_limit`` a smooth penalty on
torque beyond the motor limits; ``torque_rate`` RMS of the torque's change per control period as a
fraction of the limits (chatter: a setting at the edge of stability under delay and filtering
rings there while its tracking error stays small); ``contact_force`` RMS of (F_ext + F_d) / 1 N;
``final_pose`` final position error / 1 mm; ``peak_force`` the largest contact force / 1 N (an
impact). A diverged run adds ``divergence`` (a constant: finite loss, finite
gradient from the frozen trajectory).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaximp import metrics
from jaximp.actuator import finite_limit
from jaximp.errors import JaximpError
from jaximp.result import Result

MM = 1e-3
DEG = jnp.pi / 180


def effort(r: Result):
    """RMS of the joint torques as fractions of their limits (joints without a finite limit count 0)."""
    finite, limit = finite_limit(r.tau_limit)
    return jnp.sqrt(jnp.mean(jnp.where(finite, r.tau / limit, 0.0) ** 2))


def torque_rate(r: Result):
    """RMS of the joint torques' change from one sample to the next, as fractions of their limits
    (joints without a finite limit count 0)."""
    finite, limit = finite_limit(r.tau_limit)
    return jnp.sqrt(jnp.mean(jnp.where(finite, jnp.diff(r.tau, axis=-2) / limit, 0.0) ** 2))


@dataclasses.dataclass(frozen=True)
class Objective:
    """Weights of the terms (see the module docstring); static, hashable.

    Example:
      >>> objective = Objective(position=1.0, torque_limit=10.0)   # RMS error in mm + torque penalty
      >>> loss = objective(result, gains.F_d)                      # doctest: +SKIP
    """

    position: float = 1.0
    orientation: float = 0.0
    effort: float = 0.0
    torque_limit: float = 0.0
    torque_rate: float = 0.0
    contact_force: float = 0.0
    final_pose: float = 0.0
    peak_force: float = 0.0
    divergence: float = 1e4

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise JaximpError(f"objective weight {f.name} must be a non-negative number, got {v!r}")

    def terms(self, r: Result, F_d) -> dict:
        """The unweighted terms with a non-zero weight."""
        fns = {
            "position": lambda: metrics.rms_position_error(r) / MM,
            "orientation": lambda: metrics.rms_orientation_error(r) / DEG,
            "effort": lambda: effort(r),
            "torque_limit": lambda: metrics.torque_limit_penalty(r),
            "torque_rate": lambda: torque_rate(r),
            "contact_force": lambda: metrics.contact_force_rms_error(r, F_d),
            "final_pose": lambda: metrics.final_position_error(r) / MM,
            "peak_force": lambda: metrics.peak_contact_force(r),
        }
        return {name: fn() for name, fn in fns.items() if getattr(self, name) > 0}

    def __call__(self, r: Result, F_d):
        terms = self.terms(r, F_d)
        loss = sum(getattr(self, name) * value for name, value in terms.items())
        return loss + self.divergence * r.diverged.astype(loss.dtype)


# What jaximp.tune and evaluate score unless told (and the CLI's tune): tracking in position and
# orientation, 1 mm counting as 1 deg, and torque beyond the motor limits. On position alone the
# tuned rotational gains fall to their lower bounds and the wrist goes limp (#14).
DEFAULT = Objective(position=1.0, orientation=1.0, torque_limit=10.0)
# Their default where a scenario has a wall: the contact force's error as well, 1 N counting as
# 1 mm; without it the tuned gains tracked the wanted force worse than the original's (README, "Tuning").
DEFAULT_CONTACT = dataclasses.replace(DEFAULT, contact_force=1.0)
