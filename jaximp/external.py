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


def step(time, wrench, t0: float) -> np.ndarray:
    """``wrench`` from ``t0`` on, zero before. ``time (T,)`` -> ``(T, 6)``."""
    time = np.asarray(time, dtype=float)
    return (time >= t0)[:, None] * _wrench(wrench)


def ramp(time, wrench, t0: float, t1: float) -> np.ndarray:
    """Zero until ``t0``, rising linearly to ``wrench`` at ``t1``, then held."""
    if not t1 > t0:
        raise JaximpError(f"ramp needs t1 > t0, got t0={t0}, t1={t1}")
    time = np.asarray(time, dtype=float)
    return np.clip((time - t0) / (t1 - t0), 0.0, 1.0)[:, None] * _wrench(wrench)


def pulse(time, wrench, t0: float, width: float) -> np.ndarray:
    """``wrench`` during ``[t0, t0 + width)``, zero elsewhere."""
    if not width > 0:
        raise JaximpError(f"pulse width must be positive, got {width}")
    time = np.asarray(time, dtype=float)
    return ((time >= t0) & (time < t0 + width))[:, None] * _wrench(wrench)


PROFILES = {"step": step, "ramp": ramp, "pulse": pulse}
