"""Joint dry friction (MuJoCo's ``frictionloss``) on the serial-chain fast path, solved to MuJoCo's
optimum.

Each dof ``i`` with ``frictionloss fl_i > 0`` is one constraint row (``j = e_i``) whose force is
bounded, ``|f_i| <= fl_i``. MuJoCo's solvers minimise, over the acceleration ``a``,

    c(a) = 1/2 (a - a0)^T M (a - a0) + sum_i h_i(a_i - aref_i),

with ``a0`` the unconstrained acceleration and ``h_i`` Huber's function: ``x^2 / (2 R_i)`` while
``|x| <= R_i fl_i``, then linear with slope ``fl_i``. The row's reference acceleration is
``aref_i = -b_i dq_i``, ``b = 2 / (dmax tc)`` (``dof_solref = (tc, zeta)``, ``tc`` at least two
steps as MuJoCo's "refsafe" makes it; ``dmax`` the second ``dof_solimp``), and its regulariser is
``R_i = (1 - d) / d * w_i`` with ``d`` the first ``dof_solimp`` (the impedance at zero violation)
and ``w_i`` MuJoCo's ``dof_invweight0``, the diagonal of ``M^-1`` at ``qpos0``. The friction torque
is ``-h'(a - aref) = M (a - a0)`` at the optimum.

``c`` is convex and piecewise quadratic, so Newton's method (Hessian ``M + diag(1 / R_i)`` over
the rows in their quadratic zone), taking the best of a few step sizes, reaches the optimum in a
few iterations. Those iterations (a ``while_loop``) carry no derivative: one more Newton step from their result,
differentiated, gives the derivative of the optimum (the implicit function theorem's, exact
while no row changes zone).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import linalg
from jaximp.linalg import is_constant, minus, mul, neg, total

# Newton iterations, and the step sizes tried in each (the best is taken; 0 keeps the iterate).
# On 400 random states each of the PUMA 560 and a 7-dof arm (tests/test_friction.py's kind),
# C MuJoCo's optimum took at most 8 steps (99 % within 6); the differentiated step adds one.
ITERATIONS = 8
_STEPS = (1.0, 0.5, 0.25, 0.125, 0.0)


@dataclasses.dataclass(frozen=True)
class DofFriction:
    """The model's friction rows: for each dof with frictionloss, its index, bound ``fl`` (N m),
    reference damping ``b`` (1/s, ``aref = -b dq``) and regulariser ratio ``(1 - d) / d``."""

    dofs: tuple[int, ...]
    loss: tuple[float, ...]
    damping: tuple[float, ...]
    ratio: tuple[float, ...]

    @classmethod
    def from_model(cls, m, dt: float) -> DofFriction | None:
        """The rows of ``MjModel m`` at step ``dt`` (None where no dof has frictionloss)."""
        dofs = tuple(int(i) for i in np.flatnonzero(m.dof_frictionloss > 0))
        if not dofs:
            return None
        loss, damping, ratio = [], [], []
        for i in dofs:
            timeconst, damp_ratio = m.dof_solref[i]
            dmin, dmax = np.clip(m.dof_solimp[i][:2], 1e-4, 0.9999)  # mjMINIMP, mjMAXIMP
            # A non-positive solref is MuJoCo's direct (-stiffness, -damping) form.
            damping.append(2 / (dmax * max(timeconst, 2 * dt)) if timeconst > 0 else -damp_ratio / dmax)
            loss.append(float(m.dof_frictionloss[i]))
            ratio.append(float((1 - dmin) / dmin))
        return cls(dofs, tuple(loss), tuple(float(b) for b in damping), tuple(ratio))

    def rows(self, dq, weight) -> tuple[list, list]:
        """Per row, ``(aref, R)`` at joint speeds ``dq`` (nv scalars) and inverse weights
        ``weight`` (nv scalars or floats, ``dof_invweight0``)."""
        aref = [mul(-b, dq[i]) for i, b in zip(self.dofs, self.damping)]
        R = [jnp.maximum(mul(r, weight[i]), 1e-15) for i, r in zip(self.dofs, self.ratio)]  # mjMINVAL
        return aref, R


def _mv(M, x):
    return [total(*(mul(mij, xj) for mij, xj in zip(row, x))) for row in M]


def _newton(M, a, a0, aref, R, rows: DofFriction):
    """The Newton direction of ``c`` at ``a``, what scoring steps along it needs, and the rows'
    zones (:func:`_zones`). The Hessian carries no derivative: the direction's is needed
    only at the optimum, where the gradient it multiplies is zero."""
    nv = len(a)
    e = [minus(a[i], a0[i]) for i in range(nv)]
    g = _mv(M, e)
    x = [minus(a[i], ar) for i, ar in zip(rows.dofs, aref)]
    zones = _zones(x, R, rows)
    H = [[mij if is_constant(mij) else jax.lax.stop_gradient(mij) for mij in row] for row in M]
    for k, i in enumerate(rows.dofs):
        g[i] = total(g[i], jnp.clip(x[k] / R[k], -rows.loss[k], rows.loss[k]))
        H[i][i] = total(H[i][i], jnp.where(zones[k] == 0, 1 / jax.lax.stop_gradient(R[k]), 0.0))
    d = [-di for di in linalg.solve_factored(linalg.cholesky(H), g)]
    return d, e, x, zones


def _zones(x, R, rows: DofFriction):
    """Per row, 0 in the quadratic zone, else the side (-1, 1) of the linear one."""
    return [jax.lax.stop_gradient(jnp.where(jnp.abs(xk) < Rk * fl, 0, jnp.sign(xk))) for xk, Rk, fl in zip(x, R, rows.loss)]


def _huber(x, R, fl):
    return jnp.where(jnp.abs(x) <= R * fl, 0.5 * x * x / R, fl * jnp.abs(x) - 0.5 * R * fl * fl)


def _cost(M, a, a0, aref, R, rows: DofFriction):
    e = [minus(ai, bi) for ai, bi in zip(a, a0)]
    return total(mul(0.5, total(*(mul(ei, mi) for ei, mi in zip(e, _mv(M, e))))),
                 *(_huber(minus(a[i], ar), Rk, fl) for i, ar, Rk, fl in zip(rows.dofs, aref, R, rows.loss)))


def _iterate(M, a0, aref, R, warm, rows: DofFriction):
    """Newton steps from ``warm`` or ``a0``, whichever costs less (as MuJoCo starts), each the
    best of :data:`_STEPS` along the direction by the cost ``c``, until the full step leaves
    every row in the zone it was taken for (the optimum: ``c`` equals the step's quadratic model
    there), at most ``ITERATIONS``. Under ``vmap`` the loop runs until the slowest setting settles
    (in the default move, from the unconstrained start: 3.5 steps on average, at most 6)."""

    def step(a):
        d, e, x, zones = _newton(M, a, a0, aref, R, rows)
        Md = _mv(M, d)
        eMd = total(*(mul(ei, mi) for ei, mi in zip(e, Md)))
        dMd = total(*(mul(di, mi) for di, mi in zip(d, Md)))
        dx = [d[i] for i in rows.dofs]
        # c(a + t d) - 1/2 e^T M e for each step size t; the first of the lowest is taken.
        t = best = None
        for size in _STEPS:
            cost = size * eMd + 0.5 * size * size * dMd + sum(
                _huber(xk + size * dk, Rk, fl) for xk, dk, Rk, fl in zip(x, dx, R, rows.loss))
            if t is None:
                t, best = jnp.full_like(cost, size), cost
            else:
                lower = cost < best
                t, best = jnp.where(lower, size, t), jnp.where(lower, cost, best)
        # A full step that leaves every row in its zone lands on the optimum: take it and stop.
        # (Scoring would not do: at the optimum the costs differ only by rounding.)
        moved = _zones([total(a[i], d[i], neg(ar)) for i, ar in zip(rows.dofs, aref)], R, rows)
        settled = functools.reduce(jnp.logical_and, [m == z for m, z in zip(moved, zones)])
        t = jnp.where(settled, 1.0, t)
        return [total(ai, mul(t, di)) for ai, di in zip(a, d)], settled

    def body(carry):
        k, a, _ = carry
        a, settled = step(a)
        return k + 1, a, settled

    warmer = _cost(M, warm, a0, aref, R, rows) < _cost(M, a0, a0, aref, R, rows)
    start = [jnp.where(warmer, w, a) for w, a in zip(warm, a0)]
    _, a, _ = jax.lax.while_loop(lambda c: (c[0] < ITERATIONS) & ~c[2], body, (0, start, jnp.zeros_like(warmer)))
    return a


def solve(stage, M, a0, dq, weight, rows: DofFriction, warm=None) -> tuple[list, list, list]:
    """The constrained acceleration and the friction torque, ``(a, M (a - a0))``, and the next
    warm start (nv scalars each), given the mass matrix ``M`` (nested), the unconstrained
    acceleration ``a0`` and joint speeds ``dq`` (nv scalars each), inverse weights ``weight``
    (see :meth:`DofFriction.rows`) and a warm start ``warm`` (the previous step's acceleration;
    None: ``a0``). ``stage``: :func:`jaximp.staging.stager`'s, for each of the two pieces."""
    aref, R = rows.rows(dq, weight)
    frozen = jax.tree_util.tree_map(jax.lax.stop_gradient, (M, a0, aref, R, a0 if warm is None else warm))
    a = stage(lambda *args: _iterate(*args, rows), *frozen)

    def last_step(M, a, a0, aref, R):
        d, _, _, _ = _newton(M, a, a0, aref, R, rows)
        a = [total(ai, di) for ai, di in zip(a, d)]
        return a, _mv(M, [minus(ai, bi) for ai, bi in zip(a, a0)])

    a_next, torque = stage(last_step, M, a, a0, aref, R)
    return a_next, torque, a
