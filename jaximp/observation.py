"""What the law sees and what it asks for: the interface the control law and the engines share.

Both :mod:`jaximp.control` and the engines (:mod:`jaximp.engines`) import this module, and
neither imports the other.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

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
    axes), twist ``(6,)`` = J dq, bias ``(nv,)`` = C(q, dq) dq + g(q),
    qpos/qvel ``(nv,)``; when needed: gravity ``(nv,)`` g(q), minv_jt ``(nv, 6)`` M^-1 J^T, jdot_dq
    ``(6,)`` dJ/dt dq.
    """

    position: jax.Array
    rotation: jax.Array
    jacobian: jax.Array
    twist: jax.Array
    bias: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    gravity: jax.Array | None = None
    minv_jt: jax.Array | None = None
    jdot_dq: jax.Array | None = None


def condition_number(J):
    """Condition number of Jacobians ``J (..., 6, nv)`` (ratio of extreme singular values). One
    batched LAPACK call: the rollout computes it once per run from the stacked Jacobians, never
    inside the step."""
    s = jnp.linalg.svd(J, compute_uv=False)
    return s[..., 0] / jnp.maximum(s[..., -1], jnp.finfo(s.dtype).tiny)
