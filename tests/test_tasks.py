"""The task library (jaximp.tasks): reproducible, independent draws; ``evaluate`` against
``simulate`` and the objective; and each task's tuned optimum, checked along every gain on a short
version of the task (0.5 s, two draws, 60 CMA-ES generations)."""

import numpy as np
import pytest

import jaximp
from jaximp import tasks
from jaximp.errors import JaximpError
from jaximp.schedule import ContactGains, GainSchedule
from compilations import compilations


@pytest.fixture(scope="session")
def short_tasks():
    return {name: build(draws=2, held_out=2, duration=0.5) for name, build in tasks.TASKS.items()}


def test_draws_are_reproducible_and_held_out_ones_independent():
    a, b = (tasks.free_space(draws=2, held_out=2, duration=0.2) for _ in range(2))
    other = tasks.free_space(draws=2, held_out=2, duration=0.2, seed=1)
    position = lambda scenarios: np.array([s.reference.position for s in scenarios])  # noqa: E731
    np.testing.assert_array_equal(position(a.train), position(b.train))
    np.testing.assert_array_equal(position(a.held_out), position(b.held_out))
    assert not np.allclose(position(a.train), position(a.held_out))
    assert not np.allclose(position(a.train), position(other.train))
    # Every draw starts where its own inverse kinematics puts the arm.
    for s in a.train:
        p, _, _ = s.arm.site_kinematics(s.q0)
        np.testing.assert_allclose(p, s.reference.position[0], atol=1e-5)


def test_task_options_override_its_own(short_tasks, monkeypatch):
    """``task.tune(...)`` and ``task.evaluate(...)`` pass their options to tune and evaluate, and
    those win over the task's own (another law with its parameterisation, another objective)."""
    task, seen = short_tasks["contact"], {}
    monkeypatch.setattr(tasks.tuning, "tune", lambda scenarios, gains, **kw: seen.setdefault("tune", kw))
    monkeypatch.setattr(tasks.tuning, "evaluate", lambda scenarios, gains, **kw: seen.setdefault("evaluate", kw))
    force, objective = jaximp.param.ForceGains(inner=task.param), jaximp.objectives.Objective(position=1.0)
    task.tune(law="hybrid", param=force, steps=3)
    task.evaluate(task.gains, law="hybrid", objective=objective)
    assert seen["tune"]["param"] is force and seen["tune"]["law"] == "hybrid" and seen["tune"]["objective"] is task.objective
    assert seen["evaluate"]["objective"] is objective and seen["evaluate"]["actuator"] is task.actuator


@pytest.mark.parametrize("name", ["contact", "collision"])
def test_wall_tasks_take_a_contact_impedance(name):
    """``solimp`` (the soft onset for gradients) changes every draw's wall and nothing else; a bad
    one is refused when the task is built."""
    build = tasks.TASKS[name]
    plain, soft = build(draws=2, held_out=1, duration=0.2), build(draws=2, held_out=1, duration=0.2, solimp=jaximp.scene.SOFT_ONSET_SOLIMP)
    for a, b in zip(plain.train + plain.held_out, soft.train + soft.held_out):
        assert a.wall.solimp == (0.9, 0.95, 0.001, 0.5, 2.0) and b.wall.solimp == jaximp.scene.SOFT_ONSET_SOLIMP
        assert (a.wall.point, a.wall.solref) == (b.wall.point, b.wall.solref)
        np.testing.assert_array_equal(a.reference.position, b.reference.position)
    with pytest.raises(JaximpError, match="solimp"):
        build(draws=1, held_out=1, duration=0.2, solimp=(0.0, 0.95, 0.001, 0.5, 2.0))


@pytest.mark.parametrize("name, index", [("contact", 1), ("payload", 1)])
def test_evaluate_matches_simulate_and_the_objective(short_tasks, name, index):
    """Per-scenario walls and external forces reach evaluate's rows (the second scenario, not
    the first, is checked against an independent simulate)."""
    task = short_tasks[name]
    gains = jaximp.Gains(K=[3e3, 3e3, 3e3, 300, 300, 300], B=[30, 30, 30, 3, 3, 3], F_d=task.gains.F_d)
    sc = task.train[index]
    run = jaximp.simulate(sc.arm, sc.reference, gains, q0=sc.q0, f_ext=sc.f_ext, scene=sc.wall, actuator=task.actuator)
    expected = float(task.objective(run, np.asarray(gains.F_d)))
    losses = task.evaluate(gains, held_out=False)
    assert losses.shape == (2,)
    np.testing.assert_allclose(losses[index], expected, rtol=1e-4)
    assert losses[0] != losses[1]


@pytest.mark.parametrize("name", ["free_space", "contact"])
def test_evaluate_scores_lists_of_schedules_and_contact_gains(short_tasks, name):
    """A list of gain schedules (free space) or of contact-switched gains (contact) is one batch;
    each row matches an independent simulate of that setting."""
    task = short_tasks[name]
    T = len(task.train[0].reference)
    F_d = np.asarray(task.gains.F_d)
    stiff = jaximp.Gains(K=[3e3, 3e3, 3e3, 300, 300, 300], B=[30, 30, 30, 3, 3, 3], F_d=F_d)
    ramp = np.linspace(0.5, 2.0, T)[:, None]
    if name == "free_space":
        settings = [GainSchedule(K=ramp * np.asarray(stiff.K), B=np.tile(stiff.B, (T, 1)), F_d=F_d),
                    GainSchedule(K=np.tile(task.gains.K, (T, 1)), B=np.tile(task.gains.B, (T, 1)), F_d=F_d)]
    else:
        soft = jaximp.Gains(K=[300.0] * 6, B=[30.0] * 3 + [3.0] * 3, F_d=F_d)
        settings = [ContactGains(free=stiff, contact=soft, threshold=2.0, width=1.0),
                    ContactGains(free=task.gains, contact=stiff, threshold=3.0, width=0.5)]
    losses = task.evaluate(settings, held_out=False)
    assert losses.shape == (2, len(task.train))
    sc = task.train[1]
    for setting, row in zip(settings, losses):
        run = jaximp.simulate(sc.arm, sc.reference, setting, q0=sc.q0, f_ext=sc.f_ext, scene=sc.wall, actuator=task.actuator)
        np.testing.assert_allclose(row[1], float(task.objective(run, F_d)), rtol=1e-4)
    assert losses[0, 1] != losses[1, 1]
    np.testing.assert_allclose(task.evaluate(settings[1], held_out=False), losses[1], rtol=1e-5)


def test_evaluate_batches_settings_and_refuses_bad_input(short_tasks):
    task = short_tasks["free_space"]
    K = np.array([[100.0] * 3 + [10.0] * 3, [3e3] * 3 + [300.0] * 3])
    B = np.array([[10.0] * 3 + [1.0] * 3, [30.0] * 3 + [3.0] * 3])
    batch = task.evaluate(jaximp.Gains(K=K, B=B))
    assert batch.shape == (2, 2) and np.all(np.isfinite(batch))
    np.testing.assert_allclose(batch[1], task.evaluate(jaximp.Gains(K=K[1], B=B[1])), rtol=1e-5)
    # Called again with other settings of the same shape (a search loop), it compiles nothing.
    with compilations() as made:
        again = task.evaluate(jaximp.Gains(K=2 * K, B=B))
    assert made == [] and not np.allclose(again, batch)
    with pytest.raises(JaximpError, match="gains must be jaximp.Gains"):
        jaximp.evaluate(task.train, {"K": K})
    with pytest.raises(JaximpError, match="at least one scenario"):
        jaximp.evaluate([], task.gains)
    with pytest.raises(JaximpError, match="settings of one kind"):
        task.evaluate([task.gains, ContactGains(free=task.gains, contact=task.gains)])
    with pytest.raises(JaximpError, match="settings of one kind"):
        task.evaluate([])
    with pytest.raises(JaximpError, match="a list of gains holds unbatched settings"):
        task.evaluate([jaximp.Gains(K=K, B=B)])
    with pytest.raises(JaximpError, match="one form"):
        task.evaluate([task.gains, jaximp.Gains(K=np.diag(K[0]), B=np.diag(B[0]))])
    with pytest.raises(JaximpError, match="Task.train must be a non-empty"):
        tasks.Task("empty", (), task.held_out, task.objective, task.actuator, task.gains)
    with pytest.raises(JaximpError, match="draws must be a positive integer"):
        tasks.contact(draws=0)
    with pytest.raises(JaximpError, match="duration must be positive"):
        tasks.payload(duration=0.0)
    with pytest.raises(JaximpError, match="factors must be"):
        tasks.profile(task, task.gains, factors=[1.0, -2.0])
    # Out of the arm's reach: every draw is refused at once, not after 20 inverse-kinematics searches.
    with pytest.raises(jaximp.UnreachablePoseError, match=r"no reachable move of 5.0 m .* in 20 draws; use a shorter length"):
        tasks.free_space(draws=1, held_out=1, duration=0.1, length=5.0)


def test_evaluate_in_float64(x64):
    task = tasks.free_space(draws=1, held_out=1, duration=0.2)
    loss = task.evaluate(task.gains)
    assert loss.shape == (1,) and np.isfinite(loss[0])
    sc = task.held_out[0]
    run = jaximp.simulate(sc.arm, sc.reference, task.gains, q0=sc.q0, actuator=task.actuator)
    assert run.q.dtype == np.float64
    np.testing.assert_allclose(loss[0], float(task.objective(run, np.asarray(task.gains.F_d))), rtol=1e-9)


@pytest.mark.parametrize("name", list(tasks.TASKS))
def test_tuned_optimum_is_interior_and_holds_on_held_out_draws(short_tasks, name):
    """Along each stiffness through the tuned gains (scaled by 1/8 ... 8) the loss is lowest
    strictly inside, worse at both ends. The dampings are not interior on this plant: their low
    side is flat or rough (the joints' own friction damps more than the tuned B does), so for them
    it is only checked that the box's largest damping is worse: the optimum is not the upper corner
    of the box, as it was on the ideal plant."""
    task = short_tasks[name]
    result = task.tune(steps=60, progress=False)
    losses = tasks.profile(task, result.gains)
    best = losses.min(axis=1)
    for i in range(6):
        assert 0 < np.argmin(losses[i]) < losses.shape[1] - 1, f"K[{i}] not interior: {losses[i]}"
        assert losses[i, 0] > best[i] and losses[i, -1] > best[i]
    # Row 0 the tuned gains, row 1 + i with damping i at the box's top (7 rows: a (6, 6) K would
    # read as one full matrix).
    K, B = np.asarray(result.gains.K), np.asarray(result.gains.B)
    B_top = np.vstack([B, np.where(np.eye(6, dtype=bool), tasks.B_BOX[1], B)])
    damped = task.evaluate(jaximp.Gains(K=np.tile(K, (7, 1)), B=B_top, F_d=np.tile(task.gains.F_d, (7, 1))), held_out=False)
    damped = damped.mean(axis=1)
    assert np.all(damped[1:] > best[6:]), f"the largest damping is not worse: {damped[1:]} against {best[6:]}"
    assert losses[:, 4].min() <= 1.05 * losses.min()  # the tuned point itself is (nearly) the best seen
    assert task.evaluate(result.gains).mean() < 0.8 * task.evaluate(task.gains).mean()
