"""Property-based checks (hypothesis) of the pure building blocks, over random valid inputs."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation
from hypothesis import given, settings
from hypothesis import strategies as st

from jaximp import control, rotation, trajectory

SETTINGS = settings(max_examples=25, deadline=None)
vec3 = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)
vec6 = st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6).map(np.array)

orientation_error = jax.jit(rotation.orientation_error)
orientation_error_grad = jax.jit(jax.jacobian(lambda w, R: rotation.orientation_error(R, rotation.exp(w) @ R)))


@SETTINGS
@given(st.floats(0.1, 10.0), st.integers(2, 50))
def test_quintic_scaling_boundaries_and_monotone(duration, n):
    s, ds, dds = trajectory.quintic_scaling(np.linspace(0.0, 1.0, n))
    assert s[0] == 0 and abs(s[-1] - 1) < 1e-12 and ds[0] == 0 and ds[-1] == 0 and dds[0] == 0 and abs(dds[-1]) < 1e-9
    assert np.all(np.diff(s) >= -1e-15)


@SETTINGS
@given(vec3, vec3)
def test_orientation_error_is_the_relative_angle_and_its_gradient_finite(w1, w2):
    """|log(R1 R2^T)| is the angle between R1 and R2: zero iff they are equal."""
    R1, R2 = rotation.exp(jnp.asarray(w1)), rotation.exp(jnp.asarray(w2))
    assert float(jnp.linalg.norm(orientation_error(R1, R1))) < 1e-5
    angle = Rotation.from_matrix(np.asarray(R1, float) @ np.asarray(R2, float).T).magnitude()
    assert abs(float(jnp.linalg.norm(orientation_error(R1, R2))) - angle) < 1e-4
    for w in (jnp.zeros(3), jnp.asarray(w2)):
        assert np.all(np.isfinite(np.asarray(orientation_error_grad(w, R1))))


@SETTINGS
@given(vec6, vec6, vec6, st.floats(0.1, 5.0))
def test_impedance_wrench_is_linear(e, de, F_d, scale):
    gains = control.Gains(K=[300, 200, 100, 10, 20, 30], B=[30, 20, 10, 1, 2, 3], F_d=F_d)
    zero = control.Gains(K=gains.K, B=gains.B)
    F = np.asarray(control.impedance_wrench(gains, jnp.asarray(e), jnp.asarray(de)))
    F_e = np.asarray(control.impedance_wrench(zero, jnp.asarray(scale * e), jnp.zeros(6)))
    F_de = np.asarray(control.impedance_wrench(zero, jnp.zeros(6), jnp.asarray(scale * de)))
    np.testing.assert_allclose(F, F_d + (F_e + F_de) / scale, rtol=1e-5, atol=1e-3)


@SETTINGS
@given(st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_damped_inverse_stays_bounded_as_the_jacobian_loses_rank(s_min, seed):
    config = control.LawConfig(singular_threshold=0.05, max_damping=0.05)
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    s = np.array([1.0, 0.8, 0.6, 0.4, 0.2, 0.2 * s_min])
    J = U @ np.diag(s) @ V.T
    lam2 = float(control.dls_damping(float(np.min(s)) ** 2, config))
    # The damped inverse J^T (J J^T + lambda^2 I)^-1 has gains s / (s^2 + lambda(s)^2): 1/s above
    # the threshold, and at most about 1.07 / threshold as the smallest singular value goes to 0.
    gain = np.linalg.norm(J.T @ np.linalg.inv(J @ J.T + lam2 * np.eye(6)), 2)
    assert gain <= 1.1 / config.singular_threshold


def test_scalar_helpers_keep_numpy_promotion():
    """The scalar helpers take lax's primitives only where the types agree: a number times an
    integer array still promotes to float, a weakly typed operand keeps its weak type, and
    float32 stays float32 with x64 off."""
    from jaximp.linalg import minus, mul, total

    k = jnp.arange(3, dtype=jnp.int32)
    assert mul(0.5, k).dtype.kind == "f" and np.allclose(mul(0.5, k), [0.0, 0.5, 1.0])
    x = jnp.ones(3, jnp.float32)
    assert mul(2.0, x).dtype == jnp.float32 and np.allclose(minus(1.0, mul(x, 3.0)), -2.0)
    assert np.allclose(total(x, 2.0, x), 4.0) and total(x, 2.0, x).dtype == jnp.float32
    assert mul(jnp.asarray(2.0), 3.0).weak_type
