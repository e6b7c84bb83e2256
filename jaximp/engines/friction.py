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

Against a wall the contact's rows (:mod:`jaximp.engines.contact`: the normal's, or the friction
pyramid's edges) join the same cost, each ``x^2 / (2 R)`` while it pushes (``x = j a - aref <
0``), as in MuJoCo, and their forces come from the same optimum.

``c`` is convex and piecewise quadratic, so Newton's method (Hessian ``M + sum j^T j / R`` over
the rows in their quadratic zone), with a line search along each direction (exact with contact
rows, the best of a few step sizes without), reaches the optimum in a few iterations. Those iterations (a ``while_loop``) carry no derivative: one more Newton step from their result,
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

# Newton iterations at most, and the step sizes tried in each without contact rows (the best is
# taken; 0 keeps the iterate). On 400 random states each of the PUMA 560 and a 7-dof arm
# (tests/test_friction.py's kind), C MuJoCo's optimum took at most 8 steps (99 % within 6); with
# the friction pyramid's rows too (300 random states, from a perturbed warm start) 8 sufficed and
# 5 did not. The differentiated step adds one.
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


def _dot(u, v):
    return total(*(mul(ui, vi) for ui, vi in zip(u, v)))


@dataclasses.dataclass(frozen=True)
class Contact:
    """The wall's contact rows in the same solve (:mod:`jaximp.engines.contact` makes them), each
    one-sided: cost ``x^2 / (2 R)`` while it pushes (``x = j a - aref < 0``), else none.

    Attributes:
      touching: traced bool, the gap is closed (the rows are idle otherwise).
      jac: per row, its Jacobian (nv scalars). aref, R: per row.
    """

    touching: object
    jac: list
    aref: list
    R: list


jax.tree_util.register_dataclass(Contact, data_fields=["touching", "jac", "aref", "R"], meta_fields=[])


def _residuals(a, aref, rows: DofFriction, contact: Contact | None) -> list:
    """``x`` per row: ``a_i - aref_i`` of the friction rows (``aref``, ``R``: theirs, here and
    below), then ``j a - aref`` of the contact rows."""
    x = [minus(a[i], ar) for i, ar in zip(rows.dofs, aref)]
    return x if contact is None else x + [minus(_dot(j, a), ar) for j, ar in zip(contact.jac, contact.aref)]


def _costs(x, R, rows: DofFriction, contact: Contact | None) -> list:
    """Each row's cost at residuals ``x``: Huber's for friction, one-sided quadratic for contact."""
    n = len(rows.dofs)
    out = [_huber(xk, Rk, fl) for xk, Rk, fl in zip(x, R, rows.loss)]
    if contact is not None:
        out += [jnp.where(contact.touching & (xk < 0), 0.5 * xk * xk / Rk, 0.0) for xk, Rk in zip(x[n:], contact.R)]
    return out


def _slopes(x, R, rows: DofFriction, contact: Contact | None) -> list:
    """Each row's cost's derivative at ``x`` (minus the row's force): ``x / R`` within a friction
    row's bound, and a contact row's while it pushes (``x < 0``), else 0. (By ``1 / R``, which
    XLA computes once for the many calls of :func:`_line_search`.)"""
    n = len(rows.dofs)
    out = [jnp.clip(mul(xk, 1 / Rk), -fl, fl) for xk, Rk, fl in zip(x, R, rows.loss)]
    if contact is not None:
        out += [jnp.minimum(mul(xk, jnp.where(contact.touching, 1 / Rk, 0.0)), 0.0) for xk, Rk in zip(x[n:], contact.R)]
    return out


def _zones(x, R, rows: DofFriction, contact: Contact | None) -> list:
    """Per row, where its cost is quadratic: a friction row 0 there, else the side (-1, 1) of its
    linear zone; a contact row 1 while it pushes, else 0."""
    n = len(rows.dofs)
    out = [jnp.where(jnp.abs(xk) < Rk * fl, 0, jnp.sign(xk)) for xk, Rk, fl in zip(x, R, rows.loss)]
    if contact is not None:
        out += [jnp.where(contact.touching & (xk < 0), 1, 0).astype(xk.dtype) for xk in x[n:]]
    return [jax.lax.stop_gradient(z) for z in out]


def _huber(x, R, fl):
    return jnp.where(jnp.abs(x) <= R * fl, 0.5 * x * x / R, fl * jnp.abs(x) - 0.5 * R * fl * fl)


def _newton(M, a, a0, aref, R, rows: DofFriction, contact: Contact | None):
    """The Newton direction of ``c`` at ``a``, what scoring steps along it needs, and the rows'
    zones (:func:`_zones`). The Hessian carries no derivative: the direction's is needed
    only at the optimum, where the gradient it multiplies is zero."""
    nv = len(a)
    e = [minus(a[i], a0[i]) for i in range(nv)]
    g = _mv(M, e)
    x = _residuals(a, aref, rows, contact)
    zones = _zones(x, R, rows, contact)
    slopes = _slopes(x, R, rows, contact)
    sg = lambda v: v if is_constant(v) else jax.lax.stop_gradient(v)  # noqa: E731
    H = [[sg(mij) for mij in row] for row in M]
    for k, i in enumerate(rows.dofs):
        g[i] = total(g[i], slopes[k])
        H[i][i] = total(H[i][i], jnp.where(zones[k] == 0, 1 / sg(R[k]), 0.0))
    if contact is not None:
        n = len(rows.dofs)
        for k, j in enumerate(contact.jac):
            g = [total(gi, mul(ji, slopes[n + k])) for gi, ji in zip(g, j)]
            w = zones[n + k] / sg(contact.R[k])
            H = [[total(H[r][c], mul(w, sg(mul(j[r], j[c])))) for c in range(nv)] for r in range(nv)]
    d = [-di for di in linalg.solve_factored(linalg.cholesky(H), g)]
    return d, e, x, zones


def _cost(M, a, a0, aref, R, rows: DofFriction, contact: Contact | None):
    e = [minus(ai, bi) for ai, bi in zip(a, a0)]
    return total(mul(0.5, _dot(e, _mv(M, e))), *_costs(_residuals(a, aref, rows, contact), R, rows, contact))


def _line_search(e, d, x, dx, M, R, rows: DofFriction, contact: Contact | None):
    """The exact minimiser ``t >= 0`` of ``c(a + t d)``. Along ``d`` the cost is a convex,
    piecewise quadratic function of ``t`` whose derivative is piecewise linear and increasing, with
    its kinks where a row changes zone; between the last kink where the derivative is not positive
    and the first where it is, it is linear, so the zero is found by interpolation (beyond the last
    kink, by the curvature there). MuJoCo searches the same function by Newton steps. With contact
    rows the few step sizes of :func:`_best_step` would not do: a contact row's stiffness makes the
    first step from outside its zone overshoot by orders of magnitude, and every size then costs
    more than staying put."""
    Md = _mv(M, d)
    eMd, dMd = _dot(e, Md), _dot(d, Md)
    n = len(rows.dofs)
    per = [jnp.where(dk != 0, 1 / jnp.where(dk != 0, dk, 1.0), 0.0) for dk in dx]
    kinks = [mul(minus(mul(side * fl, Rk), xk), pk) for xk, pk, Rk, fl in zip(x, per, R, rows.loss) for side in (1.0, -1.0)]
    kinks += [mul(neg(xk), pk) for xk, pk in zip(x[n:], per[n:])]

    def slope(t):
        slopes = _slopes([total(xk, mul(t, dk)) for xk, dk in zip(x, dx)], R, rows, contact)
        return total(eMd, mul(t, dMd), *(mul(sk, dk) for sk, dk in zip(slopes, dx)))

    # Scalars, not a stacked axis: each kink's terms stay elementwise over the batch and fuse.
    lo, hi = jnp.zeros_like(eMd), jnp.full_like(eMd, jnp.inf)
    for t in kinks:
        t = jnp.maximum(t, 0.0)  # a kink behind (or none: a row not moving) stands at 0
        rising = slope(t) > 0
        lo, hi = jnp.where(rising, lo, jnp.maximum(lo, t)), jnp.where(rising, jnp.minimum(hi, t), hi)
    past = hi < jnp.inf
    hi = jnp.where(past, hi, lo + 1)
    s_lo, s_hi = slope(lo), slope(hi)
    curvature = dMd if contact is None else \
        total(dMd, *(jnp.where(contact.touching & (dk < 0), dk * dk / Rk, 0.0) for dk, Rk in zip(dx[n:], contact.R)))
    t = jnp.where(past, lo - s_lo * (hi - lo) / jnp.where(s_hi > s_lo, s_hi - s_lo, 1.0), lo - s_lo / curvature)
    return jnp.maximum(t, 0.0)


def _best_step(e, d, x, dx, M, R, rows: DofFriction):
    """The best of :data:`_STEPS` along ``d`` by the cost ``c`` (the first of the lowest), for
    friction rows alone: their slopes are bounded, so the Newton step never overshoots far, and
    this costs a third less than :func:`_line_search` (a B = 1024 sweep on the PUMA with friction
    ran at 2.3M steps/s against 1.5M)."""
    Md = _mv(M, d)
    eMd, dMd = _dot(e, Md), _dot(d, Md)
    t = best = None
    for size in _STEPS:
        # c(a + t d) - 1/2 e^T M e
        cost = total(size * eMd, 0.5 * size * size * dMd, *_costs([total(xk, mul(size, dk)) for xk, dk in zip(x, dx)], R, rows, None))
        if t is None:
            t, best = jnp.full_like(cost, size), cost
        else:
            lower = cost < best
            t, best = jnp.where(lower, size, t), jnp.where(lower, cost, best)
    return t


def _iterate(M, a0, aref, R, warm, contact, rows: DofFriction):
    """Newton steps from ``warm`` or ``a0``, whichever costs less (as MuJoCo starts), each with a
    line search (:func:`_line_search` with contact rows, else :func:`_best_step`), until the full
    step leaves every row in the zone it was taken for (the optimum: ``c`` equals the step's
    quadratic model there; that full step is taken, with no search), at most ``ITERATIONS``
    searched steps. Under ``vmap`` the loop runs until the slowest setting settles (in the
    default move, from the unconstrained start: 3.5 steps on average, at most 6)."""
    still = None if contact is None else dataclasses.replace(contact, aref=[0.0] * len(contact.aref))

    def direction(a):
        d, e, x, zones = _newton(M, a, a0, aref, R, rows, contact)
        dx = _residuals(d, [0.0] * len(aref), rows, still)
        moved = _zones([total(xk, dk) for xk, dk in zip(x, dx)], R, rows, contact)
        settled = functools.reduce(jnp.logical_and, [m == z for m, z in zip(moved, zones)])
        return a, d, e, x, dx, settled

    def body(carry):
        k, a, d, e, x, dx, settled = carry
        search = _best_step(e, d, x, dx, M, R, rows) if contact is None else _line_search(e, d, x, dx, M, R, rows, contact)
        t = jnp.where(settled, 1.0, search)  # settled settings (others still searching) take their full step
        return (k + 1, *direction([total(ai, mul(t, di)) for ai, di in zip(a, d)]))

    warmer = _cost(M, warm, a0, aref, R, rows, contact) < _cost(M, a0, a0, aref, R, rows, contact)
    start = [jnp.where(warmer, w, a) for w, a in zip(warm, a0)]
    _, a, d, _, _, _, settled = jax.lax.while_loop(lambda c: (c[0] < ITERATIONS) & ~c[-1], body, (0, *direction(start)))
    return [total(ai, jnp.where(settled, di, 0.0)) for ai, di in zip(a, d)]


def solve(stage, M, a0, dq, weight, rows: DofFriction, warm=None, contact: Contact | None = None):
    """The constrained acceleration ``a``, the constraint torque ``M (a - a0)``, the contact rows'
    forces (an empty list without ``contact``) and the next warm start (nv scalars each, but the
    forces), given the mass matrix ``M`` (nested), the unconstrained acceleration ``a0`` and joint
    speeds ``dq`` (nv scalars each), inverse weights ``weight`` (see :meth:`DofFriction.rows`), a
    warm start ``warm`` (the previous step's acceleration; None: ``a0``) and the wall's contact
    rows, solved together with the friction rows. ``stage``: :func:`jaximp.staging.stager`'s,
    for each of the two pieces."""
    aref, R = rows.rows(dq, weight)
    frozen = jax.tree_util.tree_map(jax.lax.stop_gradient, (M, a0, aref, R, a0 if warm is None else warm, contact))
    a = stage(lambda *args: _iterate(*args, rows), *frozen)

    def last_step(M, a, a0, aref, R, contact):
        d, _, _, _ = _newton(M, a, a0, aref, R, rows, contact)
        a = [total(ai, di) for ai, di in zip(a, d)]
        forces = [] if contact is None else [-f for f in _slopes(_residuals(a, aref, rows, contact), R, rows, contact)[len(rows.dofs):]]
        return a, _mv(M, [minus(ai, bi) for ai, bi in zip(a, a0)]), forces

    a_next, torque, forces = stage(last_step, M, a, a0, aref, R, contact)
    return a_next, torque, forces, a
