"""End-effector kinematics from MJX, pure functions usable under jit/vmap/grad.

The ``*_from_data`` functions read an ``mjx.Data`` on which ``mjx.kinematics`` and
``mjx.com_pos`` have run (the simulator's step does this anyway), so a step never recomputes them;
``ee_pose``/``ee_jacobian`` do it themselves from a configuration ``q``.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaximp import rotation
from jaximp._mjx import mjx
from jaximp.arm import Arm


def position_data(arm: Arm, q) -> mjx.Data:
    """MJX data at configuration ``q (nv,)`` with kinematics and centres of mass computed."""
    m = arm.mjx_model
    d = mjx.make_data(m).replace(qpos=jnp.asarray(q, dtype=m.qpos0.dtype))
    d = mjx.kinematics(m, d)
    return mjx.com_pos(m, d)


def pose_from_data(arm: Arm, d: mjx.Data):
    """End-effector position ``(3,)`` and rotation matrix ``(3, 3)`` in base axes."""
    return d.site_xpos[arm.ee_site_id], d.site_xmat[arm.ee_site_id].reshape(3, 3)


def jacobian_from_data(arm: Arm, d: mjx.Data):
    """Geometric Jacobian ``(6, nv)`` of the end-effector site, rows ``[v; w]`` in base axes."""
    jacp, jacr = mjx.jac(arm.mjx_model, d, d.site_xpos[arm.ee_site_id], arm.ee_body_id)
    return jnp.concatenate([jacp.T, jacr.T], axis=0)


def ee_pose(arm: Arm, q):
    """End-effector pose at ``q (nv,)``: position ``(3,)`` (m) and rotation ``(3, 3)``.

    Example:
      >>> p, R = ee_pose(load_arm("puma560"), jnp.zeros(6))
    """
    return pose_from_data(arm, position_data(arm, q))


def ee_jacobian(arm: Arm, q):
    """Geometric Jacobian ``(6, nv)`` at ``q (nv,)``: rows ``[v; w]``, base axes.

    Example:
      >>> ee_jacobian(jaximp.load_arm("puma560"), jnp.zeros(6)).shape
      (6, 6)
    """
    return jacobian_from_data(arm, position_data(arm, q))


def pose_vector(p, R):
    """Position ``(..., 3)`` and rotation ``(..., 3, 3)`` -> ``(..., 6)`` ``[x, y, z, roll, pitch, yaw]``."""
    return jnp.concatenate([p, rotation.matrix_to_rpy(R)], axis=-1)


def pose_error(p_d, R_d, p, R):
    """Task-space error ``(..., 6)``: ``[p_d - p; log(R_d R^T)]`` (base axes)."""
    return jnp.concatenate([p_d - p, rotation.orientation_error(R_d, R)], axis=-1)
