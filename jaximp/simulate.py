"""``simulate``: validate, pick the initial state, compile once per arm and options, run."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import actuator as act
from jaximp.engines import ENGINES, MjxEngine, make_engine
from jaximp import compile as _compile
from jaximp import control, rollout, scene, stability
from jaximp.arm import Arm
from jaximp.errors import JaximpError, SimulationWarning
from jaximp.ik import reach, solve_ik
from jaximp.result import ILL_CONDITIONED, Result, ill_conditioned_windows
from jaximp.schedule import ContactGains, GainSchedule
from jaximp.trajectory import Reference


@functools.lru_cache(maxsize=64)
def _compiled(arm: Arm, dt: float, config: rollout.SimConfig, x64: bool, checkpoint: bool):
    del x64  # cache key: the model's float precision
    engine = make_engine(arm, config.physics_step(dt), config.wall, config.engine)

    def run(reference, gains, q0, dq0, f_ext):
        return rollout.rollout(engine, config, reference, gains, q0, dq0, f_ext, checkpoint=checkpoint)

    return _compile.jit(run)


def make_config(
    *, law="jt", actuator=None, scene_=None, law_config=None, max_speed=100.0, engine="auto", substeps=1
) -> rollout.SimConfig:
    """Build and validate a :class:`jaximp.rollout.SimConfig` from user-facing options."""
    if law_config is None:
        law_config = control.LawConfig(law=law)
    elif law_config.law != law:
        law_config = control.LawConfig(**{**law_config.__dict__, "law": law})
    if actuator is None:
        actuator = act.Actuator()
    if not isinstance(actuator, act.Actuator):
        raise JaximpError(f"actuator must be a jaximp.Actuator, got {type(actuator).__name__}")
    if scene_ is not None and not isinstance(scene_, scene.Wall):
        raise JaximpError(f"scene must be a jaximp.Wall or None, got {scene_!r}")
    if not max_speed > 0:
        raise JaximpError(f"max_speed must be positive, got {max_speed!r}")
    if engine not in ENGINES:
        raise JaximpError(f"unknown engine {engine!r}; choose one of {ENGINES}")
    if not (isinstance(substeps, (int, np.integer)) and not isinstance(substeps, bool) and substeps >= 1):
        raise JaximpError(f"substeps must be a positive integer (physics steps per control period), got {substeps!r}")
    return rollout.SimConfig(law=law_config, actuator=actuator, wall=scene_, max_speed=float(max_speed), engine=engine,
                             substeps=int(substeps))


def prepare_inputs(arm: Arm, reference: Reference, q0, dq0, f_ext, dt):
    """Checked, float-typed arrays for the rollout: ``(reference tuple, q0, dq0, f_ext, dt)``."""
    if not isinstance(reference, Reference):
        raise JaximpError(f"reference must be a jaximp Reference (see jaximp.quintic), got {type(reference).__name__}")
    T = len(reference)
    if T < 2:
        raise JaximpError("reference needs at least 2 samples")
    if _traced(reference.time):
        if dt is None:
            raise JaximpError("the reference's time stamps are traced (differentiated or vmapped): pass dt= to simulate")
        ref_dt = dt
    else:
        ref_dt = reference.dt
    if dt is None:
        dt = ref_dt
    if not (np.isfinite(dt) and dt > 0):
        raise JaximpError(f"dt must be positive, got {dt!r}")
    if abs(dt - ref_dt) > 1e-9 * max(dt, 1e-12):
        raise JaximpError(f"dt={dt} differs from the reference's sample step {ref_dt}; resample the reference at dt")
    if not _traced(reference.position):
        _warn_out_of_reach(arm, reference)
    if q0 is None:
        if _traced(reference.position) or _traced(reference.rotation):
            raise JaximpError("the reference is traced (differentiated or vmapped): pass q0= (inverse kinematics runs outside traces)")
        q0 = solve_ik(arm, np.asarray(reference.position[0]), np.asarray(reference.rotation[0]))
    q0 = _checked(q0, (arm.nv,), "q0")
    if not _traced(q0):
        lo, hi = arm.joint_range.T
        outside = np.flatnonzero((q0 < lo - 1e-9) | (q0 > hi + 1e-9))
        if outside.size:
            names = [arm.joint_names[i] for i in outside]
            raise JaximpError(f"q0 is outside the joint limits at {names}: {q0[outside].tolist()} not in {arm.joint_range[outside].tolist()}")
    dq0 = np.zeros(arm.nv) if dq0 is None else _checked(dq0, (arm.nv,), "dq0")
    f_ext = np.zeros((T, 6)) if f_ext is None else _checked(f_ext, (T, 6), "f_ext", f"(T, 6) = ({T}, 6) to match the reference")
    dtype = float_dtype()
    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    ref = (cast(reference.time), cast(reference.position), cast(reference.rotation), cast(reference.velocity), cast(reference.acceleration))
    return ref, cast(q0), cast(dq0), cast(f_ext), float(dt)


def _warn_out_of_reach(arm: Arm, reference: Reference) -> None:
    """Warn when the reference's position leaves :func:`jaximp.ik.reach`'s ball, where no joint
    angles put the end effector: the run goes on (its start is checked by inverse kinematics), but
    the arm cannot follow there and its error says only that."""
    center, radius = reach(arm)
    distance = np.linalg.norm(np.asarray(reference.position)[:, :3] - center, axis=-1)
    out = np.flatnonzero(distance > radius)
    if out.size:
        time = np.asarray(reference.time)
        warnings.warn(
            f"the reference leaves {arm.name}'s reach during t = {time[out[0]]:.3f}-{time[out[-1]]:.3f} s: it goes "
            f"{distance.max():.3g} m from the first joint's anchor, and the arm reaches at most {radius:.3g} m, "
            "so the arm cannot follow it there; check the reference's poses (metres, in the arm's base frame)",
            SimulationWarning, stacklevel=4,
        )


def _traced(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def _checked(value, shape: tuple, name: str, what: str | None = None):
    """``value`` as a float array of ``shape``, finite; traced values (a user's ``jax.grad`` or
    ``vmap`` with respect to them) are checked for shape only."""
    what = what or f"{shape} for this arm"
    v = value if _traced(value) else np.asarray(value, dtype=float)
    if v.shape != shape:
        raise JaximpError(f"{name} must have shape {what}, got {v.shape}")
    if not _traced(v) and not np.all(np.isfinite(v)):
        raise JaximpError(f"{name} contains NaN or inf")
    return v


def float_dtype():
    """The float type of runs: float64 when the user enabled ``jax_enable_x64``, else float32."""
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def cast_gains(gains: control.Gains) -> control.Gains:
    """The gains as JAX arrays of the float type in use (float32, or float64 with x64 on)."""
    dtype = float_dtype()
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), gains)


def simulate(
    arm: Arm,
    reference: Reference,
    gains: control.Gains,
    *,
    q0=None,
    dq0=None,
    law: str = "jt",
    f_ext=None,
    scene: scene.Wall | None = None,
    actuator: act.Actuator | None = None,
    dt: float | None = None,
    law_config: control.LawConfig | None = None,
    max_speed: float = 100.0,
    checkpoint: bool = True,
    engine: str = "auto",
    substeps: int = 1,
) -> Result:
    """Run the impedance-controlled arm along a reference at a fixed step.

    Args:
      arm: from :func:`jaximp.load_arm`.
      reference: from :mod:`jaximp.trajectory` (``T`` samples at step ``dt``).
      gains: :class:`jaximp.Gains` (unbatched; use :func:`jaximp.sweep` for many settings), or a
        :class:`jaximp.schedule.GainSchedule` of ``T`` rows (variable impedance), or
        :class:`jaximp.schedule.ContactGains` (free-space and in-contact gains).
      q0: ``(nv,)`` initial joints; default: inverse kinematics of the first reference pose.
      dq0: ``(nv,)`` initial joint velocities (default zero).
      law: ``"jt"``, ``"full"`` (impedance), ``"hybrid"`` (force control on some axes) or
        ``"admittance"`` (see :mod:`jaximp.control`).
      f_ext: ``(T, 6)`` wrench applied on the end effector (see :mod:`jaximp.external`).
      scene: a :class:`jaximp.Wall` for contact, or None.
      actuator: :class:`jaximp.Actuator` (default: hard saturation at the motor limits).
      dt: step (s); must equal the reference's sample step (default: that step, 1 ms for the
        generators' default).
      law_config: singularity and null-space options (:class:`jaximp.control.LawConfig`).
      max_speed: joint speed that flags divergence.
      checkpoint: rematerialise steps in reverse mode (see :func:`jaximp.rollout.rollout`; on
        by default, it makes gradients faster and their memory bounded).
      engine: ``"auto"`` (the serial-chain fast path for serial arms of hinges, free or against a
        wall; else MJX), ``"mjx"`` or ``"chain"`` (see :mod:`jaximp.engines`).
      substeps: physics steps per control period: the law runs every ``dt`` and its torque is
        held over ``substeps`` steps of ``dt / substeps``; results are sampled every ``dt``. A
        finer physics step for stiff or light models (wrists without armature, stiff walls).

    Returns:
      a :class:`jaximp.Result` of ``T`` samples.

    Under ``jax.grad``/``jax.vmap``/``jax.jit``/``jax.jvp`` of your own, pass ``q0`` (inverse
    kinematics runs outside traces). On the serial-chain fast path every idiom compiles and runs
    at full speed; on MJX wrap the outer function in :func:`jaximp.jit`, or set the process's
    ``XLA_FLAGS`` (:func:`jaximp.compile.process_options`); simulate warns otherwise.

    Example:
      >>> from jaximp import scenario
      >>> arm = jaximp.load_arm("puma560")
      >>> ref = jaximp.quintic(scenario.START, scenario.END, 5.0, 1e-3)
      >>> res = jaximp.simulate(arm, ref, jaximp.Gains(K=[100] * 3 + [10] * 3, B=[10] * 3 + [1] * 3))  # doctest: +SKIP
      >>> float(jaximp.metrics.rms_position_error(res))   # doctest: +SKIP
      0.0080891...
    """
    config = make_config(law=law, actuator=actuator, scene_=scene, law_config=law_config, max_speed=max_speed, engine=engine,
                         substeps=substeps)
    if not isinstance(gains, (control.Gains, GainSchedule, ContactGains)):
        raise JaximpError("gains must be a jaximp.Gains, a jaximp.schedule.GainSchedule or a jaximp.schedule.ContactGains, "
                          f"got {type(gains).__name__}")
    if isinstance(gains, control.Gains) and gains.batch_shape and not _traced(gains.K):
        raise JaximpError(f"simulate takes one gain setting; these gains have batch shape {gains.batch_shape}: use jaximp.sweep")
    ref, q0, dq0, f_ext, dt = prepare_inputs(arm, reference, q0, dq0, f_ext, dt)
    fn = _compiled(arm, dt, config, bool(jax.config.jax_enable_x64), checkpoint)
    # A servo-driven arm's joint damping is part of its servos, which the admittance law drives.
    # The gains at the start: a schedule's first row, contact gains' free-space ones.
    first = gains.at(0) if isinstance(gains, GainSchedule) else gains.free if isinstance(gains, ContactGains) else gains
    if not (config.law.compensate_friction or arm.servo_driven or _traced(first.B) or _traced(q0)):
        _warn_joint_damping(arm, first, np.asarray(q0))
    traced = any(_traced(leaf) for leaf in jax.tree_util.tree_leaves((gains, ref, q0, dq0, f_ext)))
    if traced and not _compile.options_in_effect() and isinstance(make_engine(arm, config.physics_step(dt), config.wall, config.engine), MjxEngine):
        warnings.warn(
            "simulate runs on MJX here (a model the fast path does not cover, or an elliptic friction cone) inside a "
            "jax.jit/grad/vmap of your own, which compiles with XLA's default CPU options: MJX's step can "
            "then take minutes to compile and run tens of times slower. Wrap your outermost function in "
            "jaximp.jit instead of jax.jit (see the README, 'Why a custom jit')",
            SimulationWarning, stacklevel=2,
        )
    result = fn(ref, cast_gains(gains), q0, dq0, f_ext)
    if not _traced(result.cond_J):
        _warn(result, lambda: _sampled_loop_diagnosis(arm, first, q0, dt, config))
    return result


def _sampled_loop_diagnosis(arm: Arm, gains: control.Gains, q0, dt: float, config) -> str:
    """Why a run diverged, when the linearised sampled loop at ``q0`` says so (see
    :mod:`jaximp.stability`); else the general advice. Only the laws whose joint-space loop is
    ``J^T K J``, ``J^T B J`` (the impedance laws) are analysed; a finished run's inputs are concrete."""
    advice = ("lower the gains, shorten the control period (the reference's sample step), or give the physics a "
              "finer step under it with substeps=")
    if config.law.law not in ("jt", "full"):
        return advice
    loop = stability.sampled_loop(arm, np.asarray(gains.K), np.asarray(gains.B), np.asarray(q0), dt,
                                  substeps=config.substeps, delay=config.actuator.delay)
    if loop.stable:
        return advice
    return (f"the sampled loop is unstable from the start (jaximp.stability.sampled_loop at q0: one period's map grows "
            f"{loop.radius:.3g}x, its fastest mode on {loop.joint}); with these gains the control period must stay below "
            f"{loop.max_dt * 1e3:.3g} ms. Lower B (and K) on the axes that move {loop.joint}, shorten the period, or give "
            "the joints their motors' rotor inertia (load_arm(..., armature=[...] kg m^2), which model collections "
            "often leave out); substeps= does not help here, as the law's torque is held over the period")


def _warn_joint_damping(arm: Arm, gains: control.Gains, q0: np.ndarray) -> None:
    """Warn when the model's own joint damping exceeds, on some joint, the damping the law
    commands there at ``q0`` (the diagonal of ``J^T B J``): the arm then lags its reference."""
    damping = arm.mj_model.dof_damping
    if not np.any(damping > 0):
        return
    _, _, J = arm.site_kinematics(q0)
    commanded = np.einsum("ij,ik,kj->j", J, np.asarray(gains.matrices()[1], float), J)
    over = np.flatnonzero(damping > commanded)
    if over.size:
        joints = ", ".join(f"{arm.joint_names[i]} {damping[i]:g} vs {commanded[i]:.3g}" for i in over)
        warnings.warn(
            f"the model's joint damping exceeds the damping the law commands (N m s/rad, at q0: {joints}): "
            "the arm will lag its reference. Pass law_config=jaximp.LawConfig(compensate_friction=True) "
            "(CLI --compensate-friction) to cancel it",
            SimulationWarning, stacklevel=3,
        )


def _warn(result: Result, diagnosis) -> None:
    """Say so when a finished run diverged (with ``diagnosis()``, text) or passed near a
    singularity (the result flags both)."""
    if bool(result.diverged):
        step = int(result.diverged_step)
        warnings.warn(
            f"the simulation diverged at step {step} (t = {float(result.time[step]):.4f} s); the state is "
            f"frozen from there on (Result.diverged, Result.diverged_step): {diagnosis()}",
            SimulationWarning, stacklevel=3,
        )
    windows = ill_conditioned_windows(result)
    if windows:
        spans = ", ".join(f"{t0:.3f}-{t1:.3f} s" for t0, t1 in windows[:5])
        warnings.warn(
            f"the Jacobian was ill-conditioned (condition number above {ILL_CONDITIONED:g}, at most "
            f"{float(np.max(result.cond_J)):.3g}) during t = {spans}: the arm passed near a singularity; "
            "see Result.cond_J",
            SimulationWarning, stacklevel=3,
        )
