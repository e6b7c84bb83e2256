"""Task-space references: sampled desired pose, twist and its derivative at a fixed step.

A :class:`Reference` holds ``T`` samples: ``time (T,)``, ``position (T, 3)``, ``rotation
(T, 3, 3)``, ``velocity (T, 6)`` (linear, angular; base axes) and ``acceleration (T, 6)``, all
consistent (the velocity is the derivative of the pose). Generators build it in NumPy float64
(references are inputs, not traced); orientations move on SO(3), never per Euler angle.

Poses are given as ``[x, y, z, roll, pitch, yaw]`` (as in the original MATLAB package) or as a
``(position (3,), rotation (3, 3))`` pair.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from jaximp.errors import JaximpError


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Reference:
    """Desired end-effector motion, ``T`` samples at step ``dt``.

    Attributes:
      time: ``(T,)`` s. position: ``(T, 3)`` m. rotation: ``(T, 3, 3)``.
      velocity: ``(T, 6)`` twist ``[v; w]`` (m/s, rad/s). acceleration: ``(T, 6)``.
    """

    time: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.time[1] - self.time[0]) if len(self.time) > 1 else 0.0

    @property
    def pose(self) -> np.ndarray:
        """``(T, 6)`` ``[x, y, z, roll, pitch, yaw]``."""
        rpy = Rotation.from_matrix(np.asarray(self.rotation)).as_euler("xyz")
        return np.concatenate([np.asarray(self.position), rpy], axis=-1)

    def __len__(self) -> int:
        return len(self.time)


def _pose(pose) -> tuple[np.ndarray, np.ndarray]:
    """Accepts ``[x, y, z, roll, pitch, yaw]`` or ``(position, rotation)``."""
    if isinstance(pose, tuple) and len(pose) == 2:
        p, R = (np.asarray(a, dtype=float) for a in pose)
        if p.shape != (3,) or R.shape != (3, 3):
            raise JaximpError(f"a pose (position, rotation) needs shapes (3,) and (3, 3), got {p.shape} and {R.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise JaximpError("the rotation of a pose must be a proper rotation matrix (R R^T = I, det R = 1)")
        return p, R
    v = np.asarray(pose, dtype=float)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise JaximpError(
            f"a pose is [x, y, z, roll, pitch, yaw] (6 finite numbers) or (position, rotation); got {pose!r}"
        )
    return v[:3], Rotation.from_euler("xyz", v[3:]).as_matrix()


def _times(duration: float, dt: float) -> np.ndarray:
    if not (np.isfinite(duration) and duration > 0):
        raise JaximpError(f"duration must be positive and finite, got {duration!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise JaximpError(f"dt must be positive and finite, got {dt!r}")
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
        raise JaximpError(f"dt={dt} does not divide duration={duration} (ratio {steps:.6g}); pick a dt that does")
    return np.arange(int(round(steps)) + 1) * dt


def quintic_scaling(tau: np.ndarray):
    """Quintic time scaling ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` on ``[0, 1]`` and its first two
    derivatives with respect to tau; zero velocity and acceleration at both ends."""
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


def _segment(p0, R0, p1, R1, time: np.ndarray, duration: float):
    """Straight line from ``(p0, R0)`` to ``(p1, R1)`` with quintic timing; the orientation turns
    about the fixed axis of ``log(R1 R0^T)`` (slerp)."""
    s, ds, dds = quintic_scaling(np.clip(time / duration, 0.0, 1.0))
    ds, dds = ds / duration, dds / duration**2
    dp = p1 - p0
    w = Rotation.from_matrix(R1 @ R0.T).as_rotvec()
    position = p0 + s[:, None] * dp
    rotation = Rotation.from_rotvec(s[:, None] * w).as_matrix() @ R0
    velocity = np.concatenate([ds[:, None] * dp, ds[:, None] * w], axis=1)
    acceleration = np.concatenate([dds[:, None] * dp, dds[:, None] * w], axis=1)
    return position, rotation, velocity, acceleration


def quintic(pose_start, pose_end, duration: float, dt: float = 1e-3) -> Reference:
    """Point-to-point move with zero velocity and acceleration at both ends (the original's
    ``xc_produce``): a straight line with quintic timing, orientation slerped on SO(3).

    Args:
      pose_start, pose_end: ``[x, y, z, roll, pitch, yaw]`` or ``(position (3,), rotation (3, 3))``.
      duration: s. dt: sample step, s; must divide the duration.

    Returns:
      a :class:`Reference` with ``T = duration / dt + 1`` samples.

    Example:
      >>> ref = quintic([0.5, -0.15, 0.6, 0, 1.57, 0], [0.7, -0.15, 0.6, 0, 1.57, 0.785], 5.0, 1e-3)
    """
    (p0, R0), (p1, R1) = _pose(pose_start), _pose(pose_end)
    time = _times(duration, dt)
    return Reference(time, *_segment(p0, R0, p1, R1, time, duration))


line = quintic  # a straight-line segment is the quintic point-to-point move


def hold(pose, duration: float, dt: float = 1e-3) -> Reference:
    """Constant pose for ``duration`` seconds.

    Example:
      >>> ref = hold([0.5, 0.0, 0.5, 0.0, np.pi / 2, 0.0], 1.0, 1e-3)
      >>> len(ref), float(np.abs(ref.velocity).max())
      (1001, 0.0)
    """
    p, R = _pose(pose)
    time = _times(duration, dt)
    T = len(time)
    return Reference(time, np.tile(p, (T, 1)), np.tile(R, (T, 1, 1)), np.zeros((T, 6)), np.zeros((T, 6)))


def arc(pose_start, center, axis, angle: float, duration: float, dt: float = 1e-3) -> Reference:
    """Circular arc: the start position turns by ``angle`` (rad) about the line through ``center``
    along ``axis``, with quintic timing; the orientation is held.

    Example:
      >>> ref = arc([0.6, 0.0, 0.5, 0, 0, 0], center=[0.5, 0.0, 0.5], axis=[0, 0, 1], angle=np.pi / 2, duration=2.0)
      >>> np.round(ref.position[-1], 6)
      array([0.5, 0.1, 0.5])
    """
    p0, R0 = _pose(pose_start)
    c = np.asarray(center, dtype=float)
    n = np.asarray(axis, dtype=float)
    if c.shape != (3,) or n.shape != (3,) or not np.linalg.norm(n) > 0:
        raise JaximpError(f"arc needs a (3,) center and a non-zero (3,) axis, got {center!r} and {axis!r}")
    n = n / np.linalg.norm(n)
    time = _times(duration, dt)
    s, ds, dds = quintic_scaling(time / duration)
    phi, dphi, ddphi = angle * s, angle * ds / duration, angle * dds / duration**2
    r = Rotation.from_rotvec(phi[:, None] * n).apply(p0 - c)
    position = c + r
    w_r = np.cross(n, r)
    v = dphi[:, None] * w_r
    a = ddphi[:, None] * w_r + (dphi**2)[:, None] * np.cross(n, w_r)
    T = len(time)
    zeros = np.zeros((T, 3))
    return Reference(
        time, position, np.tile(R0, (T, 1, 1)), np.concatenate([v, zeros], 1), np.concatenate([a, zeros], 1)
    )


def waypoints(poses: Sequence, times: Sequence[float], dt: float = 1e-3) -> Reference:
    """Path through several poses at the given times without stopping in between.

    Position follows a clamped cubic spline (continuous velocity and acceleration, at rest at both
    ends); the orientation turns segment by segment with quintic timing (continuous angular
    velocity, zero at each waypoint).

    Args:
      poses: ``N >= 2`` poses. times: ``(N,)`` increasing, starting at 0 (s).

    Example:
      >>> poses = [[0.5, -0.1, 0.5, 0, 0, 0], [0.6, 0.0, 0.55, 0, 0, 0.3], [0.5, 0.1, 0.5, 0, 0, 0]]
      >>> ref = waypoints(poses, times=[0.0, 1.0, 2.0])
      >>> len(ref)
      2001
    """
    pts = [_pose(p) for p in poses]
    t_way = np.asarray(times, dtype=float)
    if len(pts) < 2 or t_way.shape != (len(pts),):
        raise JaximpError(f"waypoints needs N >= 2 poses and N times, got {len(pts)} poses and {t_way.shape} times")
    if t_way[0] != 0 or np.any(np.diff(t_way) <= 0):
        raise JaximpError(f"waypoint times must start at 0 and increase, got {t_way.tolist()}")
    time = _times(t_way[-1], dt)
    spline = CubicSpline(t_way, np.stack([p for p, _ in pts]), bc_type="clamped")
    position, v, a = spline(time), spline(time, 1), spline(time, 2)
    rotation = np.empty((len(time), 3, 3))
    w = np.empty((len(time), 3))
    dw = np.empty((len(time), 3))
    seg = np.clip(np.searchsorted(t_way, time, side="right") - 1, 0, len(pts) - 2)
    for k in range(len(pts) - 1):
        idx = seg == k
        _, rot, vel, acc = _segment(pts[k][0], pts[k][1], pts[k + 1][0], pts[k + 1][1], time[idx] - t_way[k], t_way[k + 1] - t_way[k])
        rotation[idx], w[idx], dw[idx] = rot, vel[:, 3:], acc[:, 3:]
    return Reference(time, position, rotation, np.concatenate([v, w], 1), np.concatenate([a, dw], 1))


def from_arrays(time, position, rotation, velocity=None, acceleration=None) -> Reference:
    """Wrap user arrays as a reference.

    Args:
      time: ``(T,)`` uniformly spaced, s. position: ``(T, 3)``. rotation: ``(T, 3, 3)`` matrices or
      ``(T, 3)`` roll-pitch-yaw. velocity, acceleration: ``(T, 6)``; when omitted they are
      differentiated numerically (central differences on SO(3) for the angular part).

    Example:
      >>> t = np.arange(501) * 1e-3
      >>> circle = np.stack([0.5 + 0.05 * np.cos(4 * t), 0.05 * np.sin(4 * t), np.full_like(t, 0.5)], 1)
      >>> ref = from_arrays(t, circle, np.zeros((501, 3)))   # rpy = 0 throughout
      >>> ref.velocity.shape
      (501, 6)
    """
    time = np.asarray(time, dtype=float)
    T = time.shape[0] if time.ndim == 1 else -1
    if time.ndim != 1 or T < 2:
        raise JaximpError(f"time must be a (T,) array with T >= 2, got shape {time.shape}")
    if not np.allclose(np.diff(time), time[1] - time[0], rtol=1e-6) or time[1] <= time[0]:
        raise JaximpError("time must be increasing and uniformly spaced (jaximp simulates at a fixed step)")
    position = _shaped(position, (T, 3), "position")
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape == (T, 3):
        rotation = Rotation.from_euler("xyz", rotation).as_matrix()
    rotation = _shaped(rotation, (T, 3, 3), "rotation")
    dt = time[1] - time[0]
    if velocity is None:
        w = Rotation.from_matrix(rotation[1:] @ np.swapaxes(rotation[:-1], 1, 2)).as_rotvec() / dt
        w = np.concatenate([w[:1], 0.5 * (w[1:] + w[:-1]), w[-1:]])
        velocity = np.concatenate([np.gradient(position, dt, axis=0), w], 1)
    velocity = _shaped(velocity, (T, 6), "velocity")
    if acceleration is None:
        acceleration = np.gradient(velocity, dt, axis=0)
    acceleration = _shaped(acceleration, (T, 6), "acceleration")
    return Reference(time, position, rotation, velocity, acceleration)


def _shaped(array, shape, name) -> np.ndarray:
    array = np.asarray(array, dtype=float)
    if array.shape != shape:
        raise JaximpError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise JaximpError(f"{name} contains NaN or inf")
    return array


def concatenate(*references: Reference) -> Reference:
    """Join references end to end (each must start where the previous ends, at the same dt);
    the first sample of each later piece is dropped as it repeats the previous last one.

    Example:
      >>> a = quintic([0.5, 0, 0.5, 0, 0, 0], [0.6, 0, 0.5, 0, 0, 0], 1.0)
      >>> both = concatenate(a, hold((a.position[-1], a.rotation[-1]), 0.5))
      >>> len(both)
      1501
    """
    first = references[0]
    dt = first.dt
    parts = [first]
    for ref in references[1:]:
        if abs(ref.dt - dt) > 1e-12:
            raise JaximpError(f"cannot join references with different dt ({dt} and {ref.dt})")
        if not np.allclose(ref.position[0], parts[-1].position[-1], atol=1e-9):
            raise JaximpError("each reference must start at the position where the previous one ends")
        parts.append(ref)
    fields = {}
    for f in ("position", "rotation", "velocity", "acceleration"):
        fields[f] = np.concatenate([getattr(first, f)] + [getattr(r, f)[1:] for r in parts[1:]])
    T = len(fields["position"])
    return Reference(time=np.arange(T) * dt, **fields)
