"""External wrench profiles ``F_ext(t)`` applied at the end effector, as ``(T, 6)`` arrays.

A wrench is ``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N m) in base axes, acting on the end effector at the
ee site.
"""

from __future__ import annotations

import numpy as np

from jaximp.errors import JaximpError


def _wrench(wrench) -> np.ndarray:
    w = np.asarray(wrench, dtype=float)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise JaximpError(f"a wrench is 6 finite numbers [Fx, Fy, Fz, Mx, My, Mz], got {wrench!r}")
    return w


# Sample times are sums of float steps (0.1 + 0.05 != 0.15); compare switching times with this slack.
_TIME_TOL = 1e-9


def _during(time, wrench, start, end=np.inf) -> np.ndarray:
    time = np.asarray(time, dtype=float)
    on = (time >= start - _TIME_TOL) & (time < end - _TIME_TOL)
    return np.where(on[:, None], _wrench(wrench), 0.0)


def step(time, wrench, t0: float) -> np.ndarray:
    """``wrench`` from ``t0`` on, zero before. ``time (T,)`` -> ``(T, 6)``.

    Example:
      >>> time = np.arange(1001) * 1e-3
      >>> f = step(time, [0, 0, -20, 0, 0, 0], t0=0.5)   # 20 N down from t = 0.5 s
      >>> f.shape, float(f[499, 2]), float(f[500, 2])
      ((1001, 6), 0.0, -20.0)
    """
    return _during(time, wrench, t0)


def ramp(time, wrench, t0: float, t1: float) -> np.ndarray:
    """Zero until ``t0``, rising linearly to ``wrench`` at ``t1``, then held.

    Example:
      >>> f = ramp(np.arange(1001) * 1e-3, [10, 0, 0, 0, 0, 0], t0=0.2, t1=0.4)
      >>> round(float(f[300, 0]), 6)
      5.0
    """
    if not t1 > t0:
        raise JaximpError(f"ramp needs t1 > t0, got t0={t0}, t1={t1}")
    time = np.asarray(time, dtype=float)
    return np.clip((time - t0) / (t1 - t0), 0.0, 1.0)[:, None] * _wrench(wrench)


def pulse(time, wrench, t0: float, width: float) -> np.ndarray:
    """``wrench`` during ``[t0, t0 + width)``, zero elsewhere.

    Example:
      >>> f = pulse(np.arange(1001) * 1e-3, [0, 5, 0, 0, 0, 0], t0=0.1, width=0.05)
      >>> int((f[:, 1] > 0).sum())
      50
    """
    if not width > 0:
        raise JaximpError(f"pulse width must be positive, got {width}")
    return _during(time, wrench, t0, t0 + width)


PROFILES = {"step": step, "ramp": ramp, "pulse": pulse}
