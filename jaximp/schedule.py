"""Variable impedance: gains that change over a run. :class:`GainSchedule` holds diagonal gains
sampled once per control period (with the stability condition a schedule must meet, below);
:class:`ContactGains` switches smoothly between free-space and in-contact gains on the measured
contact force.

The condition is Kronander and Billard's ("Stability considerations for variable impedance
control", IEEE T-RO 2016) for the target dynamics of each task axis, ``m x'' + b(t) x' + k(t) x =
0`` with a constant inertia ``m``: with ``V = m x'^2 / 2 + (k + alpha b) x^2 / 2 + alpha m x x'``,
the origin is globally uniformly stable if for some ``alpha > 0``

  1. ``b(t) - alpha m > 0``, and
  2. ``k'(t) + alpha b'(t) - 2 alpha k(t) < 0``.

Stiffness may fall at any rate; it may rise only as fast as the damping and ``alpha`` allow. On a
sampled schedule, condition 2 is read as ``(w[i+1] - w[i]) / dt < 2 alpha min(k[i], k[i+1])`` with
``w = k + alpha b``. For an arm, ``m`` is an upper bound of the task-space inertia along the path
(:func:`jaximp.param.task_mass` at a few poses, with a margin): the condition is sufficient for
the ideal closed loop (exact compensation, no delay), not a proof for a plant with delay or
saturation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import pytree
from jaximp.control import GAIN_FIELDS, LAW_GAINS, Gains
from jaximp.errors import JaximpError


@pytree.register
@dataclasses.dataclass(frozen=True)
class GainSchedule:
    """Diagonal K(t) and B(t), one row per control period of a run, validated on construction.

    Attributes:
      K: ``(T, 6)`` stiffness per period (N/m, N m/rad). B: ``(T, 6)`` damping (N s/m, N m s/rad).
      F_d: desired contact wrench ``(6,)``, constant over the run (default zero).

    Example:
      >>> ramp = np.linspace(100, 400, 1000)[:, None] * np.ones(6)
      >>> GainSchedule(K=ramp, B=np.full((1000, 6), 20.0)).at(999).K.tolist()
      [400.0, 400.0, 400.0, 400.0, 400.0, 400.0]
    """

    K: jax.Array
    B: jax.Array
    F_d: jax.Array | None = None

    def __post_init__(self):
        if not (pytree.is_concrete(self.K) and pytree.is_concrete(self.B)):
            if self.F_d is None:
                object.__setattr__(self, "F_d", jnp.zeros(6, jnp.result_type(self.K)))
            return
        K, B = (np.asarray(getattr(self, n), dtype=float) for n in ("K", "B"))
        for name, a in (("K", K), ("B", B)):
            if a.ndim != 2 or a.shape[1] != 6 or a.shape[0] < 1:
                raise JaximpError(f"GainSchedule {name} must be (T, 6): a diagonal gain per control period, got shape {a.shape}")
            if not np.all(np.isfinite(a) & (a > 0)):
                raise JaximpError(f"GainSchedule {name} must be finite and positive at every period")
        if K.shape != B.shape:
            raise JaximpError(f"GainSchedule K and B must have the same number of periods, got {K.shape} and {B.shape}")
        F_d = np.zeros(6) if self.F_d is None else np.asarray(self.F_d, dtype=float)
        if F_d.shape != (6,) or not np.all(np.isfinite(F_d)):
            raise JaximpError(f"F_d must be a finite (6,) wrench, got shape {F_d.shape}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "F_d", F_d)

    @property
    def periods(self) -> int:
        return self.K.shape[0]

    def at(self, i) -> Gains:
        """The gains of period ``i`` (an int or a traced index)."""
        return Gains(K=self.K[i], B=self.B[i], F_d=self.F_d)


def stability_margins(schedule: GainSchedule, mass, alpha, dt: float):
    """The two Kronander-Billard conditions (module docstring) as margins that must be positive.

    Args:
      schedule: the gains. mass, alpha: ``(6,)`` (or scalars) per axis: the inertia bound and
        the condition's rate (1/s). dt: the control period (s).

    Returns:
      ``(damping (T, 6), rate (T - 1, 6))``: ``b - alpha m`` and ``2 alpha min(k[i], k[i+1]) -
      (w[i+1] - w[i]) / dt``.
    """
    K, B = jnp.asarray(schedule.K), jnp.asarray(schedule.B)
    mass, alpha = jnp.asarray(mass, K.dtype), jnp.asarray(alpha, K.dtype)
    w = K + alpha * B
    return B - alpha * mass, 2 * alpha * jnp.minimum(K[1:], K[:-1]) - jnp.diff(w, axis=0) / dt


def smooth_basis(periods: int, knots: int) -> np.ndarray:
    """``(periods, knots)`` weights of a C1 cubic (Catmull-Rom) curve through ``knots`` values
    spread evenly over the run, ends clamped: ``values (periods,) = basis @ knot_values``."""
    if knots == 1:
        return np.ones((periods, 1))
    s = np.linspace(0.0, knots - 1.0, periods)
    i = np.minimum(np.floor(s).astype(int), knots - 2)
    u = (s - i)[:, None]
    # Catmull-Rom weights of the points i-1, i, i+1, i+2 (indices clamped at the ends).
    weights = np.hstack([-0.5 * u**3 + u**2 - 0.5 * u, 1.5 * u**3 - 2.5 * u**2 + 1,
                         -1.5 * u**3 + 2 * u**2 + 0.5 * u, 0.5 * u**3 - 0.5 * u**2])
    basis = np.zeros((periods, knots))
    for j, offset in enumerate((-1, 0, 1, 2)):
        np.add.at(basis, (np.arange(periods), np.clip(i + offset, 0, knots - 1)), weights[:, j])
    return basis


@pytree.register
@dataclasses.dataclass(frozen=True)
class ContactGains:
    """Gains scheduled on the contact state: ``free`` while the measured contact force is small,
    ``contact`` once it passes ``threshold``, blended smoothly in between:
    ``g = (1 - s) free + s contact`` (K, B, F_d and the laws' other gains alike), ``s`` rising from 0 at
    ``|f| = threshold - width`` to 1 at ``threshold + width`` along a smoothstep (C1), ``|f|`` the
    magnitude of the measured external force (the wrench's first three entries, measured one
    period late, as the hybrid law reads it). Away from contact the gains are exactly ``free``.
    A blend of SPD gains is SPD for every ``s``, but switching between two stable impedances is
    not by itself proven stable: check the run (``Result.diverged``).

    Attributes:
      free, contact: unbatched :class:`jaximp.Gains` of the same form (both diagonal or both full).
      threshold: contact force (N) at which the blend is half way. width: half the force band
        (N) of the blend; at most ``threshold``, so that no contact means the free gains.

    Example:
      >>> soft = ContactGains(free=Gains(K=[3e3] * 3 + [300] * 3, B=[60] * 3 + [6] * 3),
      ...                     contact=Gains(K=[300] * 3 + [300] * 3, B=[60] * 3 + [6] * 3), threshold=2.0)
      >>> float(soft.blend(np.zeros(6)).K[0]), float(soft.blend([0.0, 0.0, 5.0, 0, 0, 0]).K[0])
      (3000.0, 300.0)
    """

    free: Gains
    contact: Gains
    threshold: float = 2.0
    width: float = 0.5

    def __post_init__(self):
        if not all(isinstance(g, Gains) for g in (self.free, self.contact)):
            raise JaximpError("ContactGains free and contact must be jaximp.Gains")
        if not (pytree.is_concrete(self.free.K) and pytree.is_concrete(self.contact.K)):
            return
        if self.free.batch_shape or self.contact.batch_shape:
            raise JaximpError("ContactGains takes one setting each for free and contact (unbatched Gains)")
        if np.shape(self.free.K) != np.shape(self.contact.K) or np.shape(self.free.B) != np.shape(self.contact.B):
            raise JaximpError("ContactGains free and contact gains must have the same form: both diagonal (6,) or "
                              f"both full (6, 6), got K {np.shape(self.free.K)} and {np.shape(self.contact.K)}")
        for name in LAW_GAINS:
            if (getattr(self.free, name) is None) != (getattr(self.contact, name) is None):
                raise JaximpError(f"ContactGains: give {name} for both free and contact gains, or for neither")
        check_band(self.threshold, self.width, "ContactGains")

    @property
    def batch_shape(self) -> tuple:
        return ()

    @property
    def F_d(self):
        """The desired contact wrench ``(6,)``: the in-contact gains' (what objectives compare the
        contact force with)."""
        return self.contact.F_d

    def blend(self, force) -> Gains:
        """The gains for a measured external wrench ``force (6,)``."""
        f = jnp.asarray(force)
        magnitude = jnp.sqrt(jnp.sum(f[:3] ** 2) + 1e-12)  # smooth at zero force
        u = jnp.clip((magnitude - self.threshold + self.width) / (2 * self.width), 0.0, 1.0)
        s = u * u * (3 - 2 * u)
        mix = lambda a, b: None if a is None else (1 - s) * a + s * b  # noqa: E731
        return Gains(**{name: mix(getattr(self.free, name), getattr(self.contact, name)) for name in GAIN_FIELDS})


def check_band(threshold, width, owner: str) -> None:
    """Refuse a contact blend band that is not ``0 < width <= threshold`` (forces in N)."""
    for name, value in (("threshold", threshold), ("width", width)):
        if not (isinstance(value, (int, float)) and 0 < value < np.inf):
            raise JaximpError(f"{owner} {name} must be a positive force (N), got {value!r}")
    if width > threshold:
        raise JaximpError(f"{owner} width ({width!r} N) must be at most threshold ({threshold!r} N), so that "
                          "no contact force means the free-space gains")
