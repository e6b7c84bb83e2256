"""The impedance laws against a NumPy re-implementation on C MuJoCo quantities; gain validation."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaximp
from jaximp import JaximpError, control
from jaximp.engines import make_engine


def numpy_law(arm, q, dq, ref, gains, law, config):
    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, dq
    mujoco.mj_forward(m, d)

    def jac(qq):
        dd = mujoco.MjData(m)
        dd.qpos[:] = qq
        mujoco.mj_kinematics(m, dd)
        mujoco.mj_comPos(m, dd)
        J = np.zeros((6, m.nv))
        mujoco.mj_jacSite(m, dd, J[:3], J[3:], arm.ee_site_id)
        return J

    J = jac(q)
    p, R = d.site_xpos[arm.ee_site_id], d.site_xmat[arm.ee_site_id].reshape(3, 3)
    p_d, R_d, v_d, a_d = ref
    e = np.concatenate([p_d - p, Rotation.from_matrix(R_d @ R.T).as_rotvec()])
    de = v_d - J @ dq
    K, B = (np.asarray(a) for a in gains.matrices())
    F = gains.F_d + K @ e + B @ de
    if law == "full":
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        s = np.linalg.svd(J, compute_uv=False)
        ratio = min(s[-1] / config.singular_threshold, 1.0)
        lam2 = config.max_damping**2 * (1 - ratio**2) ** 2
        eps = 1e-6
        Jdot_dq = (jac(q + eps * dq) - jac(q - eps * dq)) / (2 * eps) @ dq
        F = F + np.linalg.solve(J @ np.linalg.solve(M, J.T) + lam2 * np.eye(6), a_d - Jdot_dq)
    return J.T @ F + d.qfrc_bias


@pytest.mark.parametrize("law", ["jt", "full"])
@pytest.mark.parametrize("full_gains", [False, True])
def test_law_matches_numpy(puma, x64, law, full_gains):
    rng = np.random.default_rng(7)
    config = control.LawConfig(law=law)
    A = rng.normal(size=(6, 6))
    K = A @ A.T + 50 * np.eye(6) if full_gains else rng.uniform(50, 500, 6)
    gains = control.Gains(K=K, B=rng.uniform(5, 20, 6), F_d=rng.normal(size=6))
    engines = [make_engine(puma, 1e-3, None, name) for name in ("mjx", "chain")]

    def jax_law(engine, q, dq, ref):
        obs, _ = engine.observe(engine.init(q, dq), control.needs(config, 6))
        return control.torque(obs, ref, gains, config, jnp.asarray(puma.home))

    for i in range(3):
        q = puma.home + rng.uniform(-0.5, 0.5, 6)
        dq = rng.normal(0, 0.5, 6)
        R_d = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        ref = (rng.uniform(0.3, 0.6, 3), R_d, rng.normal(size=6), rng.normal(size=6))
        expected = numpy_law(puma, q, dq, ref, gains, law, config)
        for engine in engines:
            got = jaximp.jit(jax_law, static_argnums=0)(engine, jnp.asarray(q), jnp.asarray(dq), tuple(jnp.asarray(a) for a in ref))
            np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-6, err_msg=type(engine).__name__)


def test_dls_damping_grows_smoothly_as_singular_value_drops():
    config = control.LawConfig(singular_threshold=0.1, max_damping=0.2)
    s = jnp.linspace(0.0, 0.2, 201)
    lam2 = jax.vmap(lambda v: control.dls_damping(v**2, config))(s)
    assert float(lam2[0]) == pytest.approx(0.04) and float(lam2[-1]) == 0.0
    assert np.all(np.diff(np.asarray(lam2)) <= 1e-12)
    slope = jax.vmap(jax.grad(lambda v: control.dls_damping(v**2, config)))(s)
    assert np.all(np.isfinite(np.asarray(slope))) and abs(float(slope[100])) < 1e-6  # C1 at the threshold


@pytest.mark.parametrize("s_min", [0.3, 0.04, 1e-3, 1e-5, 0.0])
def test_smallest_singular_value_estimate_without_lapack(s_min, x64):
    """The law's damping reads the smallest singular value from unrolled inverse iteration; it
    agrees with the SVD wherever the damping is active and never drops below it elsewhere."""
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    J = U @ np.diag([1.2, 0.9, 0.6, 0.45, 0.35, s_min]) @ V.T
    est = float(control.smallest_singular_value_sq(jnp.asarray(J)))
    config = control.LawConfig()
    if s_min > config.singular_threshold:  # not converged next to 0.35, but an upper bound: no damping
        assert est >= s_min**2 * (1 - 1e-9) and float(control.dls_damping(est, config)) == 0.0
    else:
        assert est == pytest.approx(s_min**2, rel=1e-6, abs=1e-12)
    hlo = jax.jit(control.smallest_singular_value_sq).lower(jnp.asarray(J)).as_text()
    assert "lapack" not in hlo.lower() and "custom_call" not in hlo


def test_gains_forms_and_batching():
    g = jaximp.Gains(K=[100] * 6, B=np.diag([10.0] * 6))
    K, B = g.matrices()
    np.testing.assert_allclose(K, 100 * np.eye(6))
    assert g.batch_shape == () and g.F_d.shape == (6,)
    batched = jaximp.Gains(K=np.full((4, 6), 50.0), B=[5] * 6)
    assert batched.batch_shape == (4,) and batched.B.shape == (4, 6) and batched.F_d.shape == (4, 6)
    assert batched.force_kp is None and batched.force_ki is None
    force = jaximp.Gains(K=np.full((4, 6), 50.0), B=[5] * 6, force_kp=0.8, force_ki=np.arange(24.0).reshape(4, 6))
    np.testing.assert_array_equal(force.force_kp, np.full((4, 6), 0.8))
    assert force.force_ki.shape == (4, 6) and force.batch_shape == (4,)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(K=[100] * 5, B=[10] * 6), "K must be a \\(6,\\) diagonal or a \\(6, 6\\) matrix .* got shape \\(5,\\)"),
        (dict(K=[100, 100, 100, 10, 10, -1], B=[10] * 6), "K must be positive"),
        (dict(K=[100] * 6, B=[10, 10, 10, 1, 1, 0]), "B must be positive"),
        (dict(K=[100] * 6, B=[10, 10, 10, 1, 1, np.nan]), "B contains NaN or inf"),
        (dict(K=np.diag([1.0] * 5 + [-1.0]), B=[10] * 6), "K must be positive definite; smallest eigenvalue -1"),
        (dict(K=np.triu(np.ones((6, 6))) + np.eye(6), B=[10] * 6), "K must be symmetric"),
        (dict(K=[100] * 6, B=[10] * 6, F_d=[1, 2, 3]), "F_d must be a finite \\(6,\\) wrench"),
        (dict(K=np.ones((3, 6)), B=np.ones((4, 6))), "incompatible batch shapes"),
        (dict(K=[100] * 6, B=[10] * 6, force_kp=-0.5), "force_kp must be finite and non-negative \\(N per N\\); got -0.5"),
        (dict(K=[100] * 6, B=[10] * 6, force_ki=[1.0, 2.0]), "force_ki must be a number or one value per task axis"),
        (dict(K=np.ones((3, 6)), B=[10] * 6, force_ki=np.ones((4, 6))), "K, B, F_d, force_ki have incompatible batch shapes"),
        (dict(K=[100] * 6, B=[10] * 6, M_d=[1.0] * 5 + [0.0]), "M_d must be finite and positive \\(kg and kg m\\^2\\)"),
    ],
)
def test_gains_bad_input(kwargs, message):
    with pytest.raises(JaximpError, match=message):
        jaximp.Gains(**kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(law="pid"), "unknown law 'pid'; choose one of \\('jt', 'full', 'hybrid', 'admittance'\\)"),
        (dict(admittance_mass=(1.0,)), "admittance_mass must be 2 positive numbers"),
        (dict(admittance_mass=(1.0, 0.0)), "admittance_mass must be 2 positive numbers"),
        (dict(inner_stiffness=0.0), "inner_stiffness must be positive"),
        (dict(compensation="none"), "unknown compensation 'none'"),
        (dict(max_damping=0.0), "max_damping must be positive"),
        (dict(friction_speed=0.0), "friction_speed must be positive"),
        (dict(law="hybrid", force_axes=(False,) * 6), "needs at least one force-controlled axis"),
        (dict(force_axes=(True, False)), "force_axes must be 6 booleans"),
        (dict(force_axes=(1, 0, 0, 0, 0, 0)), "force_axes must be 6 booleans"),
        (dict(force_ki=-1.0), "force_ki must be non-negative"),
        (dict(force_frame="world"), "unknown force_frame 'world'; choose one of \\('base', 'tool'\\)"),
        (dict(motion_law="osc"), "unknown motion_law 'osc'; choose 'jt' or 'full'"),
        (dict(ik_gain=0.0), "ik_gain must be positive"),
    ],
)
def test_law_config_bad_input(kwargs, message):
    with pytest.raises(JaximpError, match=message):
        control.LawConfig(**kwargs)


SEVEN_DOF = """
<mujoco model="seven">
  <compiler angle="radian"/>
  <worldbody>
    <body name="l1" pos="0 0 0.15">
      <joint name="j1" axis="0 0 1" range="-2.9 2.9"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.05" mass="4"/>
      <body name="l2" pos="0 0 0.2">
        <joint name="j2" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.05" mass="4"/>
        <body name="l3" pos="0 0 0.2">
          <joint name="j3" axis="0 0 1" range="-2.9 2.9"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.04" mass="3"/>
          <body name="l4" pos="0 0 0.2">
            <joint name="j4" axis="0 -1 0" range="-2 2"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.04" mass="3"/>
            <body name="l5" pos="0 0 0.2">
              <joint name="j5" axis="0 0 1" range="-2.9 2.9"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.15" size="0.03" mass="2"/>
              <body name="l6" pos="0 0 0.15">
                <joint name="j6" axis="0 1 0" range="-2 2"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.08" size="0.03" mass="1"/>
                <body name="l7" pos="0 0 0.08">
                  <joint name="j7" axis="0 0 1" range="-3 3"/>
                  <geom type="cylinder" fromto="0 0 0 0 0 0.04" size="0.03" mass="0.5"/>
                  <site name="ee" pos="0 0 0.06"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("law", ["jt", "full"])
def test_null_space_posture_torque_makes_no_task_acceleration(tmp_path, x64, law):
    """A 7-joint arm: changing the posture target changes the torque only in the dynamically
    consistent null space (``J M^-1 dtau = 0``, M from C MuJoCo), on both engines, staged."""
    path = tmp_path / "seven.xml"
    path.write_text(SEVEN_DOF)
    arm = jaximp.load_arm(path, torque_limits=[100.0] * 7)
    config = control.LawConfig(law=law, null_stiffness=20.0, null_damping=3.0)
    gains = control.Gains(K=[300.0] * 3 + [30.0] * 3, B=[30.0] * 3 + [3.0] * 3)
    rng = np.random.default_rng(11)
    q, dq = rng.uniform(-0.8, 0.8, 7), rng.normal(0, 0.5, 7)
    ref = (np.array([0.1, 0.1, 0.9]), np.eye(3), np.zeros(6), np.zeros(6))

    def jax_law(engine, q, dq, rest, token):
        obs, _ = engine.observe(engine.init(q, dq), control.needs(config, 7), token)
        return control.torque(obs, ref, gains, config, rest, token)

    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M)
    J = np.zeros((6, 7))
    mujoco.mj_jacSite(m, d, J[:3], J[3:], arm.ee_site_id)
    for name in ("mjx", "chain"):
        engine = make_engine(arm, 1e-3, None, name)
        law_fn = jaximp.jit(jax_law, static_argnums=0)
        taus = [np.asarray(law_fn(engine, jnp.asarray(q), jnp.asarray(dq), jnp.asarray(rest), jnp.asarray(True)))
                for rest in (np.zeros(7), rng.uniform(-1, 1, 7))]
        dtau = taus[1] - taus[0]
        assert np.linalg.norm(dtau) > 1.0, name
        np.testing.assert_allclose(J @ np.linalg.solve(M, dtau), 0.0, atol=1e-5 * np.linalg.norm(np.linalg.solve(M, dtau)), err_msg=name)
