"""Impedance control laws, pure functions of the arm, the MJX state, a reference sample and gains.

``"jt"`` (the original's law): ``tau = J^T (F_d + K e + B de) + qfrc_bias``, gravity, Coriolis and
centrifugal torques compensated with MJX's bias force.

``"full"`` (operational-space impedance): ``tau = J^T (Lambda (a_d - Jdot dq) + F_d + K e + B de)
+ qfrc_bias`` with the task-space inertia ``Lambda = (J M^-1 J^T)^-1``, so that the closed loop
is ``Lambda de_dot_dot + B de + K e = -F_ext``: the chosen spring and damper, with the arm's own
task inertia. Lambda is computed with damped least squares whose damping grows smoothly as the
smallest singular value of J drops below a threshold.

``"hybrid"`` (hybrid force/position, Raibert and Craig 1981): a selection of task axes (base
frame, or the tool's) is force-controlled, the others follow the impedance law. On a force axis the
commanded wrench is ``F_d + k_p e_F + k_i int e_F + B de`` with the force error ``e_F = F_d +
F_ext`` (``F_ext``, the measured wrench on the end effector, is the environment's reaction: at the
set point ``F_ext = -F_d``), the integral clamped to ``+-force_integral_limit`` (anti-windup) and
the damping ``B`` of that axis kept, so the arm does not bounce as it makes contact. The force is
measured one period late (the previous step's contact wrench), as a wrist sensor read by the
controller would be. With ``motion_law="full"`` the motion axes get the "full" law's task inertia
(Khatib's operational-space form): ``Lambda (Omega a_d - Jdot dq)``, ``Omega`` the motion axes.

``"admittance"``: an outer loop moves a compliant reference ``x_c = x_d + dx`` (the rotation
``exp(dx_rot) R_d``) by the virtual dynamics ``M_d ddx + B ddx_dot + K dx = F_ext + F_d`` under the
measured wrench (jaximp's signs: ``F_ext`` acts on the arm, so at the set point ``F_ext = -F_d``),
integrated once per period; an inner loop makes the arm follow ``x_c``. On a torque-driven arm
that is operational-space position control with ``inner_stiffness`` and ``inner_damping`` per
unit of task inertia; on an arm that keeps its position servos (``load_arm(...,
actuators="keep")``) it is the servos themselves, commanded to a joint target ``q_c`` that
closed-loop differential inverse kinematics (damped least squares, gain ``ik_gain``) moves along
``x_c``. Stiff and accurate in free space (the inner loop, not ``K``, sets the tracking), it is
the form position-controlled industrial arms run.

Here ``e = [p_d - p; log(R_d R^T)]`` and ``de = [v_d - v; w_d - w]`` (base axes).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import actuator as act
from jaximp import kinematics, linalg, pytree, rotation
from jaximp.staging import spd_factor, spd_solve, staged, stager
from jaximp.errors import JaximpError
from jaximp.observation import Needs

LAWS = ("jt", "full", "hybrid", "admittance")
FORCE_GAINS = ("force_kp", "force_ki")
# The laws' gains besides K, B and F_d: per task axis, optional (None: LawConfig's).
LAW_GAINS = FORCE_GAINS + ("M_d",)
GAIN_FIELDS = ("K", "B", "F_d") + LAW_GAINS
COMPENSATIONS = ("bias", "gravity")
FRAMES = ("base", "tool")


@pytree.register
@dataclasses.dataclass(frozen=True)
class Gains:
    """Impedance gains, validated on construction.

    Attributes:
      K: stiffness, ``(6,)`` diagonal or ``(6, 6)`` symmetric positive definite; translational
        rows in N/m, rotational in N m/rad. A leading batch axis ``(B, 6)`` / ``(B, 6, 6)`` holds B
        settings (for :func:`jaximp.sweep`); a ``(6, 6)`` array is always one matrix, so batch six
        diagonal settings as ``(6, 6, 6)`` matrices (as :mod:`jaximp.sampling` does).
      B: damping, same shapes (N s/m, N m s/rad).
      F_d: desired contact wrench ``(6,)`` (N, N m), default zero; ``(B, 6)`` when batched.
      force_kp, force_ki: the hybrid law's force gains per task axis of its force frame,
        proportional (N per N) and integral (1/s), non-negative (only the force axes read them).
      M_d: the admittance law's virtual inertia per task axis, positive (kg, kg m^2).
      Each of these three is a number or ``(6,)``, ``(B, 6)`` when batched; default None,
      :class:`LawConfig`'s ``force_kp``, ``force_ki`` and ``admittance_mass``. Given here, they
      are inputs of the compiled program: swept, tuned (:class:`jaximp.param.ForceGains`,
      :class:`jaximp.param.VirtualMass`) and differentiated like K and B.

    Example:
      >>> g = Gains(K=[100, 100, 100, 10, 10, 10], B=[10, 10, 10, 1, 1, 1])
      >>> g.batch_shape, g.F_d.tolist()
      ((), [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
      >>> Gains(K=[100] * 5, B=[10] * 6)
      Traceback (most recent call last):
      ...
      jaximp.errors.JaximpError: ...
    """

    K: jax.Array
    B: jax.Array
    F_d: jax.Array | None = None
    force_kp: jax.Array | None = None
    force_ki: jax.Array | None = None
    M_d: jax.Array | None = None

    def __post_init__(self):
        if not all(pytree.is_concrete(getattr(self, name)) for name in ("K", "B") + LAW_GAINS
                   if getattr(self, name) is not None):
            # Built from traced values (e.g. a tuning parameterisation, or a user's jax.grad):
            # not checked; numbers given beside them become arrays of the traced one's type.
            dtype = next(v for v in (getattr(self, n) for n in ("K", "B") + LAW_GAINS)
                         if v is not None and not pytree.is_concrete(v)).dtype
            for name in GAIN_FIELDS:
                value = getattr(self, name)
                if value is None:
                    continue
                value = value if isinstance(value, jax.Array) else jnp.asarray(value, dtype)
                if name in LAW_GAINS and value.ndim == 0:
                    value = jnp.broadcast_to(value, _batch(self.K) + (6,))
                object.__setattr__(self, name, value)
            if self.F_d is None:
                object.__setattr__(self, "F_d", jnp.zeros(_batch(self.K) + (6,), self.K.dtype))
            return
        K = _gain_array(self.K, "K")
        B = _gain_array(self.B, "B")
        F_d = np.zeros(6) if self.F_d is None else np.asarray(self.F_d, dtype=float)
        if F_d.shape[-1:] != (6,) or F_d.ndim > 2 or not np.all(np.isfinite(F_d)):
            raise JaximpError(f"F_d must be a finite (6,) wrench [Fx, Fy, Fz, Mx, My, Mz] (or (B, 6)), got shape {F_d.shape}")
        law = {name: _axis_gain_array(getattr(self, name), name) for name in LAW_GAINS if getattr(self, name) is not None}
        # One batch shape for all, so every leaf can be vmapped along axis 0.
        shapes = [_batch(K), _batch(B), F_d.shape[:-1]] + [a.shape[:-1] for a in law.values()]
        try:
            batch = np.broadcast_shapes(*shapes)
        except ValueError:
            raise JaximpError(f"K, B, F_d{''.join(', ' + n for n in law)} have incompatible batch shapes {shapes}") from None
        object.__setattr__(self, "K", np.broadcast_to(K, batch + K.shape[len(_batch(K)) :]).copy())
        object.__setattr__(self, "B", np.broadcast_to(B, batch + B.shape[len(_batch(B)) :]).copy())
        object.__setattr__(self, "F_d", np.broadcast_to(F_d, batch + (6,)).copy())
        for name, a in law.items():
            object.__setattr__(self, name, np.broadcast_to(a, batch + (6,)).copy())

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return _batch(self.K)

    def matrices(self):
        """``(K (..., 6, 6), B (..., 6, 6))`` whatever form the gains were given in."""
        return as_matrix(self.K), as_matrix(self.B)


def _is_matrix(a) -> bool:
    return a.ndim >= 2 and a.shape[-2:] == (6, 6)


def _batch(a) -> tuple[int, ...]:
    return a.shape[:-2] if _is_matrix(a) else a.shape[:-1]


def as_matrix(g):
    """A ``(..., 6)`` diagonal or ``(..., 6, 6)`` gain as a ``(..., 6, 6)`` matrix."""
    g = jnp.asarray(g)
    return g if _is_matrix(g) else g[..., :, None] * jnp.eye(6, dtype=g.dtype)


def _axis_gain_array(value, name: str) -> np.ndarray:
    """One of :data:`LAW_GAINS` as ``(6,)`` or ``(B, 6)``, checked."""
    a = np.asarray(value, dtype=float)
    unit = {"force_kp": "N per N", "force_ki": "1/s", "M_d": "kg and kg m^2"}[name]
    if not (a.ndim == 0 or (a.shape[-1:] == (6,) and a.ndim <= 2)):
        raise JaximpError(f"{name} must be a number or one value per task axis, (6,) or (B, 6) ({unit}); got shape {a.shape}")
    if name == "M_d" and not np.all(np.isfinite(a) & (a > 0)):
        raise JaximpError(f"{name} must be finite and positive ({unit}); got {a.tolist()}")
    if not np.all(np.isfinite(a) & (a >= 0)):
        raise JaximpError(f"{name} must be finite and non-negative ({unit}); got {a.tolist()}")
    return np.broadcast_to(a, a.shape if a.ndim else (6,))


def _gain_array(value, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    unit = "N/m and N m/rad" if name == "K" else "N s/m and N m s/rad"
    if not (a.shape[-1:] == (6,) and a.ndim <= 3):
        raise JaximpError(
            f"{name} must be a (6,) diagonal or a (6, 6) matrix ({unit}), optionally with a leading batch "
            f"axis; got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise JaximpError(f"{name} contains NaN or inf: {a!r}")
    if _is_matrix(a):
        if not np.allclose(a, np.swapaxes(a, -1, -2), rtol=1e-9, atol=1e-9):
            raise JaximpError(f"{name} must be symmetric")
        eig = np.linalg.eigvalsh(a)
        if np.any(eig <= 0):
            raise JaximpError(f"{name} must be positive definite; smallest eigenvalue {eig.min():.3g}")
    else:
        if a.ndim > 2:
            raise JaximpError(f"{name} as diagonals must be (6,) or (B, 6), got shape {a.shape}")
        if np.any(a <= 0):
            raise JaximpError(f"{name} must be positive ({unit}); got {a.tolist()}")
    return a


@dataclasses.dataclass(frozen=True)
class LawConfig:
    """Static options of the control law.

    Attributes:
      law: ``"jt"``, ``"full"``, ``"hybrid"`` or ``"admittance"`` (see the module docstring).
      singular_threshold: smallest singular value of J (m or rad per rad) below which damped least
        squares starts damping Lambda's inversion.
      max_damping: damping ``lambda`` reached as the smallest singular value goes to zero.
      null_stiffness, null_damping: null-space posture gains for arms with more than 6 joints
        (N m/rad, N m s/rad), pulling towards ``rest`` (default: the arm's home configuration).
      compensation: ``"bias"`` adds MJX's full bias force ``C(q, dq) dq + g(q)`` (the original's
        law); ``"gravity"`` adds ``g(q)`` only, the textbook passive form (the closed loop then
        dissipates the sum of kinetic and spring energy).
      compensate_friction: also cancel the model's own joint friction: its viscous damping
        ``D dq`` and, smoothly, its friction loss ``f tanh(dq / friction_speed)`` (a servo-level
        damping such as Menagerie's UR5e's 200 N m s/rad otherwise swamps the commanded damping).
      friction_speed: joint speed (rad/s or m/s) over which the friction-loss compensation
        reaches its full value.
      force_axes: for ``law="hybrid"``, which of the 6 task axes ``[x, y, z, rx, ry, rz]`` are
        force-controlled (default: z, pressing on a table).
      force_frame: the frame of those axes: ``"base"`` or ``"tool"`` (the end-effector site's,
        turning with it: pressing along the tool's own axis).
      motion_law: for ``law="hybrid"``, the impedance law on the motion axes: ``"jt"`` or
        ``"full"`` (with the task inertia, Khatib's operational-space form).
      force_kp: proportional gain on the force error (dimensionless, N per N), on every force
        axis, for gains that do not give their own (:class:`Gains` ``force_kp``).
      force_ki: integral gain on the force error (1/s), likewise (:class:`Gains` ``force_ki``).
      force_integral_limit: bound on the force-error integral's contribution (N, N m): the
        anti-windup clamp.
      admittance_mass: for ``law="admittance"``, the virtual inertia ``M_d`` of the compliant
        reference: translational (kg) and rotational (kg m^2), for gains that do not give their
        own (:class:`Gains` ``M_d``).
      inner_stiffness, inner_damping: the admittance law's inner position loop, per unit of task
        inertia (1/s^2 and 1/s; the defaults give a critically damped 8 Hz loop).
      ik_gain: the admittance law's differential-IK gain on an arm driven by its own position
        servos (1/s): how fast the joint target corrects the pose error it measures (the servos'
        lag and gravity sag).

    Example:
      >>> LawConfig(law="full", singular_threshold=0.02, null_stiffness=5.0).law
      'full'
    """

    law: str = "jt"
    compensation: str = "bias"
    singular_threshold: float = 0.05
    max_damping: float = 0.05
    null_stiffness: float = 10.0
    null_damping: float = 2.0
    compensate_friction: bool = False
    friction_speed: float = 0.01
    force_axes: tuple[bool, ...] = (False, False, True, False, False, False)
    force_frame: str = "base"
    motion_law: str = "jt"
    force_kp: float = 0.5
    force_ki: float = 20.0
    force_integral_limit: float = 50.0
    admittance_mass: tuple[float, float] = (10.0, 1.0)
    inner_stiffness: float = 2500.0
    inner_damping: float = 100.0
    ik_gain: float = 20.0

    def __post_init__(self):
        if self.law not in LAWS:
            raise JaximpError(f"unknown law {self.law!r}; choose one of {LAWS}")
        if self.compensation not in COMPENSATIONS:
            raise JaximpError(f"unknown compensation {self.compensation!r}; choose one of {COMPENSATIONS}")
        for name in ("singular_threshold", "max_damping", "friction_speed"):
            if not getattr(self, name) > 0:
                raise JaximpError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("null_stiffness", "null_damping", "force_kp", "force_ki", "force_integral_limit"):
            if not getattr(self, name) >= 0:
                raise JaximpError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if self.force_frame not in FRAMES:
            raise JaximpError(f"unknown force_frame {self.force_frame!r}; choose one of {FRAMES}")
        if self.motion_law not in ("jt", "full"):
            raise JaximpError(f"unknown motion_law {self.motion_law!r}; choose 'jt' or 'full'")
        for name in ("inner_stiffness", "inner_damping", "ik_gain"):
            if not getattr(self, name) > 0:
                raise JaximpError(f"{name} must be positive, got {getattr(self, name)!r}")
        mass = tuple(self.admittance_mass)
        if len(mass) != 2 or not all(isinstance(m, (int, float)) and m > 0 for m in mass):
            raise JaximpError(f"admittance_mass must be 2 positive numbers (translational kg, rotational kg m^2), "
                              f"got {self.admittance_mass!r}")
        object.__setattr__(self, "admittance_mass", tuple(float(m) for m in mass))
        axes = tuple(self.force_axes)
        if len(axes) != 6 or not all(isinstance(a, (bool, np.bool_)) for a in axes):
            raise JaximpError(f"force_axes must be 6 booleans, one per task axis [x, y, z, rx, ry, rz], got {self.force_axes!r}")
        object.__setattr__(self, "force_axes", tuple(bool(a) for a in axes))
        if self.law == "hybrid" and not any(axes):
            raise JaximpError("law='hybrid' needs at least one force-controlled axis in force_axes (else use law='jt')")


def _times(g, v):
    """A diagonal ``(6,)`` or full ``(6, 6)`` gain times ``v (6,)``."""
    return linalg.matvec(g, v) if _is_matrix(g) else g * v


def impedance_wrench(gains: Gains, e, de):
    """``F_d + K e + B de`` ``(6,)`` for diagonal or full gains."""
    return gains.F_d + _times(gains.K, e) + _times(gains.B, de)


def dls_damping(s_min_sq, config: LawConfig):
    """Damping ``lambda^2`` of damped least squares from ``s_min_sq``, the square of the smallest
    singular value of J (the smallest eigenvalue of ``J J^T``): zero while the singular value is
    above the threshold, growing smoothly (C1, also in ``s_min_sq``) to ``max_damping^2`` as it
    goes to zero."""
    ratio_sq = jnp.clip(s_min_sq / config.singular_threshold**2, 0.0, 1.0)
    return config.max_damping**2 * (1.0 - ratio_sq) ** 2


def smallest_singular_value_sq(J, stage=None):
    """Square of the smallest singular value of ``J (6, nv)`` (:func:`jaximp.linalg.smallest_eigenvalue`
    of ``J J^T``, no LAPACK call, ``stage`` passed on); zero for an arm with fewer than 6 joints,
    whose 6-D task always has a singular direction."""
    if J.shape[1] < 6:
        return jnp.zeros((), J.dtype)
    return linalg.smallest_eigenvalue(linalg.gram(J), stage=stage)


def needs(config: LawConfig, nv: int, servo_driven: bool = False):
    """Which optional quantities (:class:`jaximp.observation.Needs`) the law reads (on an arm
    driven by its own servos, ``servo_driven``, the admittance law reads only the pose and J)."""
    if servo_driven:
        return Needs()
    task_inertia = config.law in ("full", "admittance") or (config.law == "hybrid" and config.motion_law == "full")
    return Needs(minv_jt=task_inertia or nv > 6 or config.compensate_friction, jdot_dq=task_inertia,
                 gravity=config.compensation == "gravity")


def check_arm(config: LawConfig, arm) -> None:
    """Refuse a law the arm cannot run: on an arm that keeps its position servos only the
    admittance law, which commands joint positions, applies."""
    if not arm.servo_driven:
        return
    if config.law != "admittance":
        raise JaximpError(f"{arm.name} keeps the file's position servos (load_arm(..., actuators='keep')), which take "
                          f"joint positions, and law={config.law!r} commands joint torques: use law='admittance', or "
                          "load the arm with actuators='replace' (the default)")
    if config.compensate_friction:
        raise JaximpError(f"{arm.name} is driven by its own servos: jaximp commands no torque that could cancel the "
                          "joints' friction; drop compensate_friction")


def joint_friction(damping, frictionloss, dq, speed, dq_step=0.0):
    """``(nv,)`` torque that cancels the model's joint damping ``damping * (dq + dq_step)`` and,
    smoothed, its friction loss ``frictionloss * tanh(dq / speed)`` (``damping``,
    ``frictionloss``: ``(nv,)`` constants of the model). The simulators integrate damping
    implicitly, at the end of the step's velocity: ``dq_step`` is the velocity change the law
    expects over the step, so the cancellation is exact there."""
    damping, frictionloss = jnp.asarray(damping, dq.dtype), jnp.asarray(frictionloss, dq.dtype)
    return damping * (dq + dq_step) + frictionloss * jnp.tanh(dq / speed)


def initial_state(config: LawConfig, q0):
    """The law's own state at the start of a run at ``q0 (nv,)``: the admittance law's compliant
    offset and its rate, then its joint target (``(12 + nv,)``: zeros, then ``q0``); the hybrid
    law's force-error integral ``(6,)`` (zeros; unused by the other laws)."""
    if config.law == "admittance":
        return jnp.concatenate([jnp.zeros(12, q0.dtype), q0])
    return jnp.zeros(6, q0.dtype)


def _admittance_acceleration(config: LawConfig, gains: Gains, state, force):
    """``ddx (6,)`` of the compliant offset ``state = (dx, ddx_dot, ...)`` under the measured wrench."""
    dx, dv = state[:6], state[6:12]
    m = jnp.repeat(jnp.asarray(config.admittance_mass, state.dtype), 3) if gains.M_d is None else gains.M_d
    return (force + gains.F_d - _times(gains.K, dx) - _times(gains.B, dv)) / m


def _compliant_error(ref, state, obs):
    """The pose error ``(6,)`` to the admittance law's compliant reference ``x_d + dx``, and that
    reference's twist ``(6,)``."""
    p_d, R_d, v_d, _ = ref
    dx, dv = state[:6], state[6:12]
    return kinematics.pose_error(p_d + dx[:3], rotation.exp(dx[3:]) @ R_d, obs.position, obs.rotation), v_d + dv


def _tool_frame(config: LawConfig, obs):
    """``(6, 6)`` from the force axes' frame to the base frame (identity for ``"base"``)."""
    if config.force_frame == "base":
        return None
    zero = jnp.zeros((3, 3), obs.rotation.dtype)
    return jnp.block([[obs.rotation, zero], [zero, obs.rotation]])


def _to_axes(frame, v):
    return v if frame is None else frame.T @ v


def _from_axes(frame, v):
    return v if frame is None else frame @ v


def _select(config: LawConfig, frame, v):
    """The part of the base-frame vector ``v (6,)`` along the force axes."""
    S = jnp.asarray(config.force_axes, v.dtype)
    return _from_axes(frame, S * _to_axes(frame, v))


def advance_state(config: LawConfig, gains: Gains, state, obs, ref, force, dt, servo=None, token=None):
    """The law's state one control period on, given the observation, the reference sample, the
    measured external wrench ``force (6,)`` and the period ``dt`` (s).

    The hybrid law integrates its force error on the force axes (in their frame), clamped so the
    integral term stays within ``force_integral_limit`` (anti-windup). The admittance law moves
    its compliant offset; on an arm driven by its own servos (``servo``, the arrays of
    :func:`jaximp.model_files.servo_table`) it also moves the servos' joint target by
    differential IK, kept within their control range.
    """
    if config.law == "admittance":
        # Semi-implicit Euler: the rate first, then the offset with the new rate.
        dv = state[6:12] + dt * _admittance_acceleration(config, gains, state, force)
        offset = jnp.concatenate([state[:6] + dt * dv, dv])
        q_c = state[12:]
        if servo is not None:
            e_c, v_c = _compliant_error(ref, offset, obs)
            J = obs.jacobian
            stage = stager(token)
            # Damped least squares, J^T (J J^T + lambda^2 I)^-1 u, damped near singularities.
            A = stage(_task_inertia_inverse, J, J.T, dls_damping(smallest_singular_value_sq(J, stage), config))
            y, = spd_solve(token, spd_factor(token, A), A, [linalg.unstack(v_c + config.ik_gain * e_c)])
            lo, hi = (jnp.asarray(servo["ctrlrange"][:, i], q_c.dtype) for i in (0, 1))
            q_c = jnp.clip(q_c + dt * linalg.rmatvec(J, jnp.stack(y)), lo, hi)
        return jnp.concatenate([offset, q_c])
    if config.law != "hybrid":
        return state
    S = jnp.asarray(config.force_axes, state.dtype)
    _, ki = _force_gains(config, gains, state.dtype)
    limit = config.force_integral_limit / jnp.maximum(ki, 1e-12)
    error = _to_axes(_tool_frame(config, obs), gains.F_d + force)
    return jnp.clip(state + dt * S * error, -limit, limit)


def _force_gains(config: LawConfig, gains: Gains, dtype):
    """The hybrid law's ``(k_p, k_i)``, ``(6,)`` each along the force frame's axes: the gains'
    own, else the config's on every axis."""
    return tuple(jnp.full(6, getattr(config, name), dtype) if getattr(gains, name) is None else getattr(gains, name)
                 for name in FORCE_GAINS)


def torque(obs, ref, gains: Gains, config: LawConfig, rest, token=None, friction=None, state=None, force=None, servo=None):
    """Joint torques ``(nv,)`` of the chosen law.

    Args:
      obs: :class:`jaximp.observation.Observation` of the state (with what :func:`needs` asks for).
      ref: reference sample ``(p_d (3,), R_d (3, 3), v_d (6,), a_d (6,))``.
      rest: ``(nv,)`` null-space rest posture (used when nv > 6).
      token: see :func:`jaximp.staging.staged`; the small solves are staged with it (speed only:
        unstaged, XLA fuses each factor entry into every consumer and recomputes it there).
      friction: ``(damping (nv,), frictionloss (nv,), step)`` of the model and the physics step
        (s), for ``config.compensate_friction``.
      state, force: for the hybrid and admittance laws: their state (from :func:`advance_state`)
        and the measured external wrench ``(6,)``.
      servo: the arm's own position servos (:func:`jaximp.model_files.servo_table`) when it keeps
        them; the admittance law's torque is then theirs, at its joint target.
    """
    if servo is not None:
        return act.servo_torque(servo, state[12:], obs.qpos, obs.qvel)
    stage = stager(token)
    p_d, R_d, v_d, a_d = ref
    e = kinematics.pose_error(p_d, R_d, obs.position, obs.rotation)
    de = v_d - obs.twist
    F = impedance_wrench(gains, e, de)
    if config.law == "hybrid":
        frame = _tool_frame(config, obs)
        kp, ki = _force_gains(config, gains, e.dtype)
        F = F + _select(config, frame, gains.F_d + _from_axes(frame, kp * _to_axes(frame, gains.F_d + force)) + _times(gains.B, de) - F) \
            + _from_axes(frame, ki * state)
        # Khatib's form: the task inertia accelerates the motion axes only.
        a_d = a_d - _select(config, frame, a_d)
    J = obs.jacobian
    if config.law == "admittance":
        # The inner loop: follow the compliant reference as a stiff, inertia-weighted spring.
        e_c, v_c = _compliant_error(ref, state, obs)
        a_d = a_d + _admittance_acceleration(config, gains, state, force) + config.inner_stiffness * e_c \
            + config.inner_damping * (v_c - obs.twist)
        F = jnp.zeros_like(F)
    if needs(config, J.shape[1]).jdot_dq:
        # Unrolled Cholesky of the SPD J M^-1 J^T + lambda^2 I: no LAPACK call in the step.
        lam_sq = dls_damping(smallest_singular_value_sq(J, stage), config)
        A = stage(_task_inertia_inverse, J, obs.minv_jt, lam_sq)
        F = F + jnp.stack(spd_solve(token, spd_factor(token, A), A, [linalg.unstack(a_d - obs.jdot_dq)])[0])
    tau = linalg.rmatvec(J, F) + (obs.bias if config.compensation == "bias" else obs.gravity)
    if J.shape[1] > 6:
        tau = tau + _null_space_torque(obs, config, rest, token)
    if config.compensate_friction:
        damping, frictionloss, step = friction
        # Over one step the law expects qacc = M^-1 J^T F (the null-space torque aside).
        tau = tau + joint_friction(damping, frictionloss, obs.qvel, config.friction_speed, step * linalg.matvec(obs.minv_jt, F))
    return tau


def _task_inertia_inverse(J, minv_jt, shift):
    """``J M^-1 J^T + shift I`` as nested lists of entries (symmetric, each computed once)."""
    a, b = linalg.entries(J), linalg.entries(minv_jt)
    A = [[None] * 6 for _ in range(6)]
    for i in range(6):
        for j in range(i + 1):
            A[i][j] = A[j][i] = linalg.total(*(x * b[k][j] for k, x in enumerate(a[i])), shift if i == j else 0.0)
    return A


def _null_space_torque(obs, config: LawConfig, rest, token):
    """Posture torque projected so it produces no end-effector acceleration: ``N^T tau0`` with the
    dynamically consistent ``N = I - Jbar J``, ``Jbar = M^-1 J^T Lambda``, so
    ``N^T tau0 = tau0 - J^T Lambda (M^-1 J^T)^T tau0`` (one small Cholesky solve)."""
    tau0 = config.null_stiffness * (rest - obs.qpos) - config.null_damping * obs.qvel
    A = staged(_task_inertia_inverse, token, obs.jacobian, obs.minv_jt, 1e-6)
    y, = spd_solve(token, spd_factor(token, A), A, [linalg.unstack(linalg.rmatvec(obs.minv_jt, tau0))])
    return tau0 - linalg.rmatvec(obs.jacobian, jnp.stack(y))
