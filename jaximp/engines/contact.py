"""One soft contact between the end-effector sphere and a plane, solved exactly.

MuJoCo's constraint model for this contact, row by row. Frictionless (condim 1) there is one row,
``j = n^T J_p`` (the normal times the translational Jacobian at the sphere's centre). With friction
(condim 3, MuJoCo's default pyramidal cone) there are four, the pyramid's edges
``j = n^T J_c +- mu t_i^T J_c`` with ``J_c`` the Jacobian at the contact point and ``t_1, t_2`` the
contact frame's tangents (``mju_makeFrame`` of the normal). Each row has the reference
acceleration

    aref = -b (j dq) - k d(r) r,    k = 1 / (dmax^2 tc^2 zeta^2),  b = 2 / (dmax tc),

with ``r`` the signed gap, ``(tc, zeta)`` the ``solref`` (``tc`` at least two steps, MuJoCo's
"refsafe") and ``d(r)`` the ``solimp`` impedance, and the regulariser ``R = (1 - d) / d * w``.
``w`` is MuJoCo's diagonal approximation: the body's translational inverse weight at the
reference pose (``body_invweight0``), times ``2 mu^2 (1 + mu^2) / impratio`` for pyramid edges.

MuJoCo's solvers minimise a convex cost whose optimum satisfies, for the rows ``S`` that push
(the active set), ``(A_SS + R_S) f_S = -(J_S a0 - aref_S)`` with ``A = J M^-1 J^T`` and ``a0`` the
unconstrained acceleration, ``f_S >= 0``, and ``J_i a - aref_i >= 0`` for the others. With at most
four rows every active set is tried (2 or 16 small solves) and the consistent one is taken, so the
force is the converged solver's, not an iterate. The engine adds ``J^T f`` to the joint forces.

At the switches (the gap reaching zero, a row starting or stopping to push) the force is what
MuJoCo gives, and continuous, except where a contact starts at non-zero approach speed (the
damping term acts at once, as in MuJoCo). Gradients are those of the active set in force, exact
almost everywhere.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import linalg
from jaximp.errors import JaximpError
from jaximp.linalg import minus, mul, total
from jaximp.scene import Wall, contact_arm

# MuJoCo's bounds on the impedance and on R (mjMINIMP, mjMAXIMP, mjMINVAL).
_MIN_IMP, _MAX_IMP, _MIN_VAL = 1e-4, 0.9999, 1e-15


def contact_frame(normal) -> tuple:
    """MuJoCo's contact frame for a unit normal (``mju_makeFrame``): ``(normal, t1, t2)``,
    right-handed. Python floats for a constant normal (folded into the program); arrays for a
    traced one."""
    traced = isinstance(normal, jax.core.Tracer)
    xp = jnp if traced else np
    x = xp.asarray(normal) if traced else np.asarray(normal, float) / np.linalg.norm(normal)
    y = xp.where(xp.abs(x[1]) < 0.5, xp.asarray([0.0, 1.0, 0.0], x.dtype), xp.asarray([0.0, 0.0, 1.0], x.dtype))
    y = y - x * (x @ y)
    y = y / xp.linalg.norm(y)
    return tuple(tuple(axis[i] if traced else float(axis[i]) for i in range(3)) for axis in (x, y, xp.cross(x, y)))


@dataclasses.dataclass(frozen=True, eq=False)
class PlaneContact:
    """The wall's contact as the chain engine sees it.

    Attributes:
      point: ``(3,)`` a point of the plane (may be traced: one wall per vmapped setting).
      solref: ``(2,)`` MuJoCo ``(timeconst, dampratio)`` (may be traced).
      frame: the contact frame ``(normal, t1, t2)`` (the normal points to free space; may be traced).
      solimp: ``(5,)`` (constant). friction: sliding friction ``mu`` (0: frictionless).
      radius: the end-effector sphere's radius. invweight: ``body_invweight0`` of the ee body
        (translational). impratio: the model's ``opt.impratio``. dt: the physics step.
    """

    point: object
    solref: object
    frame: tuple
    solimp: tuple
    friction: float
    radius: float
    invweight: object
    impratio: float
    dt: float

    @classmethod
    def from_wall(cls, arm, wall: Wall, dt: float) -> PlaneContact:
        model = contact_arm(arm, wall).mj_model
        if wall.condim == 3 and model.opt.cone != 0:
            raise JaximpError("the chain engine's friction is MuJoCo's pyramidal cone; an elliptic cone runs on engine='mjx'")
        return cls(wall.point, wall.solref, contact_frame(wall.normal), wall.solimp, wall.friction, wall.radius,
                   float(model.body_invweight0[arm.ee_body_id, 0]), float(model.opt.impratio), float(dt))

    @property
    def normal(self) -> tuple:
        return self.frame[0]

    def with_plane(self, point, solref, normal=None) -> PlaneContact:
        frame = self.frame if normal is None else contact_frame(normal)
        return dataclasses.replace(self, point=point, solref=solref, frame=frame)

    def gap(self, site):
        """Signed distance from the sphere at ``site (3 scalars)`` to the plane (negative: inside)."""
        return sum(self.normal[i] * (site[i] - self.point[i]) for i in range(3)) - self.radius

    def rows(self, cols, gap) -> list:
        """The constraint rows (each ``nv`` scalars) from the site Jacobian's columns ``cols``
        (``nv`` 6-tuples: translation, rotation) at gap ``gap``."""
        n, t1, t2 = self.frame
        normal = [total(*(mul(n[r], c[r]) for r in range(3))) for c in cols]
        if not self.friction:
            return [normal]
        # The contact point sits on the normal, rho below the sphere's centre (the site): its
        # velocity along t1 is t1 . (v - rho n x w) = t1 . v - rho t2 . w, along t2 t2 . v + rho t1 . w.
        rho = total(self.radius, mul(0.5, gap))
        dot = lambda axis, c, off: total(*(mul(axis[r], c[r + off]) for r in range(3)))  # noqa: E731
        tangents = ([minus(dot(t1, c, 0), mul(rho, dot(t2, c, 3))) for c in cols],
                    [total(dot(t2, c, 0), mul(rho, dot(t1, c, 3))) for c in cols])
        mu = self.friction
        return [[total(a, mul(sign * mu, b)) for a, b in zip(normal, t)] for t in tangents for sign in (1.0, -1.0)]

    def impedance(self, r):
        """MuJoCo's ``solimp`` impedance ``d(r)`` of gap ``r``."""
        dmin, dmax, width, mid, power = self.solimp
        if dmin == dmax or width <= _MIN_VAL:
            return jnp.full_like(r, 0.5 * (dmin + dmax))
        x = jnp.clip(jnp.abs(r) / width, 0.0, 1.0)
        if power == 1:
            y = x
        else:
            lo = x**power / mid ** (power - 1) if mid > 0 else jnp.zeros_like(x)
            hi = 1 - (1 - x) ** power / (1 - mid) ** (power - 1) if mid < 1 else jnp.ones_like(x)
            y = jnp.where(x <= mid, lo, hi)
        return jnp.clip(dmin + y * (dmax - dmin), _MIN_IMP, _MAX_IMP)

    def reference(self, r, speeds):
        """Per row, the reference acceleration and regulariser ``(aref, R)`` at gap ``r`` and row
        speeds ``speeds = J dq`` (MuJoCo makes both in its position and velocity stages)."""
        dmax = self.solimp[1]
        timeconst = jnp.maximum(self.solref[0], 2 * self.dt)
        damp_ratio = self.solref[1]
        k = 1 / (dmax**2 * timeconst**2 * damp_ratio**2)
        b = 2 / (dmax * timeconst)
        imp = self.impedance(r)
        mu = self.friction
        weight = self.invweight * (2 * mu**2 * (1 + mu**2) / self.impratio if mu else 1.0)
        R = jnp.maximum((1 - imp) / imp * weight, _MIN_VAL)
        return [-b * v - k * imp * r for v in speeds], [R] * len(speeds)

    def wrench(self, forces, gap, frame, dtype):
        """The wrench ``(6,)`` the contact's row ``forces`` exert on the end effector, at the site
        (``frame``: :attr:`frame`, passed in so that a traced one is an input where this runs)."""
        n, t1, t2 = (jnp.stack([jnp.asarray(v, dtype) for v in axis]) for axis in frame)
        if not self.friction:
            return jnp.concatenate([n * forces[0], jnp.zeros(3, dtype)])
        mu = self.friction
        f = n * sum(forces) + mu * (forces[0] - forces[1]) * t1 + mu * (forces[2] - forces[3]) * t2
        arm = -(self.radius + 0.5 * gap) * n  # from the site to the contact point
        return jnp.concatenate([f, jnp.cross(arm, f)])


def row_forces(touching, free_acc, A, aref, R) -> list:
    """The rows' forces at the optimum of MuJoCo's soft-constraint cost, by trying every active set.

    Args:
      touching: traced bool, the gap is closed (no rows otherwise).
      free_acc: per row ``J_i a0``. A: ``J M^-1 J^T`` (nested). aref, R: per row.
    """
    n = len(free_acc)
    a0 = [minus(free_acc[i], aref[i]) for i in range(n)]
    best, forces = None, None
    for size in range(n + 1):
        for S in itertools.combinations(range(n), size):
            f = [0.0] * n
            if S:
                factor = linalg.cholesky([[total(A[i][j], R[i] if i == j else 0.0) for j in S] for i in S])
                for i, fi in zip(S, linalg.solve_factored(factor, [-a0[i] for i in S])):
                    f[i] = fi
            # How far this set is from consistent: a pulling row, or an idle row pushed into.
            slack = [-f[i] for i in S] + [-total(a0[i], *(mul(A[i][j], f[j]) for j in S)) for i in range(n) if i not in S]
            violation = jnp.max(jnp.stack(jnp.broadcast_arrays(*slack)), axis=0)
            if best is None:
                best, forces = violation, f
            else:
                better = violation < best
                best = jnp.where(better, violation, best)
                forces = [jnp.where(better, new, old) for new, old in zip(f, forces)]
    return [jnp.where(touching, fi, 0.0) for fi in forces]
