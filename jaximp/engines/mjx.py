"""The MJX engine: any MuJoCo model, contact scenes included (MuJoCo's constraint solver).

Observing runs MJX's position and velocity stages; advancing reuses them (bias forces, the
mass-matrix factor), then actuation, the constraint solver when there is contact, and Euler.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from jaximp import kinematics, scene
from jaximp._mjx import mjx
from jaximp.arm import PAYLOAD_BODY, Arm, payload_body_id
from jaximp.errors import ArmError
from jaximp.observation import Needs, Observation

# Not re-exported by mujoco.mjx: back-substitution with the factor MJX already made, and dJ/dt.
from mujoco.mjx._src.smooth import solve_m  # noqa: E402
from mujoco.mjx._src.support import jac_dot  # noqa: E402


def sim_model(arm: Arm, dt: float, has_contact: bool) -> mujoco.MjModel:
    """Copy of the arm's model set up for the loop: step ``dt``, Euler, no control clamping (the
    actuator block saturates) and no joint-limit or equality constraints (neither engine models
    them; ``simulate`` checks ``q0`` against the limits); without a scene no contact either, so MJX
    skips collision and, unless joints have dry friction, the solver. Where the solver runs
    (contact, or ``frictionloss``), a single Newton iteration per step."""
    m = arm.mj_model.__copy__()
    m.opt.timestep = dt
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    flags = mujoco.mjtDisableBit
    m.opt.disableflags |= flags.mjDSBL_CLAMPCTRL | flags.mjDSBL_LIMIT | flags.mjDSBL_EQUALITY
    if not has_contact:
        m.opt.disableflags |= flags.mjDSBL_CONTACT
    if has_contact or np.any(m.dof_frictionloss > 0):
        # One warm-started Newton iteration: exact while a contact persists or the joints keep
        # sticking or sliding, not where that changes (the README's Engines section); MJX then
        # skips its while_loop, which reverse mode cannot differentiate.
        m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        m.opt.iterations = 1
        m.opt.ls_iterations = 8
    return m


@dataclasses.dataclass(frozen=True, eq=False)
class MjxEngine:
    """MJX physics. State: ``mjx.Data``. ``dt``: the physics step (s), the model's timestep."""

    arm: Arm
    m: mjx.Model
    dt: float

    def init(self, q0, dq0):
        return mjx.make_data(self.m).replace(qpos=q0, qvel=dq0)

    def with_plane(self, point, solref, normal=None):
        """The engine with the scene's plane through ``point (3,)``, both contact geoms'
        ``solref (2,)`` and, if given, the plane turned to unit ``normal (3,)`` (all may be traced:
        one wall per vmapped setting)."""
        ids = [mujoco.mj_name2id(self.arm.mj_model, mujoco.mjtObj.mjOBJ_GEOM, name) for name in (scene.PLANE_GEOM, scene.EE_GEOM)]
        m = self.m.replace(geom_pos=self.m.geom_pos.at[ids[0]].set(point),
                           geom_solref=self.m.geom_solref.at[np.array(ids)].set(solref))
        if normal is not None:
            # The shortest rotation taking the plane's z axis to the normal (the plane is
            # infinite for collision, so its turn about the normal does not matter).
            quat = jnp.stack([1.0 + normal[2], -normal[1], normal[0], 0.0 * normal[0]])
            flipped = jnp.asarray([0.0, 1.0, 0.0, 0.0], quat.dtype)  # facing down: half a turn about x
            quat = jnp.where(normal[2] < -1 + 1e-9, flipped, quat / jnp.maximum(jnp.linalg.norm(quat), 1e-12))
            m = m.replace(geom_quat=m.geom_quat.at[ids[0]].set(quat))
        return dataclasses.replace(self, m=m)

    def with_body_masses(self, masses: dict):
        """The engine with the named bodies' masses (kg) set, each body's inertia scaled with its
        mass and its centre kept; values may be traced."""
        model, m = self.arm.mj_model, self.m
        for name, mass in masses.items():
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if body < 0 or not model.body_mass[body] > 0:
                raise ArmError(f"{self.arm.name} has no body {name!r} with a mass to set")
            m0 = float(model.body_mass[body])
            chain = [body]
            while chain[-1] > 0:
                chain.append(int(model.body_parentid[chain[-1]]))
            m = m.replace(
                body_mass=m.body_mass.at[body].set(mass),
                body_inertia=m.body_inertia.at[body].multiply(mass / m0),
                body_subtreemass=m.body_subtreemass.at[np.array(chain)].add(mass - m0),
            )
        return dataclasses.replace(self, m=m)

    def with_payload(self, mass, com=None):
        """The engine with the payload body's (:func:`jaximp.arm.payload_template`) mass set to
        ``mass`` (its inertia scaled with it) and, if given, its centre ``com (3,)`` (m, in the ee
        site's frame, as in :func:`jaximp.with_payload`); both may be traced."""
        model = self.arm.mj_model
        body = payload_body_id(self.arm)
        engine = self.with_body_masses({PAYLOAD_BODY: mass})
        if com is None:
            return engine
        site_rot = np.empty(9)
        mujoco.mju_quat2Mat(site_rot, model.site_quat[self.arm.ee_site_id])
        pos = jnp.asarray(model.site_pos[self.arm.ee_site_id]) + jnp.asarray(site_rot.reshape(3, 3)) @ com
        return dataclasses.replace(engine, m=engine.m.replace(body_pos=engine.m.body_pos.at[body].set(pos)))

    def q(self, state):
        return state.qpos

    def dq(self, state):
        return state.qvel

    def with_state(self, state, q, dq):
        return state.replace(qpos=q, qvel=dq)

    def observe(self, state, needs: Needs, token=None):
        del token  # a hint for the chain engine's fusion; MJX's stages are already split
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
        obs = Observation(p, R, J, J @ d.qvel, d.qfrc_bias, d.qpos, d.qvel, **extra)
        return obs, d

    def advance(self, work, obs: Observation, tau, f_ext, token=None):
        """``(next state, qacc, F_ext measured)`` from the observed data ``work``."""
        del token  # as in observe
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
            F_ext = f_ext + contact_wrench(self.arm, d, obs.position)
        else:
            d = d.replace(qacc=d.qacc_smooth)
            F_ext = f_ext
        return mjx.euler(m, d), d.qacc, F_ext


def contact_wrench(arm: Arm, d, site_pos):
    """Wrench ``(6,)`` that the contacts exert on the end effector, at the ee site, base axes.

    Reads MJX's contact list and constraint forces (after the solver): the normal force and, with
    friction, the pyramid's tangential forces, converted as MuJoCo's ``mj_contactForce`` does.
    """
    ee_geom = mujoco.mj_name2id(arm.mj_model, mujoco.mjtObj.mjOBJ_GEOM, scene.EE_GEOM)
    contact = d._impl.contact
    efc_force = d._impl.efc_force
    wrench = jnp.zeros(6, dtype=site_pos.dtype)
    for i in range(contact.dim.shape[0]):  # static: the contact slots are fixed for a model
        adr, dim = int(contact.efc_address[i]), int(contact.dim[i])
        if adr < 0:
            continue
        f = efc_force[adr : adr + max(1, 2 * (dim - 1))]
        if dim == 1:
            local = jnp.stack([f[0], 0.0 * f[0], 0.0 * f[0]])
        else:
            mu = contact.friction[i, :2]
            local = jnp.stack([f.sum(), mu[0] * (f[0] - f[1]), mu[1] * (f[2] - f[3])])
        frame = contact.frame[i].reshape(3, 3)
        force = frame.T @ local  # acts on geom2, along the normal from geom1 to geom2
        sign = jnp.where(contact.geom[i, 1] == ee_geom, 1.0, jnp.where(contact.geom[i, 0] == ee_geom, -1.0, 0.0))
        force = sign * force
        # The solver's force is zero when the contact is inactive (dist > margin).
        wrench = wrench + jnp.concatenate([force, jnp.cross(contact.pos[i] - site_pos, force)])
    return wrench
