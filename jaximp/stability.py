"""Stability of the sampled control loop, linearised at one configuration.

The law runs once per control period ``dt`` and its torque is held over the period, so the closed
loop is a discrete-time system: a damping that is benign in continuous time makes it unstable once
``dt`` times the fastest rate of ``M^-1 J^T B J`` passes about 2. A wrist with no rotor inertia
(Menagerie's arms leave it out) is where that happens first: 3e-4 kg m^2 against a rotational
damping of 3 N m s/rad needs a period below 0.2 ms. Linearised at ``q`` with the law's model
compensation exact, the "jt" and "full" laws both give the joint-space loop
``M dv/dt = -J^T K J dq - J^T B J v`` (the "full" law's task inertia only shapes the feedforward),
plus the model's own joint damping. It is stepped here as the engines step it: semi-implicit
Euler with the joint damping implicit, ``substeps`` physics steps per period under the held
torque, the torque ``delay`` periods late. Filters, quantisation and motor lag (the realistic
plant) only take stability margin away, so a loop this calls unstable is unstable with them too.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from jaximp.arm import Arm

# Above this the one-period map's radius counts as growth; redundant arms' null-space motion and a
# free joint's drift have eigenvalues of exactly 1, which the eigensolver returns within ~1e-8.
_MARGINAL = 1e-6


@dataclasses.dataclass(frozen=True)
class SampledLoop:
    """Attributes:
      radius: spectral radius of one control period's map (at most 1: stable at this configuration).
      joint: the joint moving most in the least stable mode at the given period.
      max_dt: the longest control period (s) at which it is stable, with the same gains.
    """

    radius: float
    joint: str
    max_dt: float

    @property
    def stable(self) -> bool:
        return self.radius <= 1 + _MARGINAL


def sampled_loop(arm: Arm, K, B, q, dt: float, *, substeps: int = 1, delay: int = 0) -> SampledLoop:
    """The linearised loop of the impedance law with gains ``K``, ``B`` (``(6,)`` diagonals or
    ``(6, 6)``) at joint angles ``q (nv,)``, sampled every ``dt`` s (see the module docstring).

    Example:
      >>> arm = jaximp.load_arm("planar2")
      >>> sampled_loop(arm, [100.0] * 6, [10.0] * 6, [0.3, 0.6], 1e-3).stable
      True
    """
    m, data = arm.mj_model, mujoco.MjData(arm.mj_model)
    data.qpos[:] = np.asarray(q, float)
    mujoco.mj_forward(m, data)
    M, J = np.zeros((arm.nv, arm.nv)), np.zeros((6, arm.nv))
    mujoco.mj_fullM(m, data, M)
    mujoco.mj_jacSite(m, data, J[:3], J[3:], arm.ee_site_id)
    Kq, D = (J.T @ _matrix(g) @ J for g in (K, B))
    Dj = np.diag(m.dof_damping)

    def stable_at(period):
        return SampledLoop(*_radius(_period_map(M, Dj, Kq, D, period, substeps, delay), arm), max_dt=period).stable

    periods = np.geomspace(1e-7, 1.0, 141)
    first_unstable = next((i for i, p in enumerate(periods) if not stable_at(p)), None)
    if first_unstable is None:
        max_dt = float(periods[-1])
    elif first_unstable == 0:
        max_dt = 0.0
    else:
        lo, hi = periods[first_unstable - 1], periods[first_unstable]
        for _ in range(40):
            mid = np.sqrt(lo * hi)
            lo, hi = (mid, hi) if stable_at(mid) else (lo, mid)
        max_dt = float(lo)
    radius, joint = _radius(_period_map(M, Dj, Kq, D, dt, substeps, delay), arm)
    return SampledLoop(radius=radius, joint=joint, max_dt=max_dt)


def _period_map(M, Dj, Kq, D, dt, substeps, delay):
    """One control period's linear map of the stacked state ``[dq_k, v_k, ..., dq_{k-delay}, v_{k-delay}]``."""
    n, h = len(M), dt / substeps
    inv = np.linalg.inv(M + h * Dj)
    A, G = inv @ M, h * inv  # one substep: v' = A v + G tau, dq' = dq + h v'
    S = np.block([[np.eye(n), h * A], [np.zeros((n, n)), A]])
    Gs = np.vstack([h * G, G])
    Phi, Gamma = np.eye(2 * n), np.zeros((2 * n, n))
    for _ in range(substeps):
        Phi, Gamma = S @ Phi, S @ Gamma + Gs
    F = np.hstack([Kq, D])  # tau = -F z, from the state `delay` periods back
    size = 2 * n * (delay + 1)
    big = np.zeros((size, size))
    big[:2 * n, :2 * n] = Phi
    big[:2 * n, -2 * n:] -= Gamma @ F
    big[2 * n:, :-2 * n] = np.eye(size - 2 * n)
    return big


def _matrix(gain) -> np.ndarray:
    g = np.asarray(gain, float)
    return g if g.shape == (6, 6) else np.diag(g)


def _radius(matrix, arm: Arm) -> tuple[float, str]:
    """The spectral radius and the joint moving most in its mode."""
    values, vectors = np.linalg.eig(matrix)
    k = int(np.argmax(np.abs(values)))
    return float(np.abs(values[k])), arm.joint_names[int(np.argmax(np.abs(vectors[:arm.nv, k])))]
