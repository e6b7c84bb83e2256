"""Actuator and sensor non-idealities, the original's Simulink blocks, each optional.

Order in a control period: the law's torque goes through the transport delay, then the dead
zone, then saturation at the motor limits; sensor noise is added to the q/dq the law sees.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaximp.errors import JaximpError

SATURATIONS = (None, "clip", "smooth")
SMOOTH_KNEE = 0.9


@dataclasses.dataclass(frozen=True)
class Actuator:
    """Static actuator options (hashable, part of the compiled program).

    Attributes:
      saturation: ``"clip"`` (hard, the original's block), ``"smooth"`` (exact up to 90 % of the
        limit, then a tanh knee reaching the limit asymptotically; differentiable, with a slope
        that decays smoothly beyond the limit instead of vanishing, for gradient work) or ``None``.
      dead_zone: torque band (N m) around zero that produces nothing; outside it the torque is
        shifted towards zero by the band (Simulink's dead zone). 0 disables it.
      delay: transport delay in control periods (steps); the first ``delay`` steps apply zero.
      noise_q, noise_dq: standard deviation of additive Gaussian noise on the measured q (rad)
        and dq (rad/s). seed: key for the noise.

    Example:
      >>> Actuator(saturation="smooth", dead_zone=0.05, delay=2, noise_q=1e-4, seed=1)
      Actuator(saturation='smooth', dead_zone=0.05, delay=2, noise_q=0.0001, noise_dq=0.0, seed=1)
    """

    saturation: str | None = "clip"
    dead_zone: float = 0.0
    delay: int = 0
    noise_q: float = 0.0
    noise_dq: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.saturation not in SATURATIONS:
            raise JaximpError(f"unknown saturation {self.saturation!r}; choose one of {SATURATIONS}")
        if not (self.dead_zone >= 0):
            raise JaximpError(f"dead_zone must be >= 0 N m, got {self.dead_zone!r}")
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise JaximpError(f"delay must be a non-negative whole number of control periods, got {self.delay!r}")
        if not (self.noise_q >= 0 and self.noise_dq >= 0):
            raise JaximpError(f"sensor noise must be >= 0, got noise_q={self.noise_q!r}, noise_dq={self.noise_dq!r}")

    @property
    def noisy(self) -> bool:
        return self.noise_q > 0 or self.noise_dq > 0


def finite_limit(limit):
    """``(finite, safe)`` for torque limits that may hold inf: the mask of finite entries, and the
    limits with inf replaced by 1 so that divisions by them stay finite."""
    finite = jnp.isfinite(limit)
    return finite, jnp.where(finite, limit, 1.0)


def saturate(tau, limit, mode: str | None):
    """Limit ``tau (nv,)`` to ``[-limit, limit]`` (``limit`` may hold inf)."""
    if mode is None:
        return tau
    if mode == "clip":
        return jnp.clip(tau, -limit, limit)
    # Smooth: exact below SMOOTH_KNEE * limit, then a tanh knee up to the limit (C1), so torques in
    # normal operation are not distorted and the gradient beyond the limit decays instead of vanishing.
    finite, safe = finite_limit(limit)
    knee = SMOOTH_KNEE * safe
    width = (1.0 - SMOOTH_KNEE) * safe
    over = jnp.maximum(jnp.abs(tau) - knee, 0.0)
    soft = jnp.sign(tau) * (knee + width * jnp.tanh(over / width))
    return jnp.where(finite & (jnp.abs(tau) > knee), soft, tau)


def dead_zone(tau, width: float):
    """Zero inside ``[-width, width]``, ``tau - width * sign(tau)`` outside."""
    if width == 0:
        return tau
    return jnp.where(jnp.abs(tau) <= width, 0.0, tau - width * jnp.sign(tau))


def delay_push(buffer, tau):
    """Transport delay: push ``tau`` into the ``(n, nv)`` buffer, return ``(delayed tau, buffer)``."""
    if buffer.shape[0] == 0:
        return tau, buffer
    return buffer[0], jnp.concatenate([buffer[1:], tau[None]], axis=0)


def apply(actuator: Actuator, buffer, tau, limit):
    """The actuator chain for one period: ``(applied tau (nv,), new delay buffer)``."""
    tau, buffer = delay_push(buffer, tau)
    return saturate(dead_zone(tau, actuator.dead_zone), limit, actuator.saturation), buffer


def sensor_noise(actuator: Actuator, key, step, q, dq):
    """Measured ``(q, dq)``: the true state plus seeded Gaussian noise (step-indexed key)."""
    if not actuator.noisy:
        return q, dq
    kq, kdq = jax.random.split(jax.random.fold_in(key, step))
    return (
        q + actuator.noise_q * jax.random.normal(kq, q.shape, q.dtype),
        dq + actuator.noise_dq * jax.random.normal(kdq, dq.shape, dq.dtype),
    )
