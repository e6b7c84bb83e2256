"""Tuning tasks on the realistic plant: each a batch of scenarios to tune on, held-out draws of the
same kind to check the tuned gains on, an objective, and a box of diagonal gains.

All run the bundled PUMA 560 with every non-ideality of :meth:`jaximp.Actuator.realistic` (delay,
encoder quantisation, filtered velocity, motor lag, friction, smooth saturation), so stiffer is
not always better and each task's optimum lies inside its box:

- :func:`free_space`: moves of 10 cm in random directions with random turns; tracking error in
  position and orientation against torque chatter;
- :func:`contact`: coming down onto a table, then pressing on it with 10 N while sliding along it
  in a random direction, the table's height and stiffness unknown to the reference and drawn per
  scenario; force error against tracking error;
- :func:`collision`: the default move into a wall the reference does not know about, drawn in
  place and stiffness; the peak impact force against tracking error;
- :func:`payload`: the default move carrying a payload of unknown mass, drawn per scenario (its
  weight acts at the end effector, the controller's model does not have it).

Example:
  >>> task = free_space(draws=2, held_out=2)
  >>> len(task.train), len(task.held_out), len(task.train[0].reference)
  (2, 2, 1001)
  >>> result = task.tune(steps=40)                  # CMA-ES on task.train  # doctest: +SKIP
  >>> task.evaluate(result.gains).mean()            # on the held-out draws  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaximp import scenario as _scenario
from jaximp.actuator import Actuator
from jaximp.control import Gains
from jaximp.errors import JaximpError
from jaximp.objectives import Objective
from jaximp.param import Diagonal
from jaximp.scenario import Scenario
from jaximp.scene import Wall
from jaximp.errors import UnreachablePoseError
from jaximp.ik import check_reach, solve_ik
from jaximp.trajectory import concatenate, hold, quintic
from jaximp import tuning

K_BOX = (1.0, 1e6)
B_BOX = (0.01, 1e4)
_ATTEMPTS = 20  # draws of a move before it is called unreachable
SPREAD, LENGTH, TURN = 0.03, 0.1, 0.3  # the random moves: start spread (m), length (m), turn per angle (rad)


@dataclasses.dataclass(frozen=True)
class Task:
    """A tuning problem (see the module docstring).

    Attributes:
      name: what it is.
      train, held_out: scenarios to tune on and scenarios of the same kind, drawn independently,
        to check on (equal lengths, one arm and scene kind).
      objective: the loss (:class:`jaximp.objectives.Objective`), averaged over the scenarios.
      actuator: the plant's non-idealities.
      gains: where tuning starts (the original's gains).
      param: the search space (default: diagonal gains in ``K_BOX`` x ``B_BOX``).
    """

    name: str
    train: tuple
    held_out: tuple
    objective: Objective
    actuator: Actuator
    gains: Gains
    param: object = Diagonal(K_bounds=K_BOX, B_bounds=B_BOX)

    def __post_init__(self):
        for field in ("train", "held_out"):
            scenarios = tuple(getattr(self, field))
            if not scenarios or not all(isinstance(s, Scenario) for s in scenarios):
                raise JaximpError(f"Task.{field} must be a non-empty sequence of jaximp.scenario.Scenario")
            object.__setattr__(self, field, scenarios)

    def tune(self, **options) -> tuning.TuneResult:
        """:func:`jaximp.tune` on the training scenarios with this task's objective, plant and
        search space; ``options`` as in :func:`jaximp.tune` (e.g. ``steps``, ``method``, or
        ``law`` with another ``param``), overriding the task's."""
        task = {"objective": self.objective, "actuator": self.actuator, "param": self.param}
        return tuning.tune(self.train, self.gains, **{**task, **options})

    def evaluate(self, gains: Gains, held_out: bool = True, **options) -> np.ndarray:
        """Loss of ``gains`` (unbatched, or ``(G, 6)``) on each held-out scenario (or on the
        training ones): ``(S,)`` or ``(G, S)``, as :func:`jaximp.tuning.evaluate`."""
        task = {"objective": self.objective, "actuator": self.actuator}
        return tuning.evaluate(self.held_out if held_out else self.train, gains, **{**task, **options})


def _check(draws: int, held_out: int, duration: float):
    for name, n in (("draws", draws), ("held_out", held_out)):
        if not (isinstance(n, int) and n >= 1):
            raise JaximpError(f"{name} must be a positive integer, got {n!r}")
    if not duration > 0:
        raise JaximpError(f"duration must be positive (s), got {duration!r}")


def _split(make, draws: int, held_out: int, seed: int):
    """``make(rng)`` scenarios for training and, from an independent stream, held out."""
    train_rng, test_rng = (np.random.default_rng([seed, k]) for k in (0, 1))
    return tuple(make(train_rng) for _ in range(draws)), tuple(make(test_rng) for _ in range(held_out))


def _reachable(propose, what: str, hint: str):
    """The first ``propose()`` that does not raise :class:`UnreachablePoseError`, in ``_ATTEMPTS`` tries."""
    for _ in range(_ATTEMPTS):
        try:
            return propose()
        except UnreachablePoseError:
            continue
    raise UnreachablePoseError(f"no reachable {what} in {_ATTEMPTS} draws; {hint}")


def _random_move(base: Scenario, rng, spread: float, length: float, turn: float) -> Scenario:
    """A move from the default start shifted by up to ``spread`` m per axis, ``length`` m in a
    uniformly random direction, its roll, pitch and yaw changed by up to ``turn`` rad each, over
    ``base``'s duration; drawn again until both ends are reachable."""
    start0 = np.array(_scenario.START, float)
    duration = float(base.reference.time[-1])

    def propose():
        start = start0 + np.r_[rng.uniform(-spread, spread, 3), np.zeros(3)]
        direction = rng.normal(size=3)
        end = start + np.r_[length * direction / np.linalg.norm(direction), rng.uniform(-turn, turn, 3)]
        check_reach(base.arm, end)  # before the start's search, which costs far more
        q0 = solve_ik(base.arm, start)
        solve_ik(base.arm, end, q_init=q0)
        return dataclasses.replace(base, reference=quintic(tuple(start), tuple(end), duration, _scenario.DT), q0=q0)

    return _reachable(propose, f"move of {length} m (start spread {spread} m, turn {turn} rad)", "use a shorter length or spread")


def free_space(draws: int = 4, held_out: int = 4, seed: int = 0, duration: float = 1.0, spread: float = SPREAD,
               length: float = LENGTH, turn: float = TURN) -> Task:
    """Tracking moves of ``length`` m in random directions with random turns of up to ``turn`` rad
    per angle (:func:`_random_move`), over ``duration`` s. Loss: RMS position error (mm) + RMS
    orientation error (deg) + 100 x the torque's RMS change per period (fraction of the limits:
    chatter) + 10 x the torque-limit penalty."""
    _check(draws, held_out, duration)
    base = _scenario.default(duration=duration)
    train, test = _split(lambda rng: _random_move(base, rng, spread, length, turn), draws, held_out, seed)
    return Task("free-space tracking", train, test, _TRACKING, Actuator.realistic(base.arm), base.gains)


_TRACKING = Objective(position=1.0, orientation=1.0, torque_rate=100.0, torque_limit=10.0)


def _impedance(solimp) -> dict:
    """A wall's ``solimp`` as keyword arguments: none for None (the wall's default)."""
    return {} if solimp is None else {"solimp": tuple(solimp)}


def contact(draws: int = 4, held_out: int = 4, seed: int = 0, duration: float = 1.0, settle: float = 0.5,
            approach: float = 0.2, length: float = 0.1, height: float = 0.005, timeconst: tuple = (0.005, 0.03),
            solimp: tuple | None = None) -> Task:
    """Coming down onto the table of :func:`jaximp.scenario.wall` from 2 cm above it (over
    ``approach`` s), then pressing on it with 10 N while sliding ``length`` m along it in a random
    direction with the default move's turn (``duration`` s), then holding (``settle`` s). The
    table's height is off the reference's by up to ``height`` m and its contact time constant
    (stiffness) log-uniform in ``timeconst`` (s), per draw. Loss: RMS contact-force error (N) +
    0.1 x RMS position error (mm) + RMS orientation error (deg) + 100 x the torque's RMS change
    per period + 10 x the torque-limit penalty. ``solimp``: the table's contact impedance; None
    keeps MuJoCo's default, whose force jumps at touchdown (gradient tuning then warns); for
    gradient tuning give :data:`jaximp.scene.SOFT_ONSET_SOLIMP`."""
    _check(draws, held_out, duration)
    base = _scenario.wall(duration=duration, settle=0.0)
    p0, R0, R1 = base.reference.position[0], base.reference.rotation[0], base.reference.rotation[-1]
    normal = np.asarray(base.wall.normal)
    above = p0 + 0.02 * normal
    q0 = solve_ik(base.arm, above, R0)

    def draw(rng):
        def propose():
            angle = rng.uniform(0, 2 * np.pi)
            end = p0 + length * np.array([np.cos(angle), np.sin(angle), 0.0])
            solve_ik(base.arm, end, R1, q_init=q0)
            return end

        end = _reachable(propose, f"slide of {length} m on the table", "use a shorter length")
        pieces = [quintic((above, R0), (p0, R0), approach, _scenario.DT), quintic((p0, R0), (end, R1), duration, _scenario.DT)]
        if settle > 0:
            pieces.append(hold((end, R1), settle, _scenario.DT))
        point = np.array(base.wall.point) + normal * rng.uniform(-height, height)
        solref = (float(np.exp(rng.uniform(*np.log(timeconst)))), base.wall.solref[1])
        return dataclasses.replace(base, reference=concatenate(*pieces), q0=q0,
                                   wall=dataclasses.replace(base.wall, point=tuple(point), solref=solref, **_impedance(solimp)))

    train, test = _split(draw, draws, held_out, seed)
    objective = Objective(contact_force=1.0, position=0.1, orientation=1.0, torque_rate=100.0, torque_limit=10.0)
    return Task("contact with an uncertain surface", train, test, objective, Actuator.realistic(base.arm), base.gains)


def collision(draws: int = 4, held_out: int = 4, seed: int = 0, duration: float = 1.0,
              depth: tuple = (0.03, 0.07), timeconst: tuple = (0.002, 0.01), solimp: tuple | None = None) -> Task:
    """The default move (over ``duration`` s) into an unexpected wall across its path, the wall
    ``depth`` m (uniform) before the move's end and its contact time constant log-uniform in
    ``timeconst`` (s), per draw. Loss: 0.1 x peak contact force (N) + RMS position error (mm) + RMS
    orientation error (deg) + 100 x the torque's RMS change per period + 10 x the torque-limit
    penalty. ``solimp``: the wall's contact impedance, as in :func:`contact`."""
    _check(draws, held_out, duration)
    base = _scenario.default(duration=duration)
    end = np.array(_scenario.END[:3])

    def draw(rng):
        wall = Wall(point=tuple(end - [rng.uniform(*depth), 0.0, 0.0]), normal=(-1.0, 0.0, 0.0),
                    solref=(float(np.exp(rng.uniform(*np.log(timeconst)))), 1.0), **_impedance(solimp))
        return dataclasses.replace(base, wall=wall)

    train, test = _split(draw, draws, held_out, seed)
    objective = Objective(peak_force=0.1, position=1.0, orientation=1.0, torque_rate=100.0, torque_limit=10.0)
    return Task("unexpected collision", train, test, objective, Actuator.realistic(base.arm), base.gains)


def payload(draws: int = 4, held_out: int = 4, seed: int = 0, duration: float = 1.0, mass: tuple = (0.0, 3.0)) -> Task:
    """:func:`free_space`'s moves carrying a payload of a mass uniform in ``mass`` (kg) per draw,
    unknown to the controller: its weight acts at the end effector as an external force (its
    inertia neglected). Loss as :func:`free_space`'s."""
    _check(draws, held_out, duration)
    base = _scenario.default(duration=duration)
    g = np.asarray(base.arm.mj_model.opt.gravity)

    def draw(rng):
        move = _random_move(base, rng, SPREAD, LENGTH, TURN)
        f_ext = np.zeros((len(base.reference), 6))
        f_ext[:, :3] = rng.uniform(*mass) * g
        return dataclasses.replace(move, f_ext=f_ext)

    train, test = _split(draw, draws, held_out, seed)
    return Task("unknown payload", train, test, _TRACKING, Actuator.realistic(base.arm), base.gains)


def profile(task: Task, gains: Gains, factors=(0.125, 0.25, 0.5, 0.8, 1.0, 1.25, 2.0, 4.0, 8.0), held_out: bool = False):
    """The task's loss along each of the 12 diagonal gains through ``gains``: ``(12, F)``, row ``i``
    with gain ``i`` (K then B, as ``K (6,)``, ``B (6,)``) scaled by each of ``factors`` (one batch of
    rollouts on the training scenarios, or the held-out ones). A minimum strictly inside a row, with
    worse values on both sides, is an interior optimum along that gain.

    Example:
      >>> losses = profile(task, result.gains)                              # doctest: +SKIP
      >>> interior = [0 < np.argmin(row) < len(row) - 1 for row in losses]  # doctest: +SKIP
    """
    factors = np.asarray(factors, float)
    if factors.ndim != 1 or not np.all(factors > 0):
        raise JaximpError(f"factors must be a 1-D sequence of positive scales, got {factors!r}")
    K, B, F_d = (np.asarray(a, float) for a in (gains.K, gains.B, gains.F_d))
    if K.shape != (6,) or B.shape != (6,):
        raise JaximpError("profile needs diagonal gains: K (6,) and B (6,)")
    scale = np.ones((12, factors.size, 12))
    scale[np.arange(12), :, np.arange(12)] = factors
    scale = scale.reshape(-1, 12)
    batch = Gains(K=K * scale[:, :6], B=B * scale[:, 6:], F_d=np.tile(F_d, (len(scale), 1)))
    return task.evaluate(batch, held_out=held_out).mean(axis=1).reshape(12, factors.size)


TASKS = {"free_space": free_space, "contact": contact, "collision": collision, "payload": payload}
