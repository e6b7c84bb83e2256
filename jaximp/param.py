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

from jaximp.control import Gains
from jaximp.errors import JaximpError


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
    """Full SPD K and B: ``L L^T + min I`` with L lower triangular, positive (exp) diagonal.

    Example:
      >>> chol = Cholesky()
      >>> gains = chol.gains(chol.init(Gains(K=[100] * 6, B=[10] * 6)), F_d=np.zeros(6))
      >>> np.asarray(gains.K).shape
      (6, 6)
    """

    K_min: float = 1.0
    B_min: float = 0.01

    def __post_init__(self):
        if not (self.K_min > 0 and self.B_min > 0):
            raise JaximpError(f"K_min and B_min must be positive, got {self.K_min!r}, {self.B_min!r}")

    @staticmethod
    def _factor(M, minimum):
        M = np.asarray(M, dtype=float)
        M = np.diag(M) if M.ndim == 1 else M
        L = np.linalg.cholesky(M - minimum * np.eye(6) + 1e-12 * np.eye(6))
        return {"log_diag": np.log(np.diag(L)), "lower": L[np.tril_indices(6, -1)]}

    @staticmethod
    def _matrix(p, minimum):
        lower = jnp.asarray(p["lower"])
        L = jnp.zeros((6, 6), lower.dtype).at[np.tril_indices(6, -1)].set(lower)
        L = L + jnp.diag(jnp.exp(p["log_diag"]))
        return L @ L.T + minimum * jnp.eye(6, dtype=L.dtype)

    def init(self, gains: Gains) -> dict:
        K, B = (np.asarray(m) for m in gains.matrices())
        if np.linalg.eigvalsh(K).min() <= self.K_min or np.linalg.eigvalsh(B).min() <= self.B_min:
            raise JaximpError("initial K and B must exceed K_min and B_min (all eigenvalues)")
        return {"K": self._factor(K, self.K_min), "B": self._factor(B, self.B_min)}

    def gains(self, params: dict, F_d) -> Gains:
        return Gains(K=self._matrix(params["K"], self.K_min), B=self._matrix(params["B"], self.B_min), F_d=F_d)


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
