"""The serial-chain fast path: serial chains of hinges, free or against one plane.

Generated from the same ``mujoco.MjModel`` as MJX: forward kinematics and bias accelerations
out from the base, then world-frame recursive Newton-Euler for the bias force and composite rigid
bodies for the mass matrix (plus armature) back from the tip, an unrolled Cholesky factorisation,
and MuJoCo's semi-implicit Euler with implicit joint damping. Everything is unrolled over the
bodies at trace time and written on scalars, so under ``vmap`` every operation is elementwise over
the batch; each body is one staged computation (:func:`jaximp.staging.staged`) so that XLA
computes it once. The chain's derivative is not that of its operations but the rigid-body one of
:mod:`jaximp.engines.chain_tangent` (with masses or a payload centre traced, the operations'). A
wall adds its contact (with or without friction), solved exactly by
:mod:`jaximp.engines.contact`; joints' dry friction (``frictionloss``, as Menagerie's FR3 ships
with) is solved to MuJoCo's optimum by :mod:`jaximp.engines.friction`, together with the wall's
contact rows when there are both.
"""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import mujoco
import numpy as np

from jaximp import linalg
from jaximp.arm import PAYLOAD_BODY, Arm, payload_body_id
from jaximp.errors import JaximpError
from jaximp.linalg import is_constant, minus, mul, total
from jaximp.engines import chain_tangent, friction, vectors
from jaximp.engines.vectors import add, cross, dot, mm, mv, rirt, scale, sub
from jaximp.engines.contact import PlaneContact, row_forces
from jaximp.observation import Needs, Observation
from jaximp.staging import spd_factor, spd_solve, staged, stager


def _stack(xs, dtype):
    """Scalars, constants among them, as one ``(len(xs),)`` array of ``dtype``."""
    return jnp.stack([jnp.asarray(x, dtype) for x in xs])


def _const3(v):
    return tuple(float(x) for x in v)


def _const33(M):
    return tuple(tuple(float(x) for x in row) for row in np.asarray(M).reshape(3, 3))


def _axis_rotation(axis, c, s):
    """Rotation by angle (cos c, sin s) about a constant unit ``axis`` (Rodrigues), as scalars."""
    x, y, z = axis
    t = minus(1.0, c)
    xt, yt, zt = mul(x, t), mul(y, t), mul(z, t)
    return (
        (total(c, mul(x, xt)), minus(mul(x, yt), mul(z, s)), total(mul(x, zt), mul(y, s))),
        (total(mul(y, xt), mul(z, s)), total(c, mul(y, yt)), minus(mul(y, zt), mul(x, s))),
        (minus(mul(z, xt), mul(y, s)), total(mul(z, yt), mul(x, s)), total(c, mul(z, zt))),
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
    for name, arr in (("stiffness", model.jnt_stiffness), ("gravcomp", model.body_gravcomp)):
        if np.any(arr != 0):
            why.append(f"joint/body {name}")
    if model.ntendon or model.neq or model.nflex:
        why.append("tendons, equality constraints or flexes")
    if np.any(model.body_mocapid >= 0):
        why.append("mocap bodies")
    if np.any(model.opt.wind) or model.opt.density or model.opt.viscosity:
        why.append("fluid forces")
    return why


@dataclasses.dataclass(frozen=True, eq=False)
class ChainEngine:
    """Hand-unrolled rigid-body chain (see the module docstring). State: ``(qpos, qvel)``.

    Bodies are followed through their joint anchors (points on the hinge axes, whose motion is
    shared by parent and child), as in a world-frame recursive Newton-Euler: one pass out from the
    base for the kinematics and bias accelerations, one pass back for the bias forces and the
    composite rigid bodies of the mass matrix, each body one :func:`jaximp.staging.staged` computation.
    """

    arm: Arm
    dt: float
    contact: PlaneContact | None = None
    masses: dict = dataclasses.field(default_factory=dict)  # body name -> mass (kg), may be traced
    payload_com: object = None  # (3,) centre of the payload body in the site frame, may be traced
    dof_weight: tuple | None = None  # MuJoCo's dof_invweight0 for these masses (None: the model's)
    # The chain's derivative by its bodies' motion (chain_tangent), or, False, by differentiating
    # its operations (the reference the tests and benchmarks.gradient compare it with).
    kinematic_derivative: bool = True

    def __post_init__(self):
        why = chain_unsupported(self.arm.mj_model)
        if why:
            raise JaximpError(f"the serial-chain fast path does not cover {self.arm.name}: {'; '.join(why)}; use engine='mjx'")

    @functools.cached_property
    def joint_friction(self) -> friction.DofFriction | None:
        """The joints' dry-friction rows (None without frictionloss)."""
        return friction.DofFriction.from_model(self.arm.mj_model, self.dt)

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
                name=m.body(b).name, pos=_const3(m.body_pos[b]), rot=_const33(rot), mass=float(m.body_mass[b]),
                ipos=_const3(m.body_ipos[b]),
                inertia=_const33(irot @ np.diag(m.body_inertia[b]) @ irot.T),
                dof=None if j is None else int(m.jnt_dofadr[j]),
                axis=None if j is None else _const3(m.jnt_axis[j]), jpos=None if j is None else _const3(m.jnt_pos[j]),
            ))
        site_rot = np.zeros(9)
        mujoco.mju_quat2Mat(site_rot, m.site_quat[self.arm.ee_site_id])
        site = dict(body=self.arm.ee_body_id - 1, pos=_const3(m.site_pos[self.arm.ee_site_id]), rot=_const33(site_rot))
        return bodies, site

    @functools.cached_property
    def _by_dof(self):
        """Index of each dof's body in the chain (constant: the chain's order is the model's)."""
        return {b["dof"]: i for i, b in enumerate(self._bodies[0]) if b["dof"] is not None}

    def init(self, q0, dq0):
        # With joint friction the state also keeps the last constrained acceleration: MuJoCo's
        # warm start for the friction solve.
        return (q0, dq0) if self.joint_friction is None else (q0, dq0, jnp.zeros_like(dq0))

    def q(self, state):
        return state[0]

    def dq(self, state):
        return state[1]

    def with_state(self, state, q, dq):
        return (q, dq, *state[2:])

    def with_plane(self, point, solref, normal=None):
        """The engine with the wall through ``point (3,)`` with ``solref (2,)`` and, if given,
        unit ``normal (3,)`` (all may be traced)."""
        if self.contact is None:
            raise JaximpError("per-setting walls need a scene: pass scene= a jaximp.Wall")
        return dataclasses.replace(self, contact=self.contact.with_plane(point, solref, normal))

    def with_body_masses(self, masses: dict):
        """The engine with the named bodies' masses (kg) set, each body's inertia scaled with its
        mass and its centre kept; values may be traced. The contact's regulariser follows the new
        masses (MuJoCo's ``body_invweight0`` of the model built with them)."""
        bodies = {b["name"]: b for b in self._bodies[0]}
        for name in masses:
            if name not in bodies or not bodies[name]["mass"] > 0:
                raise JaximpError(f"{self.arm.name} has no body {name!r} with a mass to set; bodies with mass: "
                                  f"{sorted(n for n, b in bodies.items() if b['mass'] > 0)}")
        return dataclasses.replace(self, masses={**self.masses, **masses})._refresh_weights()

    def with_payload(self, mass, com=None):
        """The engine with the payload body's (:func:`jaximp.arm.payload_template`) mass set to
        ``mass`` (its inertia scaled with it) and, if given, its centre ``com (3,)`` (m, in the ee
        site's frame, as in :func:`jaximp.with_payload`); both may be traced."""
        payload_body_id(self.arm)
        moved = self if com is None else dataclasses.replace(self, payload_com=com)
        return moved.with_body_masses({PAYLOAD_BODY: mass})

    def _refresh_weights(self):
        """The constraints' regularisers follow the masses, as MuJoCo's would in a model built
        with them (``body_invweight0`` for the contact, ``dof_invweight0`` for joint friction)."""
        engine = self
        if self.contact is not None:
            engine = dataclasses.replace(engine, contact=dataclasses.replace(self.contact, invweight=self._ee_invweight()))
        if self.joint_friction is not None:
            engine = dataclasses.replace(engine, dof_weight=tuple(self._dof_invweight()))
        return engine

    def _forward_body(self, body, parent, *joint):
        """One body from its parent's state (and ``joint = (cos q, sin q, dq)`` of its joint, if
        it has one): rotation R, origin p, joint axis and anchor o (its
        reference point), COM, world inertia, angular velocity w, bias angular acceleration dw and
        bias acceleration of o."""
        R, p, w, dw = parent["R"], parent["p"], parent["w"], parent["dw"]
        R_pre = mm(R, body["rot"])
        p_pre = add(p, mv(R, body["pos"]))
        if not joint:
            axis, o, R_b, p_b = None, p_pre, R_pre, p_pre
        else:
            cos, sin, dqk = joint
            axis = mv(R_pre, body["axis"])
            o = add(p_pre, mv(R_pre, body["jpos"]))
            Rj = _axis_rotation(body["axis"], cos, sin)
            R_b = mm(R_pre, Rj)
            p_b = add(p_pre, mv(R_pre, sub(body["jpos"], mv(Rj, body["jpos"]))))
        # Acceleration of the new reference point, carried rigidly by the parent's motion.
        r = sub(o, parent["o"])
        acc = add(parent["acc"], add(cross(dw, r), cross(w, cross(w, r))))
        if joint:
            spin = scale(axis, dqk)
            dw = add(dw, cross(w, spin))
            w = add(w, spin)
        com = add(p_b, mv(R_b, body["ipos"]))
        inertia = rirt(R_b, body["inertia"])
        return dict(R=R_b, p=p_b, o=o, axis=axis, com=com, inertia=inertia, w=w, dw=dw, acc=acc)

    def _forward(self, q, dq, token):
        """Every body's state, from the base outwards (the gravity trick: the base accelerates
        upwards at g)."""
        bodies, _ = self._bodies
        zero3 = (0.0, 0.0, 0.0)
        parent = dict(R=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), p=zero3, o=zero3, w=zero3, dw=zero3,
                      acc=tuple(-float(g) for g in self.arm.mj_model.opt.gravity))
        # Every joint's cosine and sine once, not again in each consumer of a body's state.
        cos, sin = (linalg.unstack(a) for a in staged(lambda q: (jnp.cos(q), jnp.sin(q)), token, q))
        dq = linalg.unstack(dq)
        out = []
        for body in bodies:
            k = body["dof"]
            joint = () if k is None else (cos[k], sin[k], dq[k])
            # The base's state is constant: fold it into the first body rather than pass it in.
            fn = functools.partial(self._forward_body, body, parent) if not out else functools.partial(self._forward_body, body)
            args = joint if not out else (parent, *joint)
            state = staged(fn, token, *args)
            state, mass = self._loaded(state, body)
            out.append(dict(state, mass=mass, dof=body["dof"]))
            parent = state
        return out

    def _loaded(self, state, body):
        """A body's state and mass with the masses and payload centre set on this engine (inertia
        scaled with the mass). The template's payload has no geoms and no children, so moving its
        centre is moving it."""
        mass = self.masses.get(body["name"], body["mass"])
        if body["name"] in self.masses:
            scale = mass / body["mass"]
            state = dict(state, inertia=tuple(tuple(mul(x, scale) for x in row) for row in state["inertia"]))
        if body["name"] == PAYLOAD_BODY and self.payload_com is not None:
            m = self.arm.mj_model
            site_rot = np.empty(9)
            mujoco.mju_quat2Mat(site_rot, m.site_quat[self.arm.ee_site_id])
            # Offset from the template's centre (the site), in the payload body's (= ee body's) axes.
            offset = mv(_const33(site_rot), tuple(self.payload_com[i] for i in range(3)))
            state = dict(state, com=add(state["com"], mv(state["R"], offset)))
        return state, mass

    def _backward_body(self, gravity, b, child, o_child):
        """One body and its subtree: force F and moment N (about its anchor) it needs with zero
        joint accelerations, the bias torque about its axis, its composite rigid body (mass m,
        first moment h, rotational inertia J about the world origin) and the momentum (L about the
        origin, P) of that subtree moving at unit speed of its own joint: column terms of the
        mass matrix."""
        o, com, inertia, mass = b["o"], b["com"], b["inertia"], b["mass"]
        rc = sub(com, o)
        fb = scale(self._point_acc(b, com), mass)
        nb = add(mv(inertia, b["dw"]), cross(b["w"], mv(inertia, b["w"])))
        F = add(fb, child["F"])
        N = add(add(nb, cross(rc, fb)), child["N"])
        if o_child is not None:
            N = add(N, cross(sub(o_child, o), child["F"]))
        m, h, J = vectors.inertia_add((child["m"], child["h"], child["J"]), vectors.inertia(mass, com, inertia))
        out = dict(F=F, N=N, m=m, h=h, J=J)
        axis = b["axis"]
        if axis is not None:
            v0 = cross(o, axis)  # the joint's twist at the origin: (axis, o x axis)
            out.update(bias=dot(axis, N), L=add(mv(J, axis), cross(h, v0)), P=add(scale(v0, m), cross(axis, h)))
            if gravity:
                up = tuple(-float(g) for g in self.arm.mj_model.opt.gravity)
                out["gravity"] = dot(axis, cross(sub(h, scale(o, m)), up))
        return out

    def _backward(self, chain, gravity: bool, token):
        """Per body (tip first) what :meth:`_backward_body` gives."""
        zero3 = (0.0, 0.0, 0.0)
        child = dict(F=zero3, N=zero3, m=0.0, h=zero3, J=(zero3,) * 3)
        out = [None] * len(chain)
        o_child = None
        for i in reversed(range(len(chain))):
            # Traced inputs are arguments (derivatives see them); numbers among them (the masses,
            # unless a payload's is traced) stay constants.
            b = {k: v for k, v in chain[i].items() if k not in ("dof", "R", "p")}
            fn = functools.partial(self._backward_body, gravity)
            if o_child is None:  # the tip: nothing beyond it
                res = staged(functools.partial(fn, child=child, o_child=None), token, b)
            else:
                res = staged(fn, token, b, child, o_child)
            out[i] = res
            child, o_child = {k: res[k] for k in ("F", "N", "m", "h", "J")}, chain[i]["o"]
        return out

    def _point_acc(self, b, point):
        """Bias acceleration of a ``point`` moving with body ``b`` (from its anchor's)."""
        r = sub(point, b["o"])
        return add(b["acc"], add(cross(b["dw"], r), cross(b["w"], cross(b["w"], r))))

    def _mass_matrix(self, chain, back):
        """Mass matrix (nested tuples) from the composite rigid bodies: ``M[i, j] = S_j . (L_i,
        P_i)`` for joint j at or before joint i, ``S_j = (axis_j, o_j x axis_j)``; plus the rotor
        inertia on the diagonal."""
        nv = self.arm.nv
        by_dof = self._by_dof
        armature = self.arm.mj_model.dof_armature
        M = [[None] * nv for _ in range(nv)]
        twists = [(chain[by_dof[j]]["axis"], cross(chain[by_dof[j]]["o"], chain[by_dof[j]]["axis"])) for j in range(nv)]
        for i in range(nv):
            L, P = back[by_dof[i]]["L"], back[by_dof[i]]["P"]
            for j in range(nv):
                if by_dof[j] <= by_dof[i]:
                    a, v0 = twists[j]
                    M[i][j] = total(dot(a, L), dot(v0, P), float(armature[i]) if i == j else 0.0)
                    M[j][i] = M[i][j]
        return M

    def _at_qpos0(self):
        """The chain and its mass matrix's factor at ``qpos0``, for this engine's masses."""
        m = self.arm.mj_model
        chain = self._forward(jnp.asarray(m.qpos0), jnp.zeros(self.arm.nv), None)
        return chain, linalg.cholesky(self._mass_matrix(chain, self._backward(chain, False, None)))

    def _dof_invweight(self):
        """MuJoCo's ``dof_invweight0`` for this engine's masses: the diagonal of ``M^-1`` at
        ``qpos0`` (for hinges). Joint friction's regulariser uses it."""
        _, factor = self._at_qpos0()
        nv = self.arm.nv
        return [linalg.solve_factored(factor, [1.0 if j == i else 0.0 for j in range(nv)])[i] for i in range(nv)]

    def _ee_invweight(self):
        """MuJoCo's ``body_invweight0`` (translational) of the end-effector body for this engine's
        masses: ``trace(J M^-1 J^T) / 3`` at ``qpos0``, J the Jacobian of the body's centre of mass.
        The contact's regulariser uses it; it changes with a traced payload mass."""
        chain, factor = self._at_qpos0()
        ee = self.arm.ee_body_id - 1
        by_dof = self._by_dof
        cols = [cross(chain[i]["axis"], sub(chain[ee]["com"], chain[i]["o"])) if i <= ee else (0.0,) * 3
                for i in (by_dof[k] for k in range(self.arm.nv))]
        rows = [[c[r] for c in cols] for r in range(3)]
        return total(*(dot(row, linalg.solve_factored(factor, row)) for row in rows)) / 3

    def _observed(self, needs: Needs, q, dq, token, residuals: bool = True):
        """What the chain gives the law and the step at ``(q, dq)``: the site's position ``s``
        and rotation ``R``, its Jacobian's columns ``cols`` (per dof, linear then angular), the
        bias forces, gravity's share of them and ``jdot_dq`` (None where ``needs`` has no use for
        them), the mass matrix ``M``; and under ``res``, per body of the chain, the spatial
        quantities of :mod:`jaximp.engines.chain_tangent` (joint twist ``S``, velocity ``v``,
        bias acceleration ``a``, inertia ``I``, the subtree's bias force ``F`` and inertia
        ``Ic``; only with ``residuals``)."""
        nv = self.arm.nv
        chain = self._forward(q, dq, token)
        back = self._backward(chain, needs.gravity, token)
        _, site = self._bodies
        ee = chain[site["body"]]
        s = add(ee["p"], mv(ee["R"], site["pos"]))
        by_dof = self._by_dof
        # Site Jacobian: dofs of bodies up to the end effector's.
        cols = []
        for k in range(nv):
            b = chain[by_dof[k]]
            cols.append(cross(b["axis"], sub(s, b["o"])) + b["axis"] if by_dof[k] <= site["body"] else (0.0,) * 6)
        out = dict(s=s, R=mm(ee["R"], site["rot"]), cols=cols, M=self._mass_matrix(chain, back),
                   bias=[back[by_dof[k]]["bias"] for k in range(nv)], gravity=None, jdot_dq=None)
        if needs.gravity:
            out["gravity"] = [back[by_dof[k]]["gravity"] for k in range(nv)]
        if needs.jdot_dq:
            gravity = tuple(float(gi) for gi in self.arm.mj_model.opt.gravity)
            out["jdot_dq"] = add(self._point_acc(ee, s), gravity) + ee["dw"]  # undo the gravity trick
        if not residuals:
            return out
        dqs = linalg.unstack(dq)
        res = dict(S=[], v=[], a=[], I=[], F=[], Ic=[])
        v_origin = (0.0, 0.0, 0.0)  # velocity of the body point at the world origin
        for b, bk in zip(chain, back):
            twist = None if b["axis"] is None else (b["axis"], cross(b["o"], b["axis"]))
            if twist is not None:
                v_origin = add(v_origin, scale(twist[1], dqs[b["dof"]]))
            w, dw = b["w"], b["dw"]
            res["S"].append(twist)
            res["v"].append((w, v_origin))
            res["a"].append((dw, sub(b["acc"], add(cross(dw, b["o"]), cross(w, add(v_origin, cross(w, b["o"])))))))
            res["I"].append(vectors.inertia(b["mass"], b["com"], b["inertia"]))
            res["F"].append((add(bk["N"], cross(b["o"], bk["F"])), bk["F"]))
            res["Ic"].append((bk["m"], bk["h"], bk["J"]))
        out["res"] = res
        return out

    @functools.cached_property
    def _tangent(self):
        """The derivative of :meth:`_observed` (see :mod:`jaximp.engines.chain_tangent`)."""
        bodies, site = self._bodies
        up = tuple(-float(g) for g in self.arm.mj_model.opt.gravity)
        return functools.partial(chain_tangent.tangent, tuple(b["dof"] for b in bodies), site["body"], up)

    def observe(self, state, needs: Needs, token=None):
        """What the law sees at ``state``, and the work for :meth:`advance`. ``token``: see
        :func:`jaximp.staging.staged` (speed only; results are the same without it)."""
        q, dq = state[:2]
        nv = self.arm.nv
        fn = functools.partial(self._observed, needs)
        # The analytical derivative needs the masses fixed: with a traced mass or payload centre
        # the chain is differentiated as it is computed. The token is an argument: a custom
        # derivative must not close over a tracer.
        if self.kinematic_derivative and all(is_constant(m) for m in self.masses.values()) and self.payload_com is None:
            out = staged(fn, None, q, dq, token, tangent=self._tangent)
        else:
            out = fn(q, dq, token, residuals=False)
        s, R_s, cols, M = out["s"], out["R"], out["cols"], out["M"]
        stack = functools.partial(_stack, dtype=q.dtype)
        extra = {k: stack(out[k]) for k in ("gravity", "jdot_dq") if out[k] is not None}
        J = jnp.stack([stack(c) for c in cols], axis=-1)  # (6, nv)
        # Without joint damping the integration step's M + dt D is M itself: one factor for both.
        # Factor and solves are staged: unstaged, XLA would recompute each factor entry in every
        # consumer (the 36 entries of M^-1 J^T stacked as one fused kernel cost a third of a step).
        damped = bool(np.any(self.arm.mj_model.dof_damping))
        plane = self.contact
        factor = spd_factor(token, M) if needs.minv_jt or not damped or plane or self.joint_friction else None
        dqs = linalg.unstack(dq)
        touch = None
        if plane is not None:
            # The contact's rows (the normal's, or the friction pyramid's edges), the gap and each
            # row's reference acceleration and regulariser; for its own solve (without joint
            # friction, which solves them with its rows), M^-1 of the rows and J M^-1 J^T.
            gap = plane.gap(s)
            rows = plane.rows(cols, gap)
            minv_rows = A = None
            if self.joint_friction is None:
                minv_rows = spd_solve(token, factor, M, rows)
                A = [[dot(a, b) for b in minv_rows] for a in rows]
            touch = (rows, minv_rows, A, gap, *plane.reference(gap, [dot(row, dqs) for row in rows]), plane.frame)
        work = (M, cols, factor, touch, state[2:])
        if needs.minv_jt:
            minv_jt = spd_solve(token, factor, M, [[cols[k][r] for k in range(nv)] for r in range(6)])
            extra["minv_jt"] = jnp.stack([stack(c) for c in minv_jt], axis=-1)
        twist = stack([total(*(mul(cols[k][r], dqs[k]) for k in range(nv))) for r in range(6)])
        obs = Observation(stack(s), jnp.stack([stack(row) for row in R_s]), J, twist,
                          stack(out["bias"]), q, dq, **extra)
        return obs, work

    def advance(self, work, obs: Observation, tau, f_ext, token=None):
        """MuJoCo's Euler: ``(M + dt D) qacc = tau - bias - D dq + J^T F_ext (+ j^T f)``, then
        ``dq += dt qacc``, ``q += dt dq``; the contact force ``f`` (:mod:`jaximp.engines.contact`)
        or the joints' dry friction (:mod:`jaximp.engines.friction`) from the unconstrained
        acceleration ``M^-1 (...)``. The solves are staged with
        their own derivative (:func:`jaximp.staging.spd_solve`), and so is the contact's
        active-set solve; the rest fuses well as it is, forward and in reverse."""
        M, cols, factor, touch, warm = work  # factor: of M, when computed; warm: () or (qacc,)
        nv = self.arm.nv
        damping = self.arm.mj_model.dof_damping
        damped = bool(np.any(damping))
        dq = obs.qvel
        f = linalg.unstack(f_ext)
        jt_f = _stack([total(*(mul(cols[k][r], f[r]) for r in range(6))) for k in range(nv)], dq.dtype)
        force = tau - obs.bias - jnp.asarray(damping, dq.dtype) * dq + jt_f
        qacc = None
        # The unconstrained acceleration, for the constraint solve.
        free = spd_solve(token, factor, M, [linalg.unstack(force)])[0] if self.joint_friction or touch else None
        if touch is not None:
            rows, minv_rows, A, gap, aref, R, frame = touch
        if self.joint_friction is not None:
            # Joint friction's Newton solve, with the contact's rows when there is a wall.
            weight = tuple(float(w) for w in self.arm.mj_model.dof_invweight0) if self.dof_weight is None else self.dof_weight
            contact = None if touch is None else friction.Contact(gap <= 0, rows, aref, R)
            a, torque, fs, warm = friction.solve(stager(token), M, free, linalg.unstack(dq), weight, self.joint_friction,
                                                 linalg.unstack(warm[0]), contact)
            warm = (_stack(warm, dq.dtype),)
            if damped:
                force = force + _stack(torque, dq.dtype)
            else:
                qacc = _stack(a, dq.dtype)
        elif touch is not None:
            # Staged: unstaged, XLA copies the 16 active-set solves into each of their consumers.
            fs = staged(row_forces, token, gap <= 0, [dot(row, free) for row in rows], A, aref, R)
            if damped:
                force = force + sum(_stack(row, dq.dtype) * f for row, f in zip(rows, fs))
            else:
                qacc = _stack(free, dq.dtype) + sum(_stack(m, dq.dtype) * f for m, f in zip(minv_rows, fs))
        if touch is not None:
            f_ext = f_ext + self.contact.wrench(fs, gap, frame, dq.dtype)
        if qacc is None:
            if damped:
                M = [[total(M[i][j], self.dt * float(damping[i]) if i == j else 0.0) for j in range(nv)] for i in range(nv)]
                factor = spd_factor(token, M)
            qacc = jnp.stack(spd_solve(token, factor, M, [linalg.unstack(force)])[0])
        dq_next = dq + self.dt * qacc
        return (obs.qpos + self.dt * dq_next, dq_next, *warm), qacc, f_ext
