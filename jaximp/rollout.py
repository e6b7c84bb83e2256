"""The fixed-step closed loop as pure functions: ``step`` advances one control period, ``rollout``
scans it over a reference. Nothing here is jitted; :mod:`jaximp.simulate` is the entry point.

One period, at the step size of the MJX model (default 1 ms):
  1. MJX position and velocity stages (kinematics, mass matrix and its factor, bias forces);
  2. the law reads them (with sensor noise, on a noisy copy) and gives the commanded torque;
  3. the actuator chain (delay, dead zone, saturation) gives the applied torque;
  4. external wrench applied at the end effector through ``xfrc_applied``;
  5. MJX actuation, acceleration, the constraint solver (only if the model has constraints), and
     semi-implicit Euler.
A step whose new state is not finite or moves faster than ``max_speed`` marks the run diverged;
from then on the state is frozen, so the arrays hold the last finite sample, never NaN.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco

from jaximp import actuator as act
from jaximp import control, kinematics, scene
from jaximp._mjx import mjx
from jaximp.arm import Arm
from jaximp.result import Result


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static options of a run (hashable: a compiled program per distinct config).

    Attributes:
      law: :class:`jaximp.control.LawConfig`. actuator: :class:`jaximp.actuator.Actuator`.
      wall: a :class:`jaximp.scene.Wall` or None (no contact).
      max_speed: joint speed (rad/s or m/s) beyond which the run counts as diverged.
    """

    law: control.LawConfig = control.LawConfig()
    actuator: act.Actuator = act.Actuator()
    wall: scene.Wall | None = None
    max_speed: float = 100.0


def sim_model(arm: Arm, dt: float, has_contact: bool) -> mujoco.MjModel:
    """Copy of the arm's model set up for the loop: step ``dt``, Euler, no control clamping (the
    actuator block saturates); without a scene no contact or joint-limit constraints, so MJX
    skips collision and the solver; with one, a single Newton iteration per step."""
    m = arm.mj_model.__copy__()
    m.opt.timestep = dt
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    flags = mujoco.mjtDisableBit
    m.opt.disableflags |= flags.mjDSBL_CLAMPCTRL
    if not has_contact:
        m.opt.disableflags |= flags.mjDSBL_CONTACT | flags.mjDSBL_LIMIT | flags.mjDSBL_EQUALITY
    else:
        # One Newton iteration (warm-started) solves a single soft contact, and MJX then skips its
        # while_loop, which reverse mode cannot differentiate.
        m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        m.opt.iterations = 1
        m.opt.ls_iterations = 8
    return m


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    """Scan state: MJX data, the delay buffer ``(delay, nv)``, and the divergence bookkeeping."""

    d: mjx.Data
    buffer: jax.Array
    alive: jax.Array
    diverged_step: jax.Array


def initial_carry(m: mjx.Model, config: SimConfig, nv: int, q0, dq0) -> Carry:
    d = mjx.make_data(m).replace(qpos=q0, qvel=dq0)
    dtype = d.qpos.dtype
    return Carry(
        d=d,
        buffer=jnp.zeros((config.actuator.delay, nv), dtype),
        alive=jnp.array(True),
        diverged_step=jnp.array(-1, jnp.int32),
    )


def _ee_wrench_to_xfrc(m: mjx.Model, d: mjx.Data, body_id: int, site_pos, wrench):
    """``xfrc_applied`` holding ``wrench`` (6,) applied at the site point: MuJoCo applies the force
    at the body's centre of mass, so the torque gains ``(site - com) x f``."""
    f, t = wrench[:3], wrench[3:]
    t = t + jnp.cross(site_pos - d.xipos[body_id], f)
    return jnp.zeros_like(d.xfrc_applied).at[body_id].set(jnp.concatenate([f, t]))


def step(arm: Arm, m: mjx.Model, config: SimConfig, S, key, rest, gains: control.Gains, carry: Carry, inputs):
    """One control period. ``inputs = (k, (p_d, R_d, v_d, a_d), f_ext (6,))``; returns
    ``(carry, sample)`` with the sample of signals at the start of the period."""
    k, ref, f_ext = inputs
    d0 = carry.d
    d = mjx.fwd_velocity(m, mjx.fwd_position(m, d0))
    task = control.task_state(arm, d)
    if config.actuator.noisy:
        q_meas, dq_meas = act.sensor_noise(config.actuator, key, k, d.qpos, d.qvel)
        d_meas = mjx.fwd_velocity(m, mjx.fwd_position(m, d.replace(qpos=q_meas, qvel=dq_meas)))
        tau_cmd = control.torque(arm, m, d_meas, control.task_state(arm, d_meas), ref, gains, config.law, rest)
    else:
        tau_cmd = control.torque(arm, m, d, task, ref, gains, config.law, rest)
    limit = jnp.asarray(arm.torque_limit, d.qpos.dtype)
    tau, buffer = act.apply(config.actuator, carry.buffer, tau_cmd, limit)

    d = d.replace(ctrl=S @ tau, xfrc_applied=_ee_wrench_to_xfrc(m, d, arm.ee_body_id, task.position, f_ext))
    d = mjx.fwd_acceleration(m, mjx.fwd_actuation(m, d))
    if d._impl.efc_J.size:
        d = mjx.solve(m, d)
        F_ext = f_ext + scene.contact_wrench(arm, d, task.position)
    else:
        d = d.replace(qacc=d.qacc_smooth)
        F_ext = f_ext
    d_next = mjx.euler(m, d)

    # Divergence: freeze at the last good state (keep the incoming data, not the new one).
    good = jnp.all(jnp.isfinite(d_next.qpos)) & jnp.all(jnp.isfinite(d_next.qvel))
    good &= jnp.max(jnp.abs(d_next.qvel)) <= config.max_speed
    alive = carry.alive & good
    new_d = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), d_next, d0)
    diverged_step = jnp.where(carry.alive & ~good, k, carry.diverged_step).astype(jnp.int32)

    p_d, R_d, v_d, _ = ref
    sample = dict(
        q=d.qpos,
        dq=d.qvel,
        ddq=jnp.where(carry.alive, d.qacc, 0.0),
        x=kinematics.pose_vector(task.position, task.rotation),
        R=task.rotation,
        dx=task.twist,
        F_ext=F_ext,
        tau=tau,
        x_d=kinematics.pose_vector(p_d, R_d),
        R_d=R_d,
        dx_d=v_d,
        e=kinematics.pose_error(p_d, R_d, task.position, task.rotation),
        cond_J=task.condition_number,
    )
    return Carry(new_d, buffer, alive, diverged_step), sample


def rollout(
    arm: Arm, m: mjx.Model, config: SimConfig, reference, gains: control.Gains, q0, dq0, f_ext, *,
    checkpoint: bool = False, truncation: int | None = None,
) -> Result:
    """Closed-loop run over all reference samples. Pure: jit/vmap/grad it as you like.

    Args:
      arm: the arm (for a contact scene, the contact arm), ``m`` its MJX simulation model.
      reference: tuple ``(time (T,), position (T, 3), rotation (T, 3, 3), velocity (T, 6),
        acceleration (T, 6))``.
      gains: unbatched :class:`jaximp.control.Gains`.
      q0, dq0: ``(nv,)`` initial state. f_ext: ``(T, 6)`` applied external wrench.
      checkpoint: rematerialise each step in reverse mode (bounded memory for long gradients).
      truncation: cut the gradient through the state every ``truncation`` steps (truncated
        backpropagation through time); the forward run is unchanged.

    Returns:
      a :class:`jaximp.result.Result`.
    """
    time, position, rotation, velocity, acceleration = reference
    carry = initial_carry(m, config, arm.nv, q0, dq0)
    S = jnp.asarray(arm.dof_to_ctrl(), carry.d.qpos.dtype)
    rest = jnp.asarray(arm.home, carry.d.qpos.dtype)
    key = jax.random.PRNGKey(config.actuator.seed)

    def body(c, inputs):
        if truncation:
            cut = inputs[0] % truncation == 0
            c = jax.tree_util.tree_map(lambda x: jnp.where(cut, jax.lax.stop_gradient(x), x), c)
        return step(arm, m, config, S, key, rest, gains, c, inputs)

    if checkpoint:
        body = jax.checkpoint(body)
    T = time.shape[0]
    inputs = (jnp.arange(T), (position, rotation, velocity, acceleration), f_ext)
    final, samples = jax.lax.scan(body, carry, inputs)
    return Result(
        time=time,
        tau_limit=jnp.asarray(arm.torque_limit, carry.d.qpos.dtype),
        diverged=~final.alive,
        diverged_step=final.diverged_step,
        **samples,
    )
