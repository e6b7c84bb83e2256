"""Actuator, sensor and joint non-idealities: the original's Simulink blocks and what a real
arm adds, each optional.

The law sees measured joints: the true ``q`` plus sensor noise, rounded to the encoder's
resolution; its velocity is the true ``dq`` (plus noise) or, with a velocity filter, the
low-passed finite difference of the measured ``q``. Its torque goes through the transport delay,
the dead zone, saturation at the motor limits and the motor's first-order torque lag; the joints
then add their friction (smooth Coulomb plus viscous, at the true velocity of each physics step).
:meth:`Actuator.realistic` turns on all of them with typical values.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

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
      quantization: encoder resolution (rad): the measured q is rounded to multiples of it. 0: none.
      velocity_filter: cutoff (Hz) of a first-order low-pass on the finite difference of the
        measured q, the velocity the law then sees (instead of the true dq). None: the true dq.
      motor_lag: time constant (s) of the first-order lag between the saturated command and the
        motor's torque (the current loop). 0: none.
      coulomb, viscous: joint friction, one value for every joint or one per joint (N m, and
        N m s/rad): ``coulomb tanh(dq / coulomb_speed) + viscous dq`` opposes the motion.
      coulomb_speed: speed (rad/s) over which the Coulomb term turns smoothly through zero.

    Example:
      >>> Actuator(saturation="smooth", dead_zone=0.05, delay=2, noise_q=1e-4, seed=1).delay
      2
      >>> Actuator(velocity_filter=-5.0)
      Traceback (most recent call last):
      ...
      jaximp.errors.JaximpError: velocity_filter must be a cutoff frequency > 0 Hz (or None for the true velocity), got -5.0
    """

    saturation: str | None = "clip"
    dead_zone: float = 0.0
    delay: int = 0
    noise_q: float = 0.0
    noise_dq: float = 0.0
    seed: int = 0
    quantization: float = 0.0
    velocity_filter: float | None = None
    motor_lag: float = 0.0
    coulomb: float | tuple = 0.0
    viscous: float | tuple = 0.0
    coulomb_speed: float = 0.05

    def __post_init__(self):
        if self.saturation not in SATURATIONS:
            raise JaximpError(f"unknown saturation {self.saturation!r}; choose one of {SATURATIONS}")
        if not (self.dead_zone >= 0):
            raise JaximpError(f"dead_zone must be >= 0 N m, got {self.dead_zone!r}")
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise JaximpError(f"delay must be a non-negative whole number of control periods, got {self.delay!r}")
        if not (self.noise_q >= 0 and self.noise_dq >= 0):
            raise JaximpError(f"sensor noise must be >= 0, got noise_q={self.noise_q!r}, noise_dq={self.noise_dq!r}")
        if not (self.quantization >= 0):
            raise JaximpError(f"quantization must be an encoder resolution >= 0 rad, got {self.quantization!r}")
        if self.velocity_filter is not None and not (self.velocity_filter > 0 and np.isfinite(self.velocity_filter)):
            raise JaximpError(f"velocity_filter must be a cutoff frequency > 0 Hz (or None for the true velocity), "
                              f"got {self.velocity_filter!r}")
        if not (self.motor_lag >= 0):
            raise JaximpError(f"motor_lag must be a time constant >= 0 s, got {self.motor_lag!r}")
        for name in ("coulomb", "viscous"):
            value = getattr(self, name)
            if isinstance(value, (list, np.ndarray)):
                object.__setattr__(self, name, value := tuple(float(v) for v in np.ravel(value)))
            if not np.all(np.asarray(value, float) >= 0):
                raise JaximpError(f"{name} friction must be >= 0 (one value, or one per joint), got {value!r}")
        if not (self.coulomb_speed > 0):
            raise JaximpError(f"coulomb_speed must be > 0 rad/s, got {self.coulomb_speed!r}")

    @classmethod
    def realistic(cls, arm=None, **changes) -> "Actuator":
        """Every non-ideality on, with values typical of a torque-controlled arm at a 1 kHz loop
        (any of them overridden by ``changes``):

        - ``delay=1`` control period of transport delay (sensing, computing and sending a torque
          take one cycle of a 1 kHz interface);
        - ``quantization=2 pi / 2**16`` rad (a 16-bit joint encoder, about 1e-4 rad);
        - ``velocity_filter=50`` Hz on the finite-difference velocity, as drives estimate it;
        - ``motor_lag=0.5e-3`` s, a current loop of about 300 Hz bandwidth;
        - smooth ``saturation`` at the motor limits;
        - joint friction: the arm's published values when its model has them (the bundled PUMA
          560's ``jaximp_frictionloss`` and ``jaximp_damping``, Corke and Armstrong-Helouvry 1994,
          referred to the joint side), else none.
        """
        coulomb = viscous = 0.0
        if arm is not None:
            numeric = {arm.mj_model.numeric(i).name: np.array(arm.mj_model.numeric(i).data) for i in range(arm.mj_model.nnumeric)}
            if "jaximp_frictionloss" in numeric and "jaximp_damping" in numeric:
                coulomb, viscous = tuple(numeric["jaximp_frictionloss"].tolist()), tuple(numeric["jaximp_damping"].tolist())
        values = dict(saturation="smooth", delay=1, quantization=2 * np.pi / 2**16, velocity_filter=50.0, motor_lag=0.5e-3,
                      coulomb=coulomb, viscous=viscous)
        return cls(**{**values, **changes})

    @property
    def noisy(self) -> bool:
        return self.noise_q > 0 or self.noise_dq > 0

    @property
    def measured(self) -> bool:
        """Whether the law sees anything other than the true state."""
        return self.noisy or self.quantization > 0 or self.velocity_filter is not None

    @property
    def has_friction(self) -> bool:
        return bool(np.any(np.asarray(self.coulomb) > 0) or np.any(np.asarray(self.viscous) > 0))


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


def quantize(q, resolution: float):
    """``q`` rounded to multiples of ``resolution`` (an encoder's counts); unchanged for 0. The
    derivative is the identity (a straight-through estimate): rounding's own is zero almost
    everywhere, which would cut every gradient through the measurement."""
    if resolution == 0:
        return q
    return q + jax.lax.stop_gradient(resolution * jnp.round(q / resolution) - q)


def initial_sensor(actuator: Actuator, q0, dq0):
    """The sensor's state before the first period: ``(last measured q, velocity estimate)``."""
    return quantize(q0, actuator.quantization), dq0


def measure(actuator: Actuator, key, step, q, dq, sensor, period: float):
    """What the law sees: ``(q_meas, dq_meas, new sensor state)`` for the true ``q, dq (nv,)``,
    ``sensor`` from :func:`initial_sensor` or the previous period, ``period`` the control period (s)."""
    q_meas, dq_meas = sensor_noise(actuator, key, step, q, dq)
    q_meas = quantize(q_meas, actuator.quantization)
    if actuator.velocity_filter is not None:
        q_last, dq_last = sensor
        # Exact discretisation of the first-order low-pass on the backward difference.
        a = float(np.exp(-2 * np.pi * actuator.velocity_filter * period))
        dq_meas = a * dq_last + (1 - a) * (q_meas - q_last) / period
    return q_meas, dq_meas, (q_meas, dq_meas)


def motor(actuator: Actuator, tau_motor, tau, period: float):
    """The motor's torque after one period of its first-order lag towards the command ``tau``
    (exact for a command held over the period); ``tau`` itself without a lag."""
    if actuator.motor_lag == 0:
        return tau
    a = float(np.exp(-period / actuator.motor_lag))
    return a * tau_motor + (1 - a) * tau


def friction(actuator: Actuator, dq):
    """Joint friction torque ``(nv,)`` at velocity ``dq``, opposing the motion (subtract it)."""
    coulomb = jnp.asarray(actuator.coulomb, dq.dtype)
    viscous = jnp.asarray(actuator.viscous, dq.dtype)
    return coulomb * jnp.tanh(dq / actuator.coulomb_speed) + viscous * dq


def servo_torque(servo: dict, ctrl, q, dq):
    """Joint torques ``(nv,)`` of MuJoCo position servos (``servo``: the arrays of
    :func:`jaximp.model_files.servo_table`) commanded to ``ctrl (nv,)`` at ``q, dq (nv,)``, as
    MuJoCo computes them: ``force = gain ctrl + b0 + b1 (gear q) + b2 (gear dq)``, the control
    clipped to its ctrlrange and the force to its forcerange, times the gear."""
    const = {k: jnp.asarray(v, q.dtype) for k, v in servo.items()}
    gear, bias = const["gear"], const["bias"]
    ctrl = jnp.clip(ctrl, const["ctrlrange"][:, 0], const["ctrlrange"][:, 1])
    force = const["gain"] * ctrl + bias[:, 0] + bias[:, 1] * gear * q + bias[:, 2] * gear * dq
    return gear * jnp.clip(force, const["forcerange"][:, 0], const["forcerange"][:, 1])
