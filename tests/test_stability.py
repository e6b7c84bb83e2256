"""The sampled loop's linearised stability (jaximp.stability) against whole runs: it says which
gains diverge at a control period, and the bound it gives on the period separates the runs that
diverge from those that do not."""

import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaximp
from jaximp import scenario, stability

GEN3 = Path(__file__).parent / "data" / "gen3_like.xml"
K_GEN3, B_GEN3 = [1000.0] * 3 + [50.0] * 3, [60.0] * 3 + [3.0] * 3  # gains a Kinova user would type


def gen3_move(arm, dt):
    p, R, _ = arm.site_kinematics(arm.home)
    start = np.r_[p, Rotation.from_matrix(R).as_euler("xyz")]
    return jaximp.quintic(start, start + np.r_[0.1, -0.1, 0.05, 0, 0, 0], 0.1, dt)


def test_a_wrist_without_rotor_inertia_is_diagnosed():
    """Menagerie's Gen3 (here its structure, tests/data/gen3_like.xml) has no armature, so its
    bracelet's 3e-4 kg m^2 against 3 N m s/rad of rotational damping makes the 1 ms loop unstable:
    the run diverges, and the warning gives the period the gains need and the joint. Below that
    period, or with rotor inertia, the same gains run."""
    arm = jaximp.load_arm(GEN3, ee_site="pinch_site")
    assert np.isinf(arm.joint_range[0]).all() and arm.joint_names[-1] == "joint_7"
    loop = stability.sampled_loop(arm, K_GEN3, B_GEN3, arm.home, 1e-3)
    assert not loop.stable and loop.joint == "joint_7" and 1e-4 < loop.max_dt < 1e-3
    gains = jaximp.Gains(K=K_GEN3, B=B_GEN3)
    with pytest.warns(jaximp.SimulationWarning, match=rf"unstable from the start .* on joint_7\); with these gains the control period must stay below {loop.max_dt * 1e3:.3g} ms"):
        assert jaximp.simulate(arm, gen3_move(arm, 1e-3), gains, q0=arm.home).diverged
    dt = 1e-3 / np.ceil(1e-3 / (0.8 * loop.max_dt))  # a whole number of steps per millisecond
    assert stability.sampled_loop(arm, K_GEN3, B_GEN3, arm.home, dt).stable
    assert not jaximp.simulate(arm, gen3_move(arm, dt), gains, q0=arm.home).diverged
    inert = jaximp.load_arm(GEN3, ee_site="pinch_site", armature=[0.1] * 4 + [0.03] * 3)
    assert stability.sampled_loop(inert, K_GEN3, B_GEN3, inert.home, 1e-3).stable
    assert not jaximp.simulate(inert, gen3_move(inert, 1e-3), gains, q0=inert.home).diverged


@pytest.mark.parametrize("delay", [0, 2])
def test_the_bound_separates_diverging_runs_on_the_puma(delay):
    """The PUMA 560 with its motors' inertia, without torque saturation (which turns growth into a
    bounded limit cycle), the default gains scaled up: every scale the analysis calls unstable at 1 ms diverges within 0.3 s,
    and warns with the bound; every one it calls stable does not; two periods of delay move the
    boundary down."""
    puma = scenario.default_arm()
    q0 = jaximp.solve_ik(puma, scenario.START)
    ref = jaximp.quintic(scenario.START, scenario.END, 0.3, 1e-3)
    verdicts = []
    for s in (30, 100, 200, 300, 1000):
        K, B = np.multiply(scenario.K_DEFAULT, s), np.multiply(scenario.B_DEFAULT, s)
        loop = stability.sampled_loop(puma, K, B, q0, 1e-3, delay=delay)
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            r = jaximp.simulate(puma, ref, jaximp.Gains(K=K, B=B), q0=q0, actuator=jaximp.Actuator(saturation=None, delay=delay))
        assert bool(r.diverged) == (not loop.stable), (s, loop)
        assert any("unstable from the start" in str(w.message) for w in record) == (not loop.stable), s
        verdicts.append(loop.stable)
    assert verdicts == ([True] * 3 + [False] * 2 if delay == 0 else [True] + [False] * 4)


@pytest.mark.parametrize("d", [0.0, 0.5])
def test_one_damped_spring_follows_the_textbook_bound(d):
    """One joint of inertia m, stiffness k, damping b, no delay: semi-implicit Euler is stable
    iff 2 dt b / m + dt^2 k / m < 4 (Jury's test on z^2 - (2 - dt b/m - dt^2 k/m) z + 1 - dt b/m);
    the joint's own damping d, implicit, only adds margin."""
    m, k, b = 0.01, 50.0, 3.0
    for dt in np.geomspace(1e-5, 1e-1, 60):
        radius = np.max(np.abs(np.linalg.eigvals(stability._period_map(
            np.array([[m]]), np.array([[d]]), np.array([[k]]), np.array([[b]]), dt, 1, 0))))
        margin = 4 - 2 * dt * b / m - dt**2 * k / m
        if abs(margin) > 1e-3 and d == 0:
            assert (radius < 1) == (margin > 0), dt
        if margin > 1e-3:
            assert radius < 1, dt
