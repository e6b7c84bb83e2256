"""One soft contact between the end-effector sphere and a plane, in closed form.

MuJoCo's constraint model for a single frictionless contact (condim 1): the constraint row is
``j = n^T J_p`` (the normal times the translational Jacobian at the sphere's centre; any point on
the normal line gives the same row), its reference acceleration is

    aref = -b (j dq) - k d(r) r,    k = 1 / (dmax^2 tc^2 zeta^2),  b = 2 / (dmax tc),

with ``r`` the signed gap, ``(tc, zeta)`` the ``solref`` (``tc`` at least two steps, MuJoCo's
"refsafe") and ``d(r)`` the ``solimp`` impedance, and its regulariser is
``R = (1 - d) / d * w`` with ``w`` the body's translational inverse weight at the model's
reference pose (``body_invweight0``, MuJoCo's diagonal approximation). MuJoCo's solvers minimise
a convex cost whose optimum, for one row, is

    f = max(0, -(j a0 - aref) / (j M^-1 j^T + R))    when r <= 0 (else no contact),

``a0`` the unconstrained acceleration. The engine adds ``j^T f`` to the joint forces. At the
switches (the gap reaching zero, the force reaching zero) the force is what MuJoCo gives: zero
on one side, this expression on the other; it is continuous in ``a0`` and ``r`` except where a
contact starts at non-zero approach speed (the damping term acts at once, as in MuJoCo). Gradients
are those of the active side, exact almost everywhere.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaximp.errors import JaximpError
from jaximp.scene import Wall, contact_arm

# MuJoCo's bounds on the impedance and on R (mjMINIMP, mjMAXIMP, mjMINVAL).
_MIN_IMP, _MAX_IMP, _MIN_VAL = 1e-4, 0.9999, 1e-15


@dataclasses.dataclass(frozen=True, eq=False)
class PlaneContact:
    """The wall's contact as the chain engine sees it.

    Attributes:
      point: ``(3,)`` a point of the plane (may be traced: one wall per vmapped setting).
      solref: ``(2,)`` MuJoCo ``(timeconst, dampratio)`` (may be traced).
      normal: unit normal ``(3,)`` towards free space (constant). solimp: ``(5,)`` (constant).
      radius: the end-effector sphere's radius. invweight: ``body_invweight0`` of the ee body
        (translational). dt: the physics step (for the time-constant floor).
    """

    point: object
    solref: object
    normal: tuple
    solimp: tuple
    radius: float
    invweight: float
    dt: float

    @classmethod
    def from_wall(cls, arm, wall: Wall, dt: float) -> PlaneContact:
        if wall.condim != 1:
            raise JaximpError("the chain engine's contact is frictionless (condim 1); a wall with friction runs on engine='mjx'")
        invweight = float(contact_arm(arm, wall).mj_model.body_invweight0[arm.ee_body_id, 0])
        return cls(wall.point, wall.solref, wall.normal, wall.solimp, wall.radius, invweight, float(dt))

    def with_plane(self, point, solref) -> PlaneContact:
        return dataclasses.replace(self, point=point, solref=solref)

    def gap(self, site):
        """Signed distance from the sphere at ``site (3 scalars)`` to the plane (negative: inside)."""
        return sum(self.normal[i] * (site[i] - self.point[i]) for i in range(3)) - self.radius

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

    def row(self, r, speed):
        """The constraint row's reference acceleration and regulariser ``(aref, R)`` at gap ``r``
        and normal speed ``speed = j dq`` (MuJoCo makes both in its position and velocity stages)."""
        dmax = self.solimp[1]
        timeconst = jnp.maximum(self.solref[0], 2 * self.dt)
        damp_ratio = self.solref[1]
        k = 1 / (dmax**2 * timeconst**2 * damp_ratio**2)
        b = 2 / (dmax * timeconst)
        imp = self.impedance(r)
        return -b * speed - k * imp * r, jnp.maximum((1 - imp) / imp * self.invweight, _MIN_VAL)


def normal_force(r, free_acc, inv_mass, aref, R):
    """The contact's normal force (N, >= 0) at gap ``r``, from the unconstrained normal
    acceleration ``free_acc = j a0``, ``inv_mass = j M^-1 j^T`` and the row's ``aref``, ``R``."""
    gap_acc = free_acc - aref
    return jnp.where((r <= 0) & (gap_acc < 0), -gap_acc / (inv_mass + R), 0.0)
