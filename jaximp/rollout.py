"""The fixed-step closed loop as pure functions: ``step`` advances one control period, ``rollout``
scans it over a reference. Nothing here is jitted; :mod:`jaximp.simulate` is the entry point.

One control period (default 1 ms; see :mod:`jaximp.engines` for the physics):
  1. the engine observes the state (pose, Jacobian, bias forces, and what the law needs);
  2. the law gives the commanded torque, from the measured joints when the sensors are not ideal
     (noise, encoder resolution, filtered velocity: :mod:`jaximp.actuator`);
  3. the actuator chain (delay, dead zone, saturation, motor lag) gives the motor torque;
  4. the engine advances with that torque less the joints' friction and with the external wrench
     at the end effector (and the wall's contact force, if there is one), by semi-implicit Euler:
     one physics step, or ``substeps`` steps of ``dt / substeps`` under the same motor torque.
A step whose new state is not finite or moves faster than ``max_speed`` marks the run diverged;
from then on the state is frozen, so the arrays hold the last finite sample, never NaN.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import actuator as act
from jaximp import compile as _compile
from jaximp import control, kinematics, model_files, scene
from jaximp.errors import JaximpError
from jaximp.linalg import is_constant
from jaximp.observation import Needs, condition_number
from jaximp.result import Result
from jaximp.schedule import ContactGains, GainSchedule


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static options of a run (hashable: a compiled program per distinct config).

    Attributes:
      law: :class:`jaximp.control.LawConfig`. actuator: :class:`jaximp.actuator.Actuator`.
      wall: a :class:`jaximp.scene.Wall` or None (no contact).
      max_speed: joint speed (rad/s or m/s) beyond which the run counts as diverged.
      engine: ``"auto"`` (the serial-chain fast path when it covers the model and the wall's
        friction cone, if any; else MJX), ``"mjx"`` or ``"chain"``.
      substeps: physics steps per control period: the law runs once per period ``dt`` and its
        torque is held over ``substeps`` steps of ``dt / substeps`` (the engine's step).
    """

    law: control.LawConfig = control.LawConfig()
    actuator: act.Actuator = act.Actuator()
    wall: scene.Wall | None = None
    max_speed: float = 100.0
    engine: str = "auto"
    substeps: int = 1

    def physics_step(self, dt: float) -> float:
        """The engine's step for control period ``dt``."""
        return dt / self.substeps


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    """Scan state: the engine's state, the delay buffer ``(delay, nv)``, the sensor's state (last
    measured q and velocity estimate, ``(nv,)`` each), the motor torque ``(nv,)``, the law's state
    (:func:`jaximp.control.initial_state`), the last measured external wrench ``(6,)``,
    divergence bookkeeping."""

    state: object
    buffer: jax.Array
    sensor: tuple
    motor: jax.Array
    law: jax.Array
    force: jax.Array
    alive: jax.Array
    diverged_step: jax.Array


def initial_carry(engine, config: SimConfig, q0, dq0) -> Carry:
    """The scan carry at ``q0, dq0 (nv,)``: engine state, an empty delay buffer, the sensor at
    rest on ``q0``, no motor torque, no divergence."""
    nv = q0.shape[0]
    for name in ("coulomb", "viscous"):
        if np.size(getattr(config.actuator, name)) not in (1, nv):
            raise JaximpError(f"Actuator {name} has {np.size(getattr(config.actuator, name))} values for {nv} joints: "
                              "give one for every joint, or one per joint")
    return Carry(
        state=engine.init(q0, dq0),
        buffer=jnp.zeros((config.actuator.delay, nv), q0.dtype),
        sensor=act.initial_sensor(config.actuator, q0, dq0),
        motor=jnp.zeros(nv, q0.dtype),
        law=control.initial_state(config.law, q0),
        force=jnp.zeros(6, q0.dtype),
        alive=jnp.array(True),
        diverged_step=jnp.array(-1, jnp.int32),
    )


def step(engine, config: SimConfig, key, rest, gains: control.Gains, carry: Carry, inputs):
    """One control period. ``inputs = (k, (p_d, R_d, v_d, a_d), f_ext (6,))``; returns
    ``(carry, sample)`` with the sample of signals at the start of the period."""
    k, ref, f_ext = inputs
    arm = engine.arm
    servo = model_files.servo_table(arm.servos, arm.joint_names) if arm.servo_driven else None
    needs = control.needs(config.law, arm.nv, arm.servo_driven)
    # The step index is the same for every setting of a vmapped sweep: a token for the engine.
    token = k >= 0
    actuator = config.actuator
    period = engine.dt * config.substeps
    sensor = carry.sensor
    if actuator.measured:
        q_meas, dq_meas, sensor = act.measure(actuator, key, k, engine.q(carry.state), engine.dq(carry.state),
                                              carry.sensor, period)
        measured = engine.with_state(carry.state, q_meas, dq_meas)
        if _compile.observations_paired():
            obs, work, seen = _observe_both(engine, carry.state, measured, needs, token)
        else:
            (obs, work), (seen, _) = engine.observe(carry.state, needs, token), engine.observe(measured, needs, token)
    else:
        obs, work = engine.observe(carry.state, needs, token)
        seen = obs
    model = arm.mj_model
    law_state = control.advance_state(config.law, gains, carry.law, seen, ref, carry.force, period, servo, token)
    tau_cmd = control.torque(seen, ref, gains, config.law, rest, token, (model.dof_damping, model.dof_frictionloss, engine.dt),
                             law_state, carry.force, servo)
    limit = jnp.asarray(arm.torque_limit, obs.qpos.dtype)
    tau, buffer = act.apply(actuator, carry.buffer, tau_cmd, limit)
    tau = act.motor(actuator, carry.motor, tau, period)

    def joint_torque(dq):
        return tau - act.friction(actuator, dq) if actuator.has_friction else tau

    next_state, qacc, F_ext = engine.advance(work, obs, joint_torque(obs.qvel), f_ext, token)
    if config.substeps > 1:
        # The rest of the period under the same motor torque (zero-order hold); the sample keeps
        # the period's first physics step (its acceleration and contact force).
        def substep(state, _):
            o, w = engine.observe(state, Needs(), token)
            return engine.advance(w, o, joint_torque(o.qvel), f_ext, token)[0], None

        next_state, _ = jax.lax.scan(substep, next_state, None, length=config.substeps - 1)

    # Divergence: freeze at the last good state (keep the incoming state, not the new one).
    q_next, dq_next = engine.q(next_state), engine.dq(next_state)
    good = jnp.all(jnp.isfinite(q_next)) & jnp.all(jnp.isfinite(dq_next)) & (jnp.max(jnp.abs(dq_next)) <= config.max_speed)
    alive = carry.alive & good
    new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), next_state, carry.state)
    diverged_step = jnp.where(carry.alive & ~good, k, carry.diverged_step).astype(jnp.int32)

    p_d, R_d, v_d, _ = ref
    sample = dict(
        q=obs.qpos,
        dq=obs.qvel,
        ddq=jnp.where(carry.alive, qacc, 0.0),
        x=kinematics.pose_vector(obs.position, obs.rotation),
        R=obs.rotation,
        dx=obs.twist,
        F_ext=F_ext,
        tau=tau,
        x_d=kinematics.pose_vector(p_d, R_d),
        R_d=R_d,
        dx_d=v_d,
        e=kinematics.pose_error(p_d, R_d, obs.position, obs.rotation),
        J=obs.jacobian,
    )
    law_state = jnp.where(alive, law_state, carry.law)
    return Carry(new_state, buffer, sensor, tau, law_state, F_ext, alive, diverged_step), sample


def _observe_both(engine, state, measured, needs, token):
    """``(obs, work, seen)``: the engine's observation and work at the true ``state`` and what the
    law sees at the ``measured`` one, as one observation vmapped over the pair: half the kernels
    of two and one trace instead of two, for the arithmetic of what only one of them needs
    (:data:`jaximp.compile.PAIRED_BELOW_ROWS` says when that pays). Python numbers among the
    results (a model's zeros and ones) stay numbers, so they keep folding."""
    pair = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), state, measured)
    info = {}

    def observe(s):
        leaves, info["tree"] = jax.tree_util.tree_flatten(engine.observe(s, needs, token))
        info["numbers"] = {i: leaf for i, leaf in enumerate(leaves) if is_constant(leaf)}
        return [leaf for i, leaf in enumerate(leaves) if i not in info["numbers"]]

    traced = jax.vmap(observe)(pair)

    def element(i):
        arrays = iter(traced)
        leaves = [info["numbers"][j] if j in info["numbers"] else next(arrays)[i] for j in range(info["tree"].num_leaves)]
        return jax.tree_util.tree_unflatten(info["tree"], leaves)

    (obs, work), (seen, _) = element(0), element(1)
    return obs, work, seen


def _exact_zero(*trees):
    """A scalar zero that depends on the first entry of every float leaf of ``trees``: a
    ``where``, so an infinite or NaN entry leaves it zero."""
    firsts = [jnp.ravel(x)[0] for x in jax.tree_util.tree_leaves(trees)
              if jnp.issubdtype(jnp.result_type(x), jnp.floating) and np.size(x)]
    return jnp.where(False, sum(firsts), 0.0)


def _plus(zero, x):
    """``x``, unchanged in value, made to depend on ``zero``: a float plus the zero (so tangents
    and cotangents flow through it), any other leaf selected by it (so it shares its batch axis)."""
    if jnp.issubdtype(x.dtype, jnp.floating):
        return x + zero.astype(x.dtype)
    return jnp.where(zero == 0, x, x)


def _carried(engine, carry: Carry) -> tuple:
    """``(q, dq, rest)``: the carry's parts that the links below touch, of the engine's state its
    q and dq (MJX's data has many fields the step passes through), and the rest of the carry."""
    return engine.q(carry.state), engine.dq(carry.state), dataclasses.replace(carry, state=None)


def _linked(engine, carry: Carry, *inputs) -> Carry:
    """``carry`` with an exact zero that depends on ``inputs`` (:func:`_exact_zero`) added to its
    leaves (:func:`_carried`). JAX's scan rules find which carries have tangents (and, under
    ``vmap``, a batch axis) by a fixpoint, one pass over the step per link of the loop's chain that
    a zero initial carry hides (gains, torque, delay buffer, motor, state, sensor: four
    linearisations of the step on the realistic plant), and one more batching pass for the
    divergence flags, which start as constants; linked to the inputs, every carry has them from the
    first pass."""
    zero = _exact_zero(inputs)
    q, dq, rest = jax.tree_util.tree_map(lambda x: _plus(zero, x), _carried(engine, carry))
    return dataclasses.replace(rest, state=engine.with_state(carry.state, q, dq))


def rollout(
    engine, config: SimConfig, reference, gains: control.Gains, q0, dq0, f_ext, *,
    checkpoint: bool = True, truncation: int | None = None,
) -> Result:
    """Closed-loop run over all reference samples. Pure: jit/vmap/grad it as you like.

    Args:
      engine: from :func:`jaximp.engines.make_engine` (MJX or the serial-chain fast path).
      reference: tuple ``(time (T,), position (T, 3), rotation (T, 3, 3), velocity (T, 6),
        acceleration (T, 6))``.
      gains: unbatched :class:`jaximp.control.Gains`, a :class:`jaximp.schedule.GainSchedule`
        with one row per reference sample (variable impedance), or
        :class:`jaximp.schedule.ContactGains` (blended on the last measured contact force).
      q0, dq0: ``(nv,)`` initial state. f_ext: ``(T, 6)`` applied external wrench.
      checkpoint: rematerialise each step in reverse mode: memory of one step instead of T, and
        faster too on CPU (storing every step's intermediates costs more than recomputing them).
        The forward run is the same either way.
      truncation: cut the gradient through the state every ``truncation`` steps (truncated
        backpropagation through time); the forward run is unchanged.

    Returns:
      a :class:`jaximp.result.Result`.
    """
    time, position, rotation, velocity, acceleration = reference
    control.check_arm(config.law, engine.arm)
    carry = _linked(engine, initial_carry(engine, config, q0, dq0), gains, q0, dq0, f_ext, position)
    rest = jnp.asarray(engine.arm.home, q0.dtype)
    key = jax.random.PRNGKey(config.actuator.seed)

    T = time.shape[0]
    scheduled = isinstance(gains, GainSchedule)
    if scheduled and gains.periods != T:
        raise JaximpError(f"the gain schedule has {gains.periods} periods for a reference of {T} samples")

    def body(c, inputs):
        k, ref, f, per_period = inputs
        if truncation:
            cut = k % truncation == 0
            c = jax.tree_util.tree_map(lambda x: jnp.where(cut, jax.lax.stop_gradient(x), x), c)
        if scheduled:
            g = control.Gains(K=per_period[0], B=per_period[1], F_d=gains.F_d)
        else:
            g = gains.blend(c.force) if isinstance(gains, ContactGains) else gains
        return step(engine, config, key, rest, g, c, (k, ref, f))

    if checkpoint:
        body = jax.checkpoint(body)
    # A schedule's rows are scanned with the reference, so each period's gradient is its own.
    inputs = (jnp.arange(T), (position, rotation, velocity, acceleration), f_ext, (gains.K, gains.B) if scheduled else None)
    final, samples = jax.lax.scan(body, carry, inputs)
    # The final carry linked to the samples, as the initial one to the inputs: under ``vmap`` of
    # a gradient its cotangent then starts batched, and the reverse loop is batched in one pass
    # instead of two (0.6-0.8 s of the trace on the PUMA).
    tail = _exact_zero(_carried(engine, final))
    samples = {name: _plus(tail, x) for name, x in samples.items()}
    # The condition number from the stacked Jacobians, once per run (one batched SVD, never in
    # the step; dropped by XLA where nothing reads it).
    samples["cond_J"] = condition_number(samples.pop("J"))
    return Result(
        time=time,
        tau_limit=jnp.asarray(engine.arm.torque_limit, q0.dtype),
        diverged=~final.alive,
        diverged_step=final.diverged_step,
        **samples,
    )
