"""Inverse kinematics: damped least squares projected onto the joint limits, with restarts, then
bounded least squares (trust-region reflective) where that fails.

DLS clipped at the limits stalls where the solution lies against a limit (the MATLAB package's
start pose on the PUMA 560 needs q3 within 0.1 rad of one): the bounded solver moves along the
limit instead."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import compile as _compile
from jaximp import kinematics, rotation
from jaximp.arm import Arm
from jaximp.errors import UnreachablePoseError


def ik_iterations(arm: Arm, p_d, R_d, q0, *, iterations: int = 300, damping: float = 1e-2, max_step: float = 0.3):
    """Pure DLS iterations from ``q0 (nv,)`` towards pose ``(p_d (3,), R_d (3, 3))``.

    Each iteration takes ``dq = J^T (J J^T + damping^2 I)^-1 e``, limits its norm to ``max_step``
    and clips ``q`` to the joint limits. Returns ``(q (nv,), error (6,))``.
    """
    lo, hi = _finite_range(arm)
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)

    def body(_, q):
        d = kinematics.position_data(arm, q)
        p, R = kinematics.pose_from_data(arm, d)
        e = kinematics.pose_error(p_d, R_d, p, R)
        J = kinematics.jacobian_from_data(arm, d)
        A = J @ J.T + damping**2 * jnp.eye(6, dtype=J.dtype)
        dq = J.T @ jnp.linalg.solve(A, e)
        norm = jnp.linalg.norm(dq)
        dq = dq * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-12))
        return jnp.clip(q + dq, lo, hi)

    q = jax.lax.fori_loop(0, iterations, body, jnp.asarray(q0))
    p, R = kinematics.ee_pose(arm, q)
    return q, kinematics.pose_error(p_d, R_d, p, R)


def _finite_range(arm: Arm):
    lo = np.where(np.isfinite(arm.joint_range[:, 0]), arm.joint_range[:, 0], -np.pi)
    hi = np.where(np.isfinite(arm.joint_range[:, 1]), arm.joint_range[:, 1], np.pi)
    return lo, hi


@functools.lru_cache(maxsize=32)
def _batched_ik(arm: Arm, x64: bool, starts: int):
    """DLS from ``starts`` starts at once, compiled ahead of time: an executable takes numbers and
    gives numbers, also when called inside a user's jax.jit/grad (simulate without q0), where a
    jitted function would be traced into the caller's program instead."""
    dtype = jnp.float64 if x64 else jnp.float32
    fn = _compile.jit(jax.vmap(functools.partial(ik_iterations, arm), in_axes=(None, None, 0)))
    shapes = [jax.ShapeDtypeStruct(shape, dtype) for shape in ((3,), (3, 3), (starts, arm.nv))]
    return fn.lower(*shapes).compile()


def solve_ik(arm: Arm, position, rotation_matrix=None, *, q_init=None, restarts: int = 16, seed: int = 0, tol=None):
    """Joint configuration ``(nv,)`` (NumPy) reaching an end-effector pose, within the joint limits.

    Args:
      arm: the arm.
      position: ``(3,)`` target position (m), or a ``(6,)`` pose ``[x, y, z, roll, pitch, yaw]``.
      rotation_matrix: ``(3, 3)`` target rotation (omit when ``position`` is a 6-vector).
      q_init: starting guess (default ``arm.home``); of the solutions found, the closest to it wins.
      restarts: extra random starts inside the joint limits, solved at once with ``vmap``.
      tol: largest accepted position (m) and orientation (rad) error; default 1e-9 in float64,
        2e-5 in float32.

    Raises:
      UnreachablePoseError: no start converged (the pose is outside the workspace or the limits).

    Example:
      >>> arm = jaximp.load_arm("puma560")
      >>> q0 = solve_ik(arm, [0.45, -0.15, 0.5, -np.pi / 2, 0.0, -np.pi / 2])
      >>> q0.shape
      (6,)
      >>> solve_ik(arm, [3.0, 0.0, 0.5, 0.0, 0.0, 0.0])   # 3 m away: out of reach
      Traceback (most recent call last):
      ...
      jaximp.errors.UnreachablePoseError: ...
    """
    p_d, R_d = _target(position, rotation_matrix)
    x64 = bool(jax.config.jax_enable_x64)
    if tol is None:
        tol = 1e-9 if x64 else 2e-5
    check_reach(arm, p_d, tol)
    q_init = np.asarray(arm.home if q_init is None else q_init, dtype=float)
    if q_init.shape != (arm.nv,):
        raise ValueError(f"q_init must have shape ({arm.nv},), got {q_init.shape}")
    lo, hi = _finite_range(arm)
    rng = np.random.default_rng(seed)
    starts = np.vstack([np.clip(q_init, lo, hi), rng.uniform(lo, hi, size=(restarts, arm.nv))])
    q, err, ok = _search(arm, p_d, R_d, starts, lo, hi, tol, x64)
    if not ok.any():
        # Before calling a pose unreachable, a wider search: four times as many random starts.
        more = rng.uniform(lo, hi, size=(4 * max(restarts, 16), arm.nv))
        q2, err2, ok2 = _search(arm, p_d, R_d, more, lo, hi, tol, x64)
        starts, q, err, ok = np.vstack([starts, more]), np.vstack([q, q2]), np.vstack([err, err2]), np.concatenate([ok, ok2])
    if not ok.any():
        worst = np.maximum(np.abs(err[:, :3]).max(axis=1), np.abs(err[:, 3:]).max(axis=1))
        best = int(np.argmin(worst))
        raise UnreachablePoseError(
            f"pose (position {np.round(p_d, 4).tolist()} m, rpy "
            f"{np.round(np.asarray(rotation.matrix_to_rpy(R_d)), 4).tolist()} rad) is not reachable by "
            f"{arm.name} within its joint limits: the best of {len(starts)} starts is off by "
            f"{np.linalg.norm(err[best, :3]):.3g} m and {np.linalg.norm(err[best, 3:]):.3g} rad{_binding(arm, q[best], lo, hi)}"
        )
    candidates = np.flatnonzero(ok)
    return q[candidates[np.argmin(np.linalg.norm(q[candidates] - q_init, axis=1))]]


def reach(arm: Arm) -> tuple[np.ndarray, float]:
    """``(center (3,), radius)``: a ball the end-effector site cannot leave, whatever the joints.

    The center is the first joint's anchor, which the fixed base holds still. A hinge keeps every
    point's distance to its own anchor, so the distances from one joint's anchor to the next, and
    from the last to the site, add up to a bound; a slide adds its travel (an unlimited slide makes
    the radius infinite)."""
    import mujoco

    model, data = arm.mj_model, mujoco.MjData(arm.mj_model)
    mujoco.mj_kinematics(model, data)
    joints = [int(model.dof_jntid[i]) for i in range(arm.nv)]
    points = [data.xanchor[j] for j in joints] + [data.site_xpos[arm.ee_site_id]]
    radius = float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))
    for i, j in enumerate(joints):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
            radius += float(np.ptp(arm.joint_range[i]))
    return data.xanchor[joints[0]].copy(), radius


def check_reach(arm: Arm, position, tol: float = 0.0):
    """Raise :class:`UnreachablePoseError` if ``position (3,)`` lies outside :func:`reach`'s ball
    (by more than ``tol`` m): farther than the chain can stretch, which needs no search to tell."""
    center, radius = reach(arm)
    p = np.asarray(position, dtype=float)[:3]
    distance = float(np.linalg.norm(p - center))
    if distance > radius + tol:
        raise UnreachablePoseError(
            f"position {np.round(p, 4).tolist()} m is not reachable by {arm.name}: it lies "
            f"{distance:.3g} m from the first joint's anchor, and the arm reaches at most {radius:.3g} m"
        )


def _binding(arm: Arm, q, lo, hi) -> str:
    """The joint limits the attempt ``q`` rests on (within 1 mrad or 1 um), as text."""
    at = [f"{arm.joint_names[i]} at its {'lower' if q[i] - lo[i] < hi[i] - q[i] else 'upper'} limit"
          for i in range(arm.nv) if min(q[i] - lo[i], hi[i] - q[i]) < 1e-3]
    return f"; it rests on {', '.join(at)}" if at else "; no joint limit binds there"


def _search(arm: Arm, p_d, R_d, starts, lo, hi, tol, x64: bool, polish: int = 8):
    """DLS from every start at once, then, if none converged, bounded least squares from the
    ``polish`` starts DLS got closest with: ``(q, error, converged)`` per start."""
    # NumPy inputs: under a caller's trace, jnp.asarray would make them tracers.
    dtype = np.float64 if x64 else np.float32
    q, err = _batched_ik(arm, x64, len(starts))(*(np.asarray(a, dtype) for a in (p_d, R_d, starts)))
    q, err = np.array(q), np.array(err)
    worst = np.maximum(np.abs(err[:, :3]).max(axis=1), np.abs(err[:, 3:]).max(axis=1))
    ok = worst <= tol
    if not ok.any():
        for i in np.argsort(worst)[:polish]:
            q[i], err[i] = _bounded_least_squares(arm, p_d, R_d, q[i], lo, hi)
            ok[i] = max(np.abs(err[i, :3]).max(), np.abs(err[i, 3:]).max()) <= tol
            if ok[i]:
                break
    return q, err, ok


def _bounded_least_squares(arm: Arm, p_d, R_d, q0, lo, hi):
    """``(q, pose error (6,))`` from scipy's trust-region reflective least squares on the pose
    error (position; log map of the rotation error) within ``[lo, hi]``, from ``q0``."""
    import mujoco
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    model, data = arm.mj_model, mujoco.MjData(arm.mj_model)

    def error(q):
        data.qpos[: arm.nv] = q
        mujoco.mj_kinematics(model, data)
        R = data.site_xmat[arm.ee_site_id].reshape(3, 3)
        return np.concatenate([p_d - data.site_xpos[arm.ee_site_id], Rotation.from_matrix(R_d @ R.T).as_rotvec()])

    # Start strictly inside the box (the solver requires it); DLS may have stopped on a limit.
    margin = 1e-9 * np.maximum(hi - lo, 1.0)
    fit = least_squares(error, np.clip(q0, lo + margin, hi - margin), bounds=(lo, hi), method="trf",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    return fit.x, error(fit.x)


def _target(position, rotation_matrix):
    position = np.asarray(position, dtype=float)
    if rotation_matrix is None:
        if position.shape != (6,):
            raise ValueError(
                f"give a (6,) pose [x, y, z, roll, pitch, yaw] or a (3,) position with a (3, 3) rotation; got shape {position.shape}"
            )
        return position[:3], np.asarray(rotation.rpy_to_matrix(position[3:]))
    R = np.asarray(rotation_matrix, dtype=float)
    if position.shape != (3,) or R.shape != (3, 3):
        raise ValueError(f"position must be (3,) and rotation (3, 3); got {position.shape} and {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("rotation must be a proper rotation matrix (R R^T = I, det R = +1)")
    return position, R
