"""Physics engines behind the closed loop: what the law observes and how a step advances.

Two implementations of one small interface, both pure JAX:

- :class:`MjxEngine`: MuJoCo MJX, for any model and for contact scenes. Observing runs the MJX
  position and velocity stages; advancing reuses them (bias forces, the mass-matrix factor).
- :class:`ChainEngine`: a specialised path for contact-free serial chains of hinge/slide joints,
  generated from the same ``mujoco.MjModel``: forward kinematics, world-frame recursive
  Newton-Euler for the bias force and the end-effector bias acceleration, the mass matrix from
  body Jacobians (plus armature), an unrolled Cholesky factorisation, and MuJoCo's semi-implicit
  Euler with implicit joint damping. Everything is unrolled over the bodies at trace time and
  written on scalars, so under ``vmap`` every operation is elementwise over the batch.

``make_engine`` picks the chain when it applies (``engine="auto"``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaximp import kinematics, linalg, scene
from jaximp._mjx import mjx, put_model
from jaximp.arm import PAYLOAD_BODY, Arm
from jaximp.errors import JaximpError

# Not re-exported by mujoco.mjx: back-substitution with the factor MJX already made, and dJ/dt.
from mujoco.mjx._src.smooth import solve_m  # noqa: E402
from mujoco.mjx._src.support import jac_dot  # noqa: E402

ENGINES = ("auto", "mjx", "chain")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Needs:
    """Static: which optional quantities the law needs (fields are Python bools)."""

    minv_jt: bool = dataclasses.field(default=False, metadata=dict(static=True))
    jdot_dq: bool = dataclasses.field(default=False, metadata=dict(static=True))
    gravity: bool = dataclasses.field(default=False, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Observation:
    """What the law sees at one state.

    position ``(3,)``, rotation ``(3, 3)``, jacobian ``(6, nv)`` of the ee site (rows [v; w], base
    axes), twist ``(6,)`` = J dq, singular_values of J, bias ``(nv,)`` = C(q, dq) dq + g(q),
    qpos/qvel ``(nv,)``; when needed: gravity ``(nv,)`` g(q), minv_jt ``(nv, 6)`` M^-1 J^T, jdot_dq
    ``(6,)`` dJ/dt dq.
    """

    position: jax.Array
    rotation: jax.Array
    jacobian: jax.Array
    twist: jax.Array
    singular_values: jax.Array
    bias: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    gravity: jax.Array | None = None
    minv_jt: jax.Array | None = None
    jdot_dq: jax.Array | None = None

    @property
    def condition_number(self):
        s = self.singular_values
        return s[0] / jnp.maximum(s[-1], jnp.finfo(s.dtype).tiny)


def _singular_values(J):
    # Singular values only: their derivative is defined even when two coincide.
    return jnp.linalg.svd(J, compute_uv=False)


@dataclasses.dataclass(frozen=True, eq=False)
class MjxEngine:
    """MJX physics. State: ``mjx.Data``."""

    arm: Arm
    m: mjx.Model

    def init(self, q0, dq0):
        return mjx.make_data(self.m).replace(qpos=q0, qvel=dq0)

    def with_plane(self, point, solref):
        """The engine with the scene's plane through ``point (3,)`` and both contact geoms'
        ``solref (2,)`` set (may be traced: one wall per vmapped setting)."""
        ids = [mujoco.mj_name2id(self.arm.mj_model, mujoco.mjtObj.mjOBJ_GEOM, name) for name in (scene.PLANE_GEOM, scene.EE_GEOM)]
        m = self.m.replace(geom_pos=self.m.geom_pos.at[ids[0]].set(point),
                           geom_solref=self.m.geom_solref.at[np.array(ids)].set(solref))
        return dataclasses.replace(self, m=m)

    def with_payload_mass(self, mass):
        """The engine with the payload body's (:func:`jaximp.arm.payload_template`) mass set to
        ``mass`` (may be traced, e.g. one value per vmapped setting) and its inertia scaled with it."""
        model = self.arm.mj_model
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
        if body < 0:
            raise JaximpError(f"{self.arm.name} has no payload body; build it with jaximp.arm.payload_template")
        m0 = float(model.body_mass[body])
        chain = [body]
        while chain[-1] > 0:
            chain.append(int(model.body_parentid[chain[-1]]))
        m = self.m.replace(
            body_mass=self.m.body_mass.at[body].set(mass),
            body_inertia=self.m.body_inertia.at[body].multiply(mass / m0),
            body_subtreemass=self.m.body_subtreemass.at[np.array(chain)].add(mass - m0),
        )
        return dataclasses.replace(self, m=m)

    def q(self, state):
        return state.qpos

    def dq(self, state):
        return state.qvel

    def with_state(self, state, q, dq):
        return state.replace(qpos=q, qvel=dq)

    def observe(self, state, needs: Needs):
        m, arm = self.m, self.arm
        d = mjx.fwd_velocity(m, mjx.fwd_position(m, state))
        p, R = kinematics.pose_from_data(arm, d)
        J = kinematics.jacobian_from_data(arm, d)
        extra = {}
        if needs.minv_jt:
            extra["minv_jt"] = solve_m(m, d, J.T)
        if needs.jdot_dq:
            jacp_dot, jacr_dot = jac_dot(m, d, p, arm.ee_body_id)
            extra["jdot_dq"] = jnp.concatenate([jacp_dot.T, jacr_dot.T]) @ d.qvel
        if needs.gravity:
            still = mjx.com_vel(m, d.replace(qvel=jnp.zeros_like(d.qvel)))
            extra["gravity"] = mjx.rne(m, still).qfrc_bias
        obs = Observation(p, R, J, J @ d.qvel, _singular_values(J), d.qfrc_bias, d.qpos, d.qvel, **extra)
        return obs, d

    def advance(self, work, obs: Observation, tau, f_ext):
        """``(next state, qacc, F_ext measured)`` from the observed data ``work``."""
        m, d = self.m, work
        ctrl = jnp.asarray(self.arm.dof_to_ctrl(), tau.dtype) @ tau
        body = self.arm.ee_body_id
        f, t = f_ext[:3], f_ext[3:]
        # MuJoCo applies xfrc at the body's centre of mass: shift the torque to the site point.
        t = t + jnp.cross(obs.position - d.xipos[body], f)
        xfrc = jnp.zeros_like(d.xfrc_applied).at[body].set(jnp.concatenate([f, t]))
        d = mjx.fwd_acceleration(m, mjx.fwd_actuation(m, d.replace(ctrl=ctrl, xfrc_applied=xfrc)))
        if d._impl.efc_J.size:
            d = mjx.solve(m, d)
            F_ext = f_ext + scene.contact_wrench(self.arm, d, obs.position)
        else:
            d = d.replace(qacc=d.qacc_smooth)
            F_ext = f_ext
        return mjx.euler(m, d), d.qacc, F_ext


# ---------------------------------------------------------------- the serial-chain fast path
# Small linear algebra on tuples of scalars: under vmap each scalar is a (B,) vector, so every
# operation is elementwise (no batched tiny matmuls, gathers or scatters).


def _mv(M, v):
    return tuple(M[i][0] * v[0] + M[i][1] * v[1] + M[i][2] * v[2] for i in range(3))


def _mm(A, B):
    return tuple(tuple(A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)) for i in range(3))


def _mt(M):
    return tuple(tuple(M[j][i] for j in range(3)) for i in range(3))


def _add(a, b):
    return tuple(x + y for x, y in zip(a, b))


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b))


def _scale(a, s):
    return tuple(x * s for x in a)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _const3(v):
    return tuple(float(x) for x in v)


def _const33(M):
    return tuple(tuple(float(x) for x in row) for row in np.asarray(M).reshape(3, 3))


def _axis_rotation(axis, c, s):
    """Rotation by angle (cos c, sin s) about a constant unit ``axis`` (Rodrigues), as scalars."""
    x, y, z = axis
    t = 1.0 - c
    return (
        (c + x * x * t, x * y * t - z * s, x * z * t + y * s),
        (y * x * t + z * s, c + y * y * t, y * z * t - x * s),
        (z * x * t - y * s, z * y * t + x * s, c + z * z * t),
    )


def chain_unsupported(model: mujoco.MjModel) -> list[str]:
    """Why the fast path cannot run this model (empty when it can)."""
    why = []
    if model.nbody < 2 or not np.array_equal(model.body_parentid[1:], np.arange(model.nbody - 1)):
        why.append("bodies are not a single chain (each body's parent the previous one)")
    if np.any(model.body_jntnum > 1):
        why.append("a body has more than one joint")
    if np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_HINGE):
        why.append("joints other than hinges")
    for name, arr in (("stiffness", model.jnt_stiffness), ("frictionloss", model.dof_frictionloss), ("gravcomp", model.body_gravcomp)):
        if np.any(arr != 0):
            why.append(f"joint/body {name}")
    if model.ntendon or model.neq or model.nflex:
        why.append("tendons, equality constraints or flexes")
    if np.any(model.body_mocapid >= 0):
        why.append("mocap bodies")
    if np.any(model.opt.wind) or model.opt.density or model.opt.viscosity:
        why.append("fluid forces")
    return why


def _cholesky_solve(A, rhs):
    """Solve ``A X = rhs`` for SPD ``A`` (n x n nested lists of scalars) and a list of right-hand
    side columns (each a list of n scalars): unrolled Cholesky and two triangular solves."""
    n = len(A)
    L = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = A[i][j] - sum(L[i][k] * L[j][k] for k in range(j))
            L[i][j] = jnp.sqrt(acc) if i == j else acc / L[j][j]
    out = []
    for b in rhs:
        y = [None] * n
        for i in range(n):
            y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
        x = [None] * n
        for i in reversed(range(n)):
            x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
        out.append(x)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class ChainEngine:
    """Hand-unrolled rigid-body chain (see the module docstring). State: ``(qpos, qvel)``.

    Bodies are followed through their joint anchors (points on the hinge axes, whose motion is
    shared by parent and child), as in a world-frame recursive Newton-Euler.
    """

    arm: Arm
    dt: float

    def __post_init__(self):
        why = chain_unsupported(self.arm.mj_model)
        if why:
            raise JaximpError(f"the serial-chain fast path does not cover {self.arm.name}: {'; '.join(why)}; use engine='mjx'")

    @functools.cached_property
    def _bodies(self):
        """Constants read once from the MjModel (Python floats, folded into the program)."""
        m = self.arm.mj_model
        bodies = []
        for b in range(1, m.nbody):
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.body_quat[b])
            irot = np.zeros(9)
            mujoco.mju_quat2Mat(irot, m.body_iquat[b])
            irot = irot.reshape(3, 3)
            j = int(m.body_jntadr[b]) if m.body_jntnum[b] else None
            bodies.append(dict(
                pos=_const3(m.body_pos[b]), rot=_const33(rot), mass=float(m.body_mass[b]), ipos=_const3(m.body_ipos[b]),
                inertia=_const33(irot @ np.diag(m.body_inertia[b]) @ irot.T),
                dof=None if j is None else int(m.jnt_dofadr[j]),
                axis=None if j is None else _const3(m.jnt_axis[j]), jpos=None if j is None else _const3(m.jnt_pos[j]),
            ))
        site_rot = np.zeros(9)
        mujoco.mju_quat2Mat(site_rot, m.site_quat[self.arm.ee_site_id])
        site = dict(body=self.arm.ee_body_id - 1, pos=_const3(m.site_pos[self.arm.ee_site_id]), rot=_const33(site_rot))
        return bodies, site

    def init(self, q0, dq0):
        return (q0, dq0)

    def q(self, state):
        return state[0]

    def dq(self, state):
        return state[1]

    def with_state(self, state, q, dq):
        return (q, dq)

    def _forward(self, q, dq):
        """Per body: rotation, origin, COM, world inertia, joint axis/anchor (reference point o),
        angular velocity w, bias angular acceleration dw and bias acceleration of o (with the
        gravity trick: the base accelerates upwards at g)."""
        m = self.arm.mj_model
        bodies, _ = self._bodies
        zero = jnp.zeros_like(q[0])
        R = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        p = (zero, zero, zero)
        o_prev = p
        w = dw = (zero, zero, zero)
        acc = tuple(zero - float(gi) for gi in m.opt.gravity)
        out = []
        for body in bodies:
            R_pre = _mm(R, body["rot"])
            p_pre = _add(p, _mv(R, body["pos"]))
            if body["dof"] is None:
                axis, o, R_b, p_b = None, p_pre, R_pre, p_pre
            else:
                k = body["dof"]
                axis = _mv(R_pre, body["axis"])
                o = _add(p_pre, _mv(R_pre, body["jpos"]))
                Rj = _axis_rotation(body["axis"], jnp.cos(q[k]), jnp.sin(q[k]))
                R_b = _mm(R_pre, Rj)
                p_b = _add(p_pre, _mv(R_pre, _sub(body["jpos"], _mv(Rj, body["jpos"]))))
            # Acceleration of the new reference point, carried rigidly by the parent's motion.
            r = _sub(o, o_prev)
            acc = _add(acc, _add(_cross(dw, r), _cross(w, _cross(w, r))))
            if axis is not None:
                k = body["dof"]
                dw = _add(dw, _cross(w, _scale(axis, dq[k])))
                w = _add(w, _scale(axis, dq[k]))
            com = _add(p_b, _mv(R_b, body["ipos"]))
            inertia = _mm(_mm(R_b, body["inertia"]), _mt(R_b))
            # Materialise each body's state: without the barrier XLA fuses the whole chain and
            # recomputes shared subexpressions in every consumer.
            R_b, p_b, o, axis, com, inertia, w, dw, acc = jax.lax.optimization_barrier((R_b, p_b, o, axis, com, inertia, w, dw, acc))
            out.append(dict(R=R_b, p=p_b, o=o, axis=axis, com=com, inertia=inertia, w=w, dw=dw, acc=acc, mass=body["mass"], dof=body["dof"]))
            R, p, o_prev = R_b, p_b, o
        return out

    def _point_acc(self, b, point):
        return _add(b["acc"], _add(_cross(b["dw"], _sub(point, b["o"])), _cross(b["w"], _cross(b["w"], _sub(point, b["o"])))))

    def observe(self, state, needs: Needs):
        q, dq = state
        nv = self.arm.nv
        chain = self._forward(q, dq)
        _, site = self._bodies
        ee = chain[site["body"]]
        s = _add(ee["p"], _mv(ee["R"], site["pos"]))
        R_s = _mm(ee["R"], site["rot"])
        zero = jnp.zeros_like(q[0])
        axes = {b["dof"]: (b["axis"], b["o"]) for b in chain if b["dof"] is not None}
        # Site Jacobian: dofs up to the ee body.
        ee_dofs = [b["dof"] for b in chain[: site["body"] + 1] if b["dof"] is not None]
        cols = []
        for k in range(nv):
            if k in ee_dofs:
                z, o = axes[k]
                cols.append(_cross(z, _sub(s, o)) + z)
            else:
                cols.append((zero,) * 6)
        J = jnp.stack([jnp.stack(c) for c in cols], axis=-1)  # (6, nv)

        # Bias force: backward Newton-Euler with zero joint acceleration.
        bias = [zero] * nv
        F_next = N_next = (zero, zero, zero)
        o_next = None
        for b in reversed(chain):
            a_c = self._point_acc(b, b["com"])
            f = _scale(a_c, b["mass"])
            n = _add(_mv(b["inertia"], b["dw"]), _cross(b["w"], _mv(b["inertia"], b["w"])))
            F = _add(f, F_next)
            N = _add(_add(n, _cross(_sub(b["com"], b["o"]), f)), N_next)
            if o_next is not None:
                N = _add(N, _cross(_sub(o_next, b["o"]), F_next))
            if b["dof"] is not None:
                bias[b["dof"]] = _dot(b["axis"], N)
            F_next, N_next, o_next = F, N, b["o"]

        # Mass matrix from body Jacobians, plus the rotor inertia on the diagonal.
        armature = self.arm.mj_model.dof_armature
        M = [[zero + float(armature[i]) if i == j else zero for j in range(nv)] for i in range(nv)]
        for idx, b in enumerate(chain):
            dofs = [c["dof"] for c in chain[: idx + 1] if c["dof"] is not None]
            Jc = {k: _cross(axes[k][0], _sub(b["com"], axes[k][1])) for k in dofs}
            Iz = {k: _mv(b["inertia"], axes[k][0]) for k in dofs}
            for i in dofs:
                for j in dofs:
                    if j <= i:
                        M[i][j] = M[i][j] + b["mass"] * _dot(Jc[i], Jc[j]) + _dot(axes[i][0], Iz[j])
        for i in range(nv):
            for j in range(i + 1, nv):
                M[i][j] = M[j][i]

        extra = {}
        if needs.gravity:
            up = tuple(-float(gi) for gi in self.arm.mj_model.opt.gravity)
            grav = [zero] * nv
            for idx, b in enumerate(chain):
                for c in chain[: idx + 1]:
                    if c["dof"] is not None:
                        grav[c["dof"]] = grav[c["dof"]] + b["mass"] * _dot(_cross(c["axis"], _sub(b["com"], c["o"])), up)
            extra["gravity"] = jnp.stack(grav)
        if needs.jdot_dq:
            gravity = tuple(float(gi) for gi in self.arm.mj_model.opt.gravity)
            a_s = _add(self._point_acc(ee, s), gravity)  # undo the gravity trick
            extra["jdot_dq"] = jnp.stack(a_s + ee["dw"])
        work = (M, J)
        if needs.minv_jt:
            cols = _cholesky_solve(M, [[J[r, k] for k in range(nv)] for r in range(6)])
            extra["minv_jt"] = jnp.stack([jnp.stack(c) for c in cols], axis=-1)
        obs = Observation(jnp.stack(s), jnp.stack([jnp.stack(row) for row in R_s]), J, linalg.matvec(J, dq), _singular_values(J),
                          jnp.stack(bias), q, dq, **extra)
        return obs, work

    def advance(self, work, obs: Observation, tau, f_ext):
        """MuJoCo's Euler: ``(M + dt D) qacc = tau - bias - D dq + J^T F_ext``, then
        ``dq += dt qacc``, ``q += dt dq``."""
        M, J = work
        nv = self.arm.nv
        damping = self.arm.mj_model.dof_damping
        dq = obs.qvel
        force = tau - obs.bias - jnp.asarray(damping, dq.dtype) * dq + linalg.rmatvec(J, f_ext)
        A = [[M[i][j] + (self.dt * float(damping[i]) if i == j else 0.0) for j in range(nv)] for i in range(nv)]
        qacc = jnp.stack(_cholesky_solve(A, [[force[k] for k in range(nv)]])[0])
        dq_next = dq + self.dt * qacc
        return (obs.qpos + self.dt * dq_next, dq_next), qacc, f_ext


def with_model_params(engine, params: dict):
    """The engine with per-run model parameters set: ``params`` may hold ``"payload"`` (mass, kg)
    and ``"scene"`` (``(point (3,), solref (2,))`` of the wall); values may be traced."""
    if "payload" in params:
        engine = engine.with_payload_mass(params["payload"])
    if "scene" in params:
        engine = engine.with_plane(*params["scene"])
    return engine


def make_engine(arm: Arm, dt: float, wall, engine: str = "auto"):
    """The engine for a run (cached per arm, step, scene, choice and precision)."""
    if engine not in ENGINES:
        raise JaximpError(f"unknown engine {engine!r}; choose one of {ENGINES}")
    return _make_engine(arm, dt, wall, engine, bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=64)
def _make_engine(arm: Arm, dt: float, wall, engine: str, x64: bool):
    del x64  # cache key: put_model makes arrays of the precision enabled now
    from jaximp.rollout import sim_model

    use_chain = engine == "chain" or (engine == "auto" and wall is None and not chain_unsupported(arm.mj_model))
    if use_chain:
        if wall is not None:
            raise JaximpError("the serial-chain fast path has no contact; use engine='mjx' (or 'auto') with a scene")
        return ChainEngine(arm, dt)
    sim_arm = arm if wall is None else scene.contact_arm(arm, wall)
    return MjxEngine(sim_arm, put_model(sim_model(sim_arm, dt, wall is not None)))
