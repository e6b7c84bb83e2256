"""Parameterisations that keep gains valid by construction, for gradient-based tuning.

Each is a small frozen dataclass with ``init(gains) -> params`` (an unconstrained pytree) and
``gains(params, F_d) -> Gains``. Bounds hold for every parameter value, so an optimiser step can
never produce a negative, indefinite or out-of-range gain (nothing is clipped after the step).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaximp.control import FORCE_GAINS, Gains, LawConfig
from jaximp.errors import JaximpError
from jaximp.schedule import ContactGains, GainSchedule, check_band, smooth_basis


def _check_bounds(bounds, name):
    lo, hi = (float(v) for v in bounds)
    if not (0 < lo < hi and np.isfinite(hi)):
        raise JaximpError(f"{name} must be (low, high) with 0 < low < high, got {bounds!r}")
    return lo, hi


def _to_bounded(x, bounds):
    """Positive values in ``(lo, hi)`` -> unconstrained: logit of the position in log space."""
    lo, hi = bounds
    x = np.clip(np.asarray(x, dtype=float), lo * (1 + 1e-6), hi * (1 - 1e-6))
    u = (np.log(x) - np.log(lo)) / (np.log(hi) - np.log(lo))
    return np.log(u) - np.log1p(-u)


def _from_bounded(theta, bounds):
    lo, hi = bounds
    # The clip only removes float32 rounding of exp at the ends (exp(log(1e4)) = 10000.001).
    return jnp.clip(jnp.exp(np.log(lo) + (np.log(hi) - np.log(lo)) * jax.nn.sigmoid(theta)), lo, hi)


def _diagonal(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return np.diagonal(a, axis1=-2, axis2=-1).copy() if a.shape[-2:] == (6, 6) else a


@dataclasses.dataclass(frozen=True)
class Diagonal:
    """Diagonal K and B, each ``exp`` of a sigmoid-bounded log: ``K in (K_bounds)``, ``B in (B_bounds)``.

    Example:
      >>> box = Diagonal(K_bounds=(1.0, 1e4), B_bounds=(0.01, 1e3))
      >>> theta = box.init(Gains(K=[100] * 6, B=[10] * 6))   # unconstrained: any real values
      >>> gains = box.gains({"K": theta["K"] + 50.0, "B": theta["B"] - 50.0}, F_d=np.zeros(6))
      >>> round(float(np.max(gains.K)), 3), round(float(np.min(gains.B)), 6)   # at the bounds, not beyond
      (10000.0, 0.01)
    """

    K_bounds: tuple = (1.0, 1e5)
    B_bounds: tuple = (0.01, 1e4)

    def __post_init__(self):
        object.__setattr__(self, "K_bounds", _check_bounds(self.K_bounds, "K_bounds"))
        object.__setattr__(self, "B_bounds", _check_bounds(self.B_bounds, "B_bounds"))

    def init(self, gains: Gains) -> dict:
        return {"K": _to_bounded(_diagonal(gains.K), self.K_bounds), "B": _to_bounded(_diagonal(gains.B), self.B_bounds)}

    def gains(self, params: dict, F_d) -> Gains:
        return Gains(K=_from_bounded(params["K"], self.K_bounds), B=_from_bounded(params["B"], self.B_bounds), F_d=F_d)


@dataclasses.dataclass(frozen=True)
class DampingRatio:
    """Stiffness and damping ratio per axis: ``B = 2 zeta sqrt(K m)`` (the original's
    ``B ~ 2 sqrt(K M)``, generalised per axis), ``m`` the diagonal of the task-space inertia
    ``Lambda = (J M^-1 J^T)^-1`` at the start pose (see :func:`task_mass`).

    Example:
      >>> arm = jaximp.load_arm("puma560")
      >>> ratio = DampingRatio(mass=task_mass(arm, arm.home))
      >>> gains = ratio.gains(ratio.init(Gains(K=[100] * 6, B=[10] * 6)), F_d=np.zeros(6))
    """

    mass: tuple
    K_bounds: tuple = (1.0, 1e5)
    zeta_bounds: tuple = (0.05, 5.0)

    def __post_init__(self):
        mass = tuple(float(v) for v in np.broadcast_to(np.asarray(self.mass, float), (6,)))
        if not all(v > 0 for v in mass):
            raise JaximpError(f"mass must be 6 positive task-space masses/inertias, got {self.mass!r}")
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "K_bounds", _check_bounds(self.K_bounds, "K_bounds"))
        object.__setattr__(self, "zeta_bounds", _check_bounds(self.zeta_bounds, "zeta_bounds"))

    def init(self, gains: Gains) -> dict:
        K, B = _diagonal(gains.K), _diagonal(gains.B)
        zeta = B / (2 * np.sqrt(K * np.asarray(self.mass)))
        return {"K": _to_bounded(K, self.K_bounds), "zeta": _to_bounded(zeta, self.zeta_bounds)}

    def gains(self, params: dict, F_d) -> Gains:
        K = _from_bounded(params["K"], self.K_bounds)
        zeta = _from_bounded(params["zeta"], self.zeta_bounds)
        return Gains(K=K, B=2 * zeta * jnp.sqrt(K * jnp.asarray(self.mass)), F_d=F_d)


@dataclasses.dataclass(frozen=True)
class Cholesky:
    """Full SPD K and B: ``L L^T + min I`` with ``L = D U``, D a positive (exp) diagonal and U
    unit lower triangular, its entries ``COUPLING * lower``. The unconstrained values are
    relative (log-scales of the axes, couplings as fractions of them), so one step size suits stiff
    and soft axes alike.

    Example:
      >>> chol = Cholesky()
      >>> gains = chol.gains(chol.init(Gains(K=[100] * 6, B=[10] * 6)), F_d=np.zeros(6))
      >>> np.asarray(gains.K).shape
      (6, 6)
    """

    K_min: float = 1.0
    B_min: float = 0.01
    # A step of 1 in ``lower`` moves a coupling by 0.1 of its axes' scale. On the free-space and
    # contact tasks (42 parameters, 90 and 60 s) CMA-ES ended 3 % and 20 % lower than on
    # absolute factors (L's entries themselves) and the gradient 6 % and 2 % lower; with a scale of
    # 1 CMA-ES gained more on contact (27 %) but Adam's steps of the learning rate in every
    # coupling left the gradient 3x higher on free space.
    COUPLING = 0.1

    def __post_init__(self):
        if not (self.K_min > 0 and self.B_min > 0):
            raise JaximpError(f"K_min and B_min must be positive, got {self.K_min!r}, {self.B_min!r}")

    @staticmethod
    def _factor(M, minimum):
        M = np.asarray(M, dtype=float)
        M = np.diag(M) if M.ndim == 1 else M
        L = np.linalg.cholesky(M - minimum * np.eye(6) + 1e-12 * np.eye(6))
        d = np.diag(L)
        return {"log_diag": np.log(d), "lower": (L / d[:, None])[np.tril_indices(6, -1)] / Cholesky.COUPLING}

    @staticmethod
    def _matrix(p, minimum):
        lower = jnp.asarray(p["lower"])
        U = jnp.eye(6, dtype=lower.dtype).at[np.tril_indices(6, -1)].set(Cholesky.COUPLING * lower)
        L = jnp.exp(p["log_diag"])[:, None] * U
        return L @ L.T + minimum * jnp.eye(6, dtype=L.dtype)

    def init(self, gains: Gains) -> dict:
        K, B = (np.asarray(m) for m in gains.matrices())
        if np.linalg.eigvalsh(K).min() <= self.K_min or np.linalg.eigvalsh(B).min() <= self.B_min:
            raise JaximpError("initial K and B must exceed K_min and B_min (all eigenvalues)")
        return {"K": self._factor(K, self.K_min), "B": self._factor(B, self.B_min)}

    def gains(self, params: dict, F_d) -> Gains:
        return Gains(K=self._matrix(params["K"], self.K_min), B=self._matrix(params["B"], self.B_min), F_d=F_d)


@dataclasses.dataclass(frozen=True)
class ContactSwitch:
    """Free-space and in-contact gains, each in the parameterisation ``inner`` (default
    :class:`Diagonal`: 24 parameters), blended on the measured contact force
    (:class:`jaximp.schedule.ContactGains` with ``threshold`` and ``width``, in N). Both start
    from the same gains.

    Example:
      >>> switch = ContactSwitch(threshold=3.0)
      >>> g = switch.gains(switch.init(Gains(K=[100] * 6, B=[10] * 6)), F_d=np.zeros(6))
      >>> round(float(g.free.K[0]), 3), g.threshold
      (100.0, 3.0)
    """

    inner: object = Diagonal()
    threshold: float = 2.0
    width: float = 0.5

    def __post_init__(self):
        if isinstance(self.inner, (ContactSwitch, VariableImpedance)):
            raise JaximpError("ContactSwitch's inner parameterisation gives constant gains: Diagonal, DampingRatio or Cholesky")
        check_band(self.threshold, self.width, "ContactSwitch")

    def init(self, gains: Gains) -> dict:
        theta = self.inner.init(gains)
        return {"free": theta, "contact": jax.tree_util.tree_map(np.copy, theta)}

    def gains(self, params: dict, F_d) -> ContactGains:
        return ContactGains(free=self.inner.gains(params["free"], F_d), contact=self.inner.gains(params["contact"], F_d),
                            threshold=self.threshold, width=self.width)


def _law_gain_start(gains: Gains, name: str) -> np.ndarray:
    """``gains``' own ``name`` (one of :data:`jaximp.control.LAW_GAINS`), else :class:`LawConfig`'s, ``(6,)``."""
    if getattr(gains, name) is not None:
        return np.asarray(getattr(gains, name), float)
    defaults = LawConfig()
    return np.repeat(defaults.admittance_mass, 3) if name == "M_d" else np.full(6, getattr(defaults, name))


class _WithLawGains:
    """K and B in ``inner`` (a parameterisation of constant gains) and some of the laws' other
    gains (:data:`jaximp.control.LAW_GAINS`), each a bounded log per axis as in
    :class:`Diagonal`, on the axes ``_spec`` names (0 on the others); they start from the gains'
    own, else from :class:`LawConfig`'s. ``_spec() -> {name: (axes, lo (6,), hi (6,))}``."""

    def _check_inner(self):
        if not isinstance(self.inner, (Diagonal, DampingRatio, Cholesky)):
            raise JaximpError(f"{type(self).__name__}'s inner parameterisation must give constant gains: Diagonal, "
                              "DampingRatio or Cholesky")

    @property
    def law_gains(self) -> tuple:
        """The names of the laws' gains it tunes besides K and B."""
        return tuple(self._spec())

    def init(self, gains: Gains) -> dict:
        params = {"inner": self.inner.init(gains)}
        for name, (axes, lo, hi) in self._spec().items():
            params[name] = _to_bounded(_law_gain_start(gains, name)[axes], (lo[axes], hi[axes]))
        return params

    def gains(self, params: dict, F_d) -> Gains:
        law = {}
        for name, (axes, lo, hi) in self._spec().items():
            value = _from_bounded(params[name], (lo[axes], hi[axes]))
            law[name] = jnp.zeros(6, value.dtype).at[axes].set(value)
        return dataclasses.replace(self.inner.gains(params["inner"], F_d), **law)


@dataclasses.dataclass(frozen=True)
class ForceGains(_WithLawGains):
    """The hybrid law's force gains tuned with the impedance gains: K and B in the
    parameterisation ``inner`` (default :class:`Diagonal`) and, on each force-controlled axis
    (``axes``, the law's ``LawConfig.force_axes``), ``force_kp`` in ``kp_bounds`` (N per N) and
    ``force_ki`` in ``ki_bounds`` (1/s): 14 parameters with one force axis. They start from
    ``gains0``'s force gains, else from :class:`LawConfig`'s; the other axes' force gains are 0
    (the law does not read them).

    Example:
      >>> force = ForceGains(kp_bounds=(0.01, 10.0), ki_bounds=(0.1, 1000.0))
      >>> g = force.gains(force.init(Gains(K=[100] * 6, B=[10] * 6, force_ki=40.0)), F_d=np.zeros(6))
      >>> round(float(g.force_kp[2]), 3), round(float(g.force_ki[2]), 3), float(g.force_ki[0])
      (0.5, 40.0, 0.0)
    """

    inner: object = Diagonal()
    axes: tuple = (False, False, True, False, False, False)
    kp_bounds: tuple = (0.01, 10.0)
    ki_bounds: tuple = (0.1, 1000.0)

    def __post_init__(self):
        self._check_inner()
        axes = tuple(self.axes)
        if len(axes) != 6 or not all(isinstance(a, (bool, np.bool_)) for a in axes) or not any(axes):
            raise JaximpError(f"ForceGains axes must be 6 booleans with at least one force axis, got {self.axes!r}")
        object.__setattr__(self, "axes", tuple(bool(a) for a in axes))
        object.__setattr__(self, "kp_bounds", _check_bounds(self.kp_bounds, "kp_bounds"))
        object.__setattr__(self, "ki_bounds", _check_bounds(self.ki_bounds, "ki_bounds"))

    def _spec(self) -> dict:
        axes = np.flatnonzero(self.axes)
        return {name: (axes, np.full(6, lo), np.full(6, hi)) for name, (lo, hi) in zip(FORCE_GAINS, (self.kp_bounds, self.ki_bounds))}


@dataclasses.dataclass(frozen=True)
class VirtualMass(_WithLawGains):
    """The admittance law's virtual inertia ``M_d`` tuned with its K and B (``inner``, default
    :class:`Diagonal`): per axis, in ``mass_bounds`` (kg) on the translational axes and
    ``inertia_bounds`` (kg m^2) on the rotational ones, 18 parameters with :class:`Diagonal`.
    It starts from ``gains0``'s ``M_d``, else from ``LawConfig().admittance_mass``.

    Example:
      >>> mass = VirtualMass(mass_bounds=(0.1, 100.0), inertia_bounds=(0.01, 10.0))
      >>> g = mass.gains(mass.init(Gains(K=[100] * 6, B=[10] * 6)), F_d=np.zeros(6))
      >>> [round(float(m), 3) for m in g.M_d]
      [10.0, 10.0, 10.0, 1.0, 1.0, 1.0]
    """

    inner: object = Diagonal()
    mass_bounds: tuple = (0.1, 100.0)
    inertia_bounds: tuple = (0.01, 10.0)

    def __post_init__(self):
        self._check_inner()
        object.__setattr__(self, "mass_bounds", _check_bounds(self.mass_bounds, "mass_bounds"))
        object.__setattr__(self, "inertia_bounds", _check_bounds(self.inertia_bounds, "inertia_bounds"))

    def _spec(self) -> dict:
        (m_lo, m_hi), (i_lo, i_hi) = self.mass_bounds, self.inertia_bounds
        return {"M_d": (np.arange(6), np.array([m_lo] * 3 + [i_lo] * 3), np.array([m_hi] * 3 + [i_hi] * 3))}


@dataclasses.dataclass(frozen=True)
class VariableImpedance:
    """Variable impedance K(t), B(t) on ``knots`` smooth knots, stable by construction: every
    parameter value gives a schedule that meets Kronander and Billard's condition
    (:mod:`jaximp.schedule`) for the axis inertias ``mass`` and rates ``alpha``.

    Per axis, with ``w = k + alpha (b - alpha m)``: a share ``phi`` in (0.001, 0.999) of ``w``
    goes to damping (``b = alpha m + phi w / alpha``, so condition 1 holds) and the rest is the
    stiffness (``k = (1 - phi) w``); ``log w`` moves by a rate that may be anything below
    ``log(1 + 0.99 * 2 alpha dt (1 - phi)) / dt`` (so condition 2 holds, with a 1 % margin) and
    is capped so ``w <= K_max``, with ``K_min`` added. ``phi`` and the rate are smooth curves
    (:func:`jaximp.schedule.smooth_basis`) through their knot values. Parameters: ``log w`` at
    the start ``(6,)``, the share's logit and the rate at each knot ``(knots, 6)``: ``6 + 12 *
    knots`` numbers (198 for 16 knots).

    Attributes:
      periods: control periods of the run (the reference's length). mass: ``(6,)`` upper bounds
        of each axis's task-space inertia (kg, kg m^2; see :func:`task_mass`). alpha: the rate
        per axis (1/s), at most ``B / mass`` of the initial gains (condition 1 at the start);
        a larger alpha lets the stiffness rise faster. knots: knots per curve. dt: control period.

    Example:
      >>> vi = VariableImpedance(periods=1000, mass=[5, 5, 5, 0.1, 0.1, 0.1], alpha=[1, 1, 1, 5, 5, 5])
      >>> g = Gains(K=[100] * 3 + [10] * 3, B=[10] * 3 + [1] * 3)
      >>> schedule = vi.gains(vi.init(g), g.F_d)     # constant: the initial gains at every period
      >>> np.asarray(schedule.K).shape
      (1000, 6)
    """

    periods: int
    mass: tuple
    alpha: tuple
    knots: int = 16
    dt: float = 1e-3
    K_min: float = 1.0
    K_max: float = 1e5

    # The share of w given to damping stays inside (SHARE_EDGE, 1 - SHARE_EDGE).
    SHARE_EDGE = 1e-3

    def __post_init__(self):
        for name in ("mass", "alpha"):
            value = np.broadcast_to(np.asarray(getattr(self, name), float), (6,))
            if not np.all(np.isfinite(value) & (value > 0)):
                raise JaximpError(f"{name} must be 6 positive values (or one), got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if not (isinstance(self.periods, int) and self.periods >= 2 and isinstance(self.knots, int) and 1 <= self.knots <= self.periods):
            raise JaximpError(f"periods must be an integer >= 2 and knots between 1 and periods, got {self.periods!r}, {self.knots!r}")
        if not (self.dt > 0 and 0 < self.K_min < self.K_max < np.inf):
            raise JaximpError(f"need dt > 0 and 0 < K_min < K_max, got {self.dt!r}, {self.K_min!r}, {self.K_max!r}")

    def init(self, gains: Gains) -> dict:
        """Parameters of the constant schedule equal to ``gains``' diagonal."""
        K, B = _diagonal(gains.K), _diagonal(gains.B)
        mass, alpha = np.array(self.mass), np.array(self.alpha)
        if K.shape != (6,) or np.any(B <= alpha * mass):
            raise JaximpError(f"VariableImpedance starts from one diagonal setting with B > alpha * mass on every axis "
                              f"(stability condition 1); B = {np.round(B, 4).tolist()}, alpha * mass = "
                              f"{np.round(alpha * mass, 4).tolist()}: lower alpha or raise B")
        w = np.clip(K + alpha * (B - alpha * mass) - self.K_min, 1e-9, self.K_max)
        phi = np.clip(alpha * (B - alpha * mass) / (w + self.K_min), 2 * self.SHARE_EDGE, 1 - 2 * self.SHARE_EDGE)
        u = (phi - self.SHARE_EDGE) / (1 - 2 * self.SHARE_EDGE)
        return {"log_w": np.log(w), "share": np.tile(np.log(u) - np.log1p(-u), (self.knots, 1)),
                "rate": np.zeros((self.knots, 6))}

    def gains(self, params: dict, F_d) -> GainSchedule:
        basis = smooth_basis(self.periods, self.knots)
        dtype = jnp.result_type(params["log_w"])
        alpha, mass = jnp.asarray(self.alpha, dtype), jnp.asarray(self.mass, dtype)
        phi = self.SHARE_EDGE + (1 - 2 * self.SHARE_EDGE) * jax.nn.sigmoid(basis @ params["share"])
        # The fastest rise of log w each period allows (with the larger share of its two ends).
        ceiling = jnp.log1p(0.99 * 2 * alpha * self.dt * (1 - jnp.maximum(phi[1:], phi[:-1]))) / self.dt
        # rate 0 holds w; towards -inf it approaches the ceiling; towards +inf w falls at any speed.
        rate = ceiling * (1 - jax.nn.softplus((basis @ params["rate"])[:-1]) / np.log(2.0))
        # log w[i+1] = min(log w[i] + rate[i] dt, log K_max), in closed form (a running maximum).
        rise = jnp.concatenate([jnp.zeros((1, 6), dtype), jnp.cumsum(rate * self.dt, axis=0)])
        cap = np.log(self.K_max)
        log_w = rise + jnp.minimum(jnp.minimum(params["log_w"], cap), cap - jax.lax.cummax(rise, axis=0))
        w = self.K_min + jnp.exp(log_w)
        return GainSchedule(K=(1 - phi) * w, B=alpha * mass + phi * w / alpha, F_d=F_d)


def task_mass(arm, q) -> np.ndarray:
    """Diagonal ``(6,)`` of the task-space inertia ``(J M^-1 J^T)^-1`` at ``q`` (C MuJoCo, float64).

    Example:
      >>> arm = jaximp.load_arm("puma560")
      >>> task_mass(arm, arm.home).shape
      (6,)
    """
    import mujoco

    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    J = np.zeros((6, m.nv))
    mujoco.mj_jacSite(m, d, J[:3], J[3:], arm.ee_site_id)
    return np.diag(np.linalg.inv(J @ np.linalg.solve(M, J.T) + 1e-9 * np.eye(6))).copy()
