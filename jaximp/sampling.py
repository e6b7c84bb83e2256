"""Batches of gain settings for sweeps: grids, log-spaced ranges, Latin hypercube and random
samples, over K and B or over stiffness and damping ratio. Each returns a batched
:class:`jaximp.Gains` with leading axis ``B``, as ``(B, 6, 6)`` diagonal matrices: a ``(B, 6)``
array with ``B = 6`` would read as one full 6x6 matrix.
"""

from __future__ import annotations

import itertools

import numpy as np

from jaximp.control import Gains
from jaximp.errors import JaximpError


def _batched(K, B, F_d) -> Gains:
    """Gains from ``(B, 6)`` diagonals, stored as ``(B, 6, 6)`` matrices (unambiguous batch)."""
    eye = np.eye(6)
    return Gains(K=np.asarray(K)[:, :, None] * eye, B=np.asarray(B)[:, :, None] * eye, F_d=F_d)


def _as6(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape == ():
        v = np.full(6, float(v))
    if v.shape != (6,):
        raise JaximpError(f"each {name} setting must be a number or 6 numbers, got shape {v.shape}")
    return v


def grid(K_values, B_values, F_d=None) -> Gains:
    """Every combination of the given K and B settings (K outer, B inner).

    Args:
      K_values, B_values: sequences of settings, each a number (all six axes) or a 6-vector.

    Example:
      >>> base_K, base_B = np.array([100.0] * 3 + [10.0] * 3), np.array([10.0] * 3 + [1.0] * 3)
      >>> g = grid([base_K * s for s in np.logspace(-1, 1, 8)], [base_B, 2 * base_B])
      >>> g.batch_shape
      (16,)
    """
    Ks = [_as6(k, "K") for k in K_values]
    Bs = [_as6(b, "B") for b in B_values]
    if not Ks or not Bs:
        raise JaximpError("grid needs at least one K and one B setting")
    pairs = list(itertools.product(Ks, Bs))
    return _batched(np.stack([k for k, _ in pairs]), np.stack([b for _, b in pairs]), F_d)


def scaled_grid(K_base, B_base, K_factors, B_factors, F_d=None) -> Gains:
    """Grid of ``K_base * k`` for k in ``K_factors`` times ``B_base * b`` for b in ``B_factors``
    (a 2-D K x B grid over the base diagonals). Shape ``(len(K_factors) * len(B_factors), 6)``.

    Example:
      >>> g = scaled_grid([100] * 3 + [10] * 3, [10] * 3 + [1] * 3, np.logspace(-1, 1, 4), [0.5, 1, 2])
      >>> g.batch_shape, np.asarray(g.K).shape
      ((12,), (12, 6, 6))
    """
    K_base, B_base = _as6(K_base, "K_base"), _as6(B_base, "B_base")
    return grid([K_base * k for k in K_factors], [B_base * b for b in B_factors], F_d=F_d)


def damping_ratio_grid(K_base, K_factors, zetas, mass, F_d=None) -> Gains:
    """Stiffness times damping ratio: ``B = 2 zeta sqrt(K m)`` per axis, the original's rule.

    Args:
      mass: ``(6,)`` apparent task-space mass/inertia per axis (kg, kg m^2), e.g. the diagonal of
        the task-space inertia at the start pose.

    Example:
      >>> g = damping_ratio_grid([100] * 3 + [10] * 3, [1, 10], [0.7, 1.0], mass=[5, 5, 5, 0.1, 0.1, 0.1])
      >>> round(float(np.asarray(g.B)[1, 0, 0]), 4)   # 2 * 1.0 * sqrt(100 * 5)
      44.7214
    """
    m = _as6(mass, "mass")
    if np.any(m <= 0):
        raise JaximpError(f"mass must be positive, got {m.tolist()}")
    K_base = _as6(K_base, "K_base")
    Ks, Bs = [], []
    for k in K_factors:
        for z in zetas:
            K = K_base * k
            Ks.append(K)
            Bs.append(2.0 * z * np.sqrt(K * m))
    return _batched(np.stack(Ks), np.stack(Bs), F_d)


def _range(value, name: str) -> np.ndarray:
    """``(low, high)`` for all axes, or ``(6, 2)`` per axis -> ``(6, 2)``."""
    r = np.asarray(value, dtype=float)
    r = np.tile(r, (6, 1)) if r.shape == (2,) else r
    if r.shape != (6, 2) or not (np.all(r > 0) and np.all(r[:, 1] >= r[:, 0])):
        raise JaximpError(f"{name} must be a positive (low, high) pair, or 6 of them, with high >= low; got {value!r}")
    return r


def _log_scale(u, ranges):
    lo, hi = np.log(ranges[:, 0]), np.log(ranges[:, 1])
    return np.exp(lo + u * (hi - lo))


def random(n: int, K_range, B_range, *, seed: int = 0, F_d=None) -> Gains:
    """``n`` settings drawn log-uniformly in ``K_range`` and ``B_range`` (``(low, high)`` for all
    axes, or ``(6, 2)`` per axis).

    Example:
      >>> g = random(256, K_range=(10, 1e4), B_range=(1, 1e3), seed=1)
      >>> g.batch_shape
      (256,)
    """
    K_range, B_range = _range(K_range, "K_range"), _range(B_range, "B_range")
    rng = np.random.default_rng(seed)
    return _batched(_log_scale(rng.uniform(size=(n, 6)), K_range), _log_scale(rng.uniform(size=(n, 6)), B_range), F_d)


def latin_hypercube(n: int, K_range, B_range, *, seed: int = 0, F_d=None) -> Gains:
    """``n`` settings from a Latin hypercube over the 12 log-gains: each axis's range is cut into
    ``n`` strata and each stratum is used exactly once.

    Example:
      >>> g = latin_hypercube(64, K_range=(10, 1e4), B_range=(1, 1e3))
      >>> g.batch_shape
      (64,)
    """
    K_range, B_range = _range(K_range, "K_range"), _range(B_range, "B_range")
    rng = np.random.default_rng(seed)
    u = (np.stack([rng.permutation(n) for _ in range(12)], axis=1) + rng.uniform(size=(n, 12))) / n
    return _batched(_log_scale(u[:, :6], K_range), _log_scale(u[:, 6:], B_range), F_d)
