"""Replaying a run's steps in C MuJoCo, from the run's own states and torques."""

import mujoco
import numpy as np

from jaximp import engines, scene


def replay_in_c_mujoco(arm, wall, r):
    """Each step of result ``r`` again in C MuJoCo (its default Newton solver, converged) from the
    result's own state and torque: the largest contact-wrench (N, N m), joint and site-position
    errors, and the number of steps in contact."""
    carm = scene.contact_arm(arm, wall)
    m = engines.sim_model(carm, 1e-3, has_contact=True)
    m.opt.iterations, m.opt.ls_iterations, m.opt.tolerance = 100, 50, 1e-14
    d = mujoco.MjData(m)
    S = carm.dof_to_ctrl()
    err = dict(force=0.0, q=0.0, site=0.0)
    touching = 0
    for k in range(len(r.time) - 1):
        d.qpos[:], d.qvel[:] = r.q[k], r.dq[k]
        d.ctrl[:] = S @ r.tau[k]
        mujoco.mj_step(m, d)
        touching += d.ncon > 0
        wrench = np.zeros(6)
        if d.ncon:  # the force on the sphere (geom2), in world axes, and its moment about the site
            local = np.zeros(6)
            mujoco.mj_contactForce(m, d, 0, local)
            force = d.contact.frame[0].reshape(3, 3).T @ local[:3]
            wrench = np.concatenate([force, np.cross(d.contact.pos[0] - d.site_xpos[carm.ee_site_id], force)])
        err["force"] = max(err["force"], np.abs(wrench - r.F_ext[k]).max())
        err["q"] = max(err["q"], np.abs(d.qpos - r.q[k + 1]).max())
        mujoco.mj_kinematics(m, d)
        err["site"] = max(err["site"], np.abs(d.site_xpos[carm.ee_site_id] - r.x[k + 1, :3]).max())
    return err, touching
