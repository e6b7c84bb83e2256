"""Trajectory generators: boundary conditions, derivative consistency, bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaximp
from jaximp import JaximpError, trajectory

START = [0.45, -0.15, 0.5, -np.pi / 2, 0.0, -np.pi / 2]
END = [0.65, -0.10, 0.45, -np.pi / 2, 0.3, -np.pi / 4]


def assert_consistent(ref, pos_tol=1e-6, rot_tol=1e-6, acc_tol=1e-4):
    """Velocity is the derivative of the pose, acceleration that of the velocity (central differences)."""
    dt = ref.dt
    v_fd = (ref.position[2:] - ref.position[:-2]) / (2 * dt)
    np.testing.assert_allclose(ref.velocity[1:-1, :3], v_fd, atol=pos_tol)
    rel = ref.rotation[2:] @ np.swapaxes(ref.rotation[:-2], 1, 2)
    w_fd = Rotation.from_matrix(rel).as_rotvec() / (2 * dt)
    np.testing.assert_allclose(ref.velocity[1:-1, 3:], w_fd, atol=rot_tol)
    a_fd = (ref.velocity[2:] - ref.velocity[:-2]) / (2 * dt)
    np.testing.assert_allclose(ref.acceleration[1:-1], a_fd, atol=acc_tol)


def test_quintic_boundaries_and_derivatives():
    ref = jaximp.quintic(START, END, 2.0, 1e-3)
    assert len(ref) == 2001 and ref.time[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(ref.pose[0], START, atol=1e-12)
    np.testing.assert_allclose(ref.pose[-1], END, atol=1e-12)
    for k in (0, -1):
        np.testing.assert_allclose(ref.velocity[k], 0, atol=1e-12)
        np.testing.assert_allclose(ref.acceleration[k], 0, atol=1e-12)
    assert_consistent(ref)
    # The orientation turns about one fixed axis (slerp), not per Euler angle.
    w = Rotation.from_matrix(ref.rotation @ ref.rotation[0].T).as_rotvec()
    axis = w[-1] / np.linalg.norm(w[-1])
    np.testing.assert_allclose(np.cross(w[1:], axis), 0, atol=1e-9)


def test_quintic_accepts_position_and_matrix():
    R0 = Rotation.from_euler("xyz", START[3:]).as_matrix()
    a = jaximp.quintic((np.array(START[:3]), R0), END, 1.0, 1e-2)
    b = jaximp.quintic(START, END, 1.0, 1e-2)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)


def test_quintic_scaling_is_monotone():
    s, ds, _ = trajectory.quintic_scaling(np.linspace(0, 1, 1001))
    assert s[0] == 0 and s[-1] == pytest.approx(1) and np.all(np.diff(s) >= 0) and np.all(ds >= 0)


def test_arc_stays_on_circle_and_is_consistent():
    center = np.array([0.55, -0.15, 0.5])
    ref = jaximp.arc(START, center, [0, 0, 1], np.pi / 2, 2.0, 1e-3)
    radius = np.linalg.norm(ref.position - center, axis=1)
    np.testing.assert_allclose(radius, radius[0], atol=1e-12)
    np.testing.assert_allclose(ref.velocity[[0, -1]], 0, atol=1e-12)
    assert_consistent(ref)


def test_waypoints_pass_through_without_stopping():
    mid = [0.55, -0.05, 0.55, -np.pi / 2, 0.1, -np.pi / 3]
    ref = jaximp.waypoints([START, mid, END], [0.0, 1.0, 2.0], 1e-3)
    np.testing.assert_allclose(ref.position[1000], mid[:3], atol=1e-12)
    assert np.linalg.norm(ref.velocity[1000, :3]) > 0.05  # moving through the waypoint
    assert np.max(np.abs(np.diff(ref.velocity[:, :3], axis=0))) < 1e-3  # continuous velocity
    # The jerk jumps at a waypoint, so central differences of the acceleration are coarser there.
    assert_consistent(ref, pos_tol=1e-5, rot_tol=1e-5, acc_tol=5e-3)


def test_hold_and_from_arrays():
    ref = jaximp.hold(START, 0.5, 1e-3)
    np.testing.assert_allclose(ref.velocity, 0)
    moved = jaximp.quintic(START, END, 1.0, 1e-3)
    wrapped = jaximp.from_arrays(moved.time, moved.position, moved.rotation)
    np.testing.assert_allclose(wrapped.velocity[1:-1], moved.velocity[1:-1], atol=1e-5)
    rpy_wrapped = jaximp.from_arrays(moved.time, moved.position, moved.pose[:, 3:], moved.velocity, moved.acceleration)
    np.testing.assert_allclose(rpy_wrapped.rotation, moved.rotation, atol=1e-12)


def test_concatenate_joins_pieces():
    a = jaximp.quintic(START, END, 1.0, 1e-3)
    b = jaximp.hold(END, 0.5, 1e-3)
    ref = trajectory.concatenate(a, b)
    assert len(ref) == len(a) + len(b) - 1
    np.testing.assert_allclose(ref.time[-1], 1.5)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: jaximp.quintic(START, END, 1.0, 0.3), "does not divide duration"),
        (lambda: jaximp.quintic(START, END, -1.0, 1e-3), "duration must be positive"),
        (lambda: jaximp.quintic(START, END, 1.0, 0.0), "dt must be positive"),
        (lambda: jaximp.quintic(START[:5], END, 1.0, 1e-3), "a pose is \\[x, y, z, roll, pitch, yaw\\]"),
        (lambda: jaximp.quintic((np.zeros(3), np.ones((3, 3))), END, 1.0, 1e-3), "proper rotation matrix"),
        (lambda: jaximp.arc(START, [0, 0, 0], [0, 0, 0], 1.0, 1.0), "non-zero \\(3,\\) axis"),
        (lambda: jaximp.waypoints([START, END], [0.5, 1.0]), "must start at 0 and increase"),
        (lambda: jaximp.from_arrays(np.arange(5) * 0.1, np.zeros((4, 3)), np.zeros((5, 3))), "position must have shape \\(5, 3\\)"),
        (lambda: jaximp.from_arrays([0, 0.1, 0.3], np.zeros((3, 3)), np.zeros((3, 3))), "uniformly spaced"),
        (lambda: trajectory.concatenate(jaximp.hold(START, 1.0, 1e-3), jaximp.hold(END, 1.0, 1e-3)), "must start at the position"),
    ],
)
def test_bad_trajectory_input(call, message):
    with pytest.raises(JaximpError, match=message):
        call()
