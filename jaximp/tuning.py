"""``tune``: impedance gains tuned through the whole closed-loop rollout, by CMA-ES (the default),
by gradient descent, or by both in turn (``method="cmaes+gradient"``).

Both search the unconstrained parameters of a parameterisation (:mod:`jaximp.param`) and score a
candidate by the objective averaged over a batch of scenarios. Every (candidate, scenario) pair is
one row of a single batch, sharded across the process's devices as :func:`jaximp.sweep` shards its
settings. CMA-ES (the ``cmaes`` package) evaluates one generation per batch; gradient descent
differentiates the batch for several starts at once, rematerialising each step in reverse mode
(``jax.checkpoint``) so memory stays bounded on long rollouts.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import math
import os
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from tqdm import tqdm

from jaximp import compile as _compile
from jaximp import devices as _devices
from jaximp import objectives, optim, rollout
from jaximp.actuator import Actuator
from jaximp.control import LAW_GAINS, Gains
from jaximp.errors import CompileWarning, GradientWarning, JaximpError
from jaximp.files import atomic_write, fingerprint, read_npz
from jaximp.objectives import Objective
from jaximp.param import Diagonal
from jaximp.result import Result
from jaximp.scenario import Scenario
from jaximp.schedule import ContactGains, GainSchedule
from jaximp.arm import payload_template, with_payload
from jaximp.engines import make_engine, with_model_params
from jaximp.scene import HARD_ONSET_DMIN, stack_walls
from jaximp.simulate import make_config, prepare_inputs, simulate


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes:
      method: ``"cmaes"``, ``"gradient"`` or ``"cmaes+gradient"``.
      gains: the best gains found (lowest loss seen).
      params: their unconstrained parameters.
      loss_history: ``(steps,)`` per step: the loss of the best start (gradient), or of the
        generation's best candidate (CMA-ES); ``(steps, starts)`` or ``(steps, population)`` in
        ``loss_history_all`` (cmaes+gradient: CMA-ES's generations, then the gradient's steps, each row
        ``starts`` wide: a generation's best ``starts`` candidates, sorted).
      grad_norm_history: ``(steps,)`` global gradient norm per step (best start); None for CMA-ES,
        NaN in a cmaes+gradient run's CMA-ES generations.
      K_history, B_history: ``(steps, 6)`` diagonals of the gains behind ``loss_history`` (of a
        :class:`jaximp.schedule.GainSchedule`, their means over the run; of
        :class:`jaximp.schedule.ContactGains`, the free-space gains').
      before, after: results of the first scenario with the initial and the tuned gains.
      steps: steps (generations) run; rollouts: rollouts run (steps x scenarios x starts or
        population).
      nonfinite_gradients: steps whose gradient had a non-finite entry (set to zero, counted here).
      rejected_steps: steps undone (over all starts) because they made the loss more than
        ``REJECT_RATIO`` times the start's best (gradient only).
      restarts: starts moved near the best start's best (gradient only: whenever the best loss
        over all starts fell by less than ``RESTART_GAIN`` over ``RESTART_AFTER`` steps).
      wall_time: seconds, compile included.
      time_history: ``(steps,)`` seconds into the run (compilation included, a resumed run's
        earlier time too) when each step's loss was known: the loss against time, and how long
        the first step waited for its compilation.

    Example:
      >>> result = tune(sc, sc.gains, steps=100)                      # doctest: +SKIP
      >>> result.gains, result.loss_history[-1], result.after.q.shape  # doctest: +SKIP
    """

    method: str
    gains: Gains
    params: object
    loss_history: np.ndarray
    loss_history_all: np.ndarray
    grad_norm_history: np.ndarray | None
    K_history: np.ndarray
    B_history: np.ndarray
    before: Result
    after: Result
    steps: int
    rollouts: int
    nonfinite_gradients: int
    rejected_steps: int
    wall_time: float
    time_history: np.ndarray
    restarts: int = 0


# Sharding a gradient batch pays only from about this many rows per device: a step's fixed cost
# (thousands of small kernels) dominates below it, and two devices then ran 0.6x the speed of one
# (benchmarks/tune_devices.py: 64 rows 0.62x, 128 rows 1.04x, 256 rows 1.31x, 1024 rows 1.50x).
_MIN_ROWS_PER_DEVICE = 64
# A step whose loss exceeds this many times the start's best is undone (see tune).
REJECT_RATIO = 1.5
# The default optimiser's initial learning rate. From gains0 (the default problem of
# benchmarks/tuning.py) 0.05 had reached a loss of 12.6 after 60 s, 0.5 reached 1.05 in 25 steps, 1.0
# and 2.0 overshot into unstable settings (undone, but slower). From the scale grid's best, closer
# to an optimum, 0.25 against 0.5 over 60 s on eleven of the benchmark's problems (README, "Tuning
# benchmark"): 7 % lower on contact with 12 gains (0.5's first step jumped out of the basin), 26 %
# on the default move with 42 parameters, within 3 % either way on the other nine. 0.125 against
# 0.25 with 42 parameters, with restarts (2026-12-23, 60 s, seeds 0 and 1, one process per run):
# the default move 0.104, 0.079 against 0.097, 0.094; contact 12.04, 12.25 against 11.90, 11.71.
DEFAULT_LR = 0.25
# Default starts from one gains0, and their spread in the unconstrained parameters: on the realistic
# plant 8 starts took 0.8 s a step against 0.7 s for one, and reached a loss of 0.67 where single
# starts ended between 1.05 and 12 (the default problem of benchmarks/tuning.py).
DEFAULT_STARTS = 8
START_SPREAD = 0.5
# When the best loss over all starts has not fallen by RESTART_GAIN (relative) for RESTART_AFTER
# steps, every start but the best starts again at a spread (START_SPREAD) around the best start's
# best parameters. Measured at equal steps from the scale grid (2026-12-22, benchmarks/tuning.py's
# problems, with against without): contact, 12 gains, 30 steps: 12.21 against 13.17 (every start
# had stopped on 13.17 after two steps); free space, 198 schedule parameters, 100 steps: 1.562
# against 1.586; free space, 12 gains, 60 steps: 1.109 against 1.101. Restarting instead each
# start that had stalled on its own (5 steps, 1e-5) reached 11.94 on contact and 1.111 in free
# space (12 gains); only this rule was run through the benchmark (README, "Tuning benchmark").
RESTART_AFTER = 5
RESTART_GAIN = 1e-4

# One object, so that the programs built on it are kept across calls (_kept).
DEFAULT_OPTIMIZER = optim.chain(optim.clip_by_global_norm(100.0), optim.adam(DEFAULT_LR))

METHODS = ("cmaes", "gradient", "cmaes+gradient")
# CMA-ES's initial step size in the parameterisation's unconstrained values, from gains0. On the
# realistic plant over 60 s (one seed), 0.5 and 1.0 ended level (0.361 and 0.361 on 12 diagonal
# gains, 0.114 and 0.113 on 42 Cholesky parameters) but 1.0 was ahead at 15 s (0.43 against 1.32).
DEFAULT_SIGMA = 1.0
# From the scale grid's best the global search is done and CMA-ES refines. Over 60 s, two seeds,
# six rows of benchmarks/tuning.py side by side (2026-12-17), 0.5 ended 0.80x of 1.0's loss on 42
# Cholesky parameters of the default move and 0.89x on contact-switched gains. From 0.5 on those
# gains (population 256) the mean drifted into the bounds' flat sigmoid tails and the step size
# grew (the candidates' spread from 0.49 to 9.5 in 20 generations), so CMA-ES's best stayed the
# first generation's. 0.15 against 0.5 (2026-12-24, 60 s, 13 row-seeds, each row's program
# compiled first): 0.79x and 0.92x on contact with contact-switched gains, 0.75x on it with a soft
# onset, 0.88x on contact with 42 parameters, 0.96x on collision with 12; 1.05x and 1.14x on the
# default move with 42, 1.03x on collision with contact-switched gains; within 1.6 % elsewhere
# (0.96x over all, geometric mean; 0.25 lay between).
GRID_SIGMA = 0.15
# method="cmaes+gradient" leaves CMA-ES after this fraction of the run at the earliest. On free
# space with 42 parameters (180 s) CMA-ES's best had levelled off by then, and the gradient took
# it lower.
GRADIENT_SWITCH = 0.5
# Beside CMA-ES the gradient step took this many times CMA-ES's first generation (which includes
# CMA-ES's own compilation) to trace and compile: 4.3-4.4 on free space with 42 parameters (first
# generation 9-10 s, the gradient's program 43-44 s later). With a time budget,
# method="cmaes+gradient" starts that compilation only if it should be done by the switch;
# otherwise it stays CMA-ES, whose generations the compilation would slow (0.55-0.7x as many,
# when it never finished).
GRADIENT_COMPILE_RATIO = 4.5
# Beside CMA-ES the gradient step traces and compiles at this nice value (the lowest priority),
# so that CMA-ES's rollouts keep the cores. method="cmaes+gradient", one seed each, at 19 against
# the default 0, back to back (2026-12-23): free space, 198 parameters, 120 s: CMA-ES's best at
# 60 s 1.673 against 1.709, final 1.557 against 1.552; the collision task, 42 parameters, 180 s:
# 45.16 against 46.88 at 60 s, 502 against 444 generations and steps, final 42.45 against 42.76.
COMPILE_NICE = 19


def default_population(n_params: int) -> int:
    """CMA-ES's candidates per generation (one batch of rollouts) for ``n_params`` parameters.

    Measured on the realistic plant over 120 s (the default problem of benchmarks/tuning.py, final
    loss per seed): on 12 gains a population of 64 stalled in a local minimum in 2 of 3 seeds (0.36, 1.72,
    1.37) and 256 in 1 of 3 (0.35, 1.30, 0.52); on 42 and 198 parameters 256 left too few
    generations (0.12, 0.10 and 3.4, against 0.090, 0.089 and 0.38, 0.41 with 64).
    """
    return 256 if n_params <= 24 else 64


# The scale grid (CMA-ES's first generation; gradient descent's starts, unless scale_grid=False)
# scales gains0's stiffnesses by one common factor and its dampings by another, over these decades:
# the search a user would run by hand, one batch. On the default problem of benchmarks/tuning.py a
# 32 x 32 grid of such scales, 13 s, had scored 0.45 where CMA-ES from gains0 ended at 1.13 after
# 120 s (experiments/tune_vs_sweep.py).
SCALE_DECADES = (-1.0, 3.0)


def _scale_grid(param, gains0: Gains, population: int) -> np.ndarray:
    """The scale grid, ``(population, P)`` flattened unconstrained parameters:
    ``gains0``, then ``K0 * a, B0 * b`` for a grid of factors ``a``, ``b`` log-spaced over
    ``SCALE_DECADES`` (about ``sqrt(population)`` each), and copies of ``gains0`` to fill up. A
    setting that the parameterisation cannot hold (below a minimum it keeps) is ``gains0`` too."""
    n_K = math.isqrt(population - 1)
    n_B = (population - 1) // n_K
    K0, B0 = (np.asarray(a, float) for a in (gains0.K, gains0.B))
    x0 = np.asarray(ravel_pytree(param.init(gains0))[0], float)
    xs = [x0]
    for a in np.logspace(*SCALE_DECADES, n_K):
        for b in np.logspace(*SCALE_DECADES, n_B):
            try:
                xs.append(np.asarray(ravel_pytree(param.init(dataclasses.replace(gains0, K=K0 * a, B=B0 * b)))[0], float))
            except JaximpError:
                xs.append(x0)
    return np.stack(xs + [x0] * (population - len(xs)))


FORMAT = "jaximp-tune-state"
FORMAT_VERSION = 4


def _save_state(path: Path, fp: str, arrays: dict) -> None:
    tag = {"format": np.array(FORMAT), "format_version": np.array(FORMAT_VERSION), "fingerprint": np.array(fp)}
    atomic_write(path, lambda f: np.savez(f, **tag, **arrays))


def _saved_times(data: dict, steps: int) -> list:
    """A state file's step times; NaN for each of its ``steps`` in files saved before they were kept."""
    return list(data["times"]) if "times" in data else [np.nan] * steps


def _load_state(path: Path, fp: str) -> dict:
    data = read_npz(path, FORMAT, FORMAT_VERSION, "tuning state")
    if str(data["fingerprint"]) != fp:
        raise JaximpError(f"{path} holds a different tuning run (other scenarios, gains, objective, method or options); "
                          "delete it or pass another save_to to start afresh")
    return data


@dataclasses.dataclass
class _RunState:
    """What :func:`tune` needs to continue a run: the optimiser's pytrees and the histories."""

    theta: object
    opt_state: object
    best_theta: object
    best_loss: np.ndarray
    losses: list = dataclasses.field(default_factory=list)
    norms: list = dataclasses.field(default_factory=list)
    Ks: list = dataclasses.field(default_factory=list)
    Bs: list = dataclasses.field(default_factory=list)
    nonfinite: int = 0
    since_best: int = 0
    elapsed: float = 0.0
    scale: np.ndarray | None = None
    rejected: int = 0
    stalled: int = 0  # steps since the best loss over all starts last fell by RESTART_GAIN
    restarts: int = 0
    times: list = dataclasses.field(default_factory=list)  # elapsed s at each step

    TREES = ("theta", "opt_state", "best_theta")
    HISTORIES = ("losses", "norms", "Ks", "Bs")

    def save(self, path: Path, fp: str) -> None:
        arrays = {"best_loss": self.best_loss, "nonfinite": np.array(self.nonfinite),
                  "since_best": np.array(self.since_best), "elapsed": np.array(self.elapsed), "scale": self.scale,
                  "rejected": np.array(self.rejected), "stalled": np.array(self.stalled), "restarts": np.array(self.restarts),
                  "times": np.array(self.times, float)}
        for name in self.TREES:
            for i, leaf in enumerate(jax.tree_util.tree_leaves(getattr(self, name))):
                arrays[f"{name}_{i}"] = np.asarray(leaf)
        for name in self.HISTORIES:
            arrays[name] = np.stack(getattr(self, name))
        _save_state(path, fp, arrays)

    @classmethod
    def load(cls, path: Path, fp: str, template: "_RunState") -> "_RunState":
        """The saved state, its pytrees rebuilt on the structure (and dtype) of ``template``'s."""
        data = _load_state(path, fp)
        trees = {}
        for name in cls.TREES:
            leaves, treedef = jax.tree_util.tree_flatten(getattr(template, name))
            saved = [data.get(f"{name}_{i}") for i in range(len(leaves))]
            if any(s is None or s.shape != np.shape(leaf) for s, leaf in zip(saved, leaves)) or f"{name}_{len(leaves)}" in data:
                raise JaximpError(f"{path} was written with another optimiser or parameterisation; resume with the same ones")
            trees[name] = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(s, jnp.result_type(leaf)) for s, leaf in zip(saved, leaves)])
        histories = {name: list(data[name]) for name in cls.HISTORIES}
        return cls(**trees, best_loss=data["best_loss"], **histories, nonfinite=int(data["nonfinite"]),
                   since_best=int(data["since_best"]), elapsed=float(data["elapsed"]), scale=data["scale"],
                   rejected=int(data["rejected"]), stalled=int(data.get("stalled", 0)),
                   restarts=int(data.get("restarts", 0)), times=_saved_times(data, len(histories["losses"])))


def _stack_scenarios(scenarios: Sequence[Scenario], dt):
    """Scenario inputs stacked on a leading axis, and the model parameters that differ between
    scenarios (``{"payload": (N,), "scene": [(N, 3), (N, 2), (N, 3)]}``; empty when none do)."""
    arm, wall = scenarios[0].arm, scenarios[0].wall
    lengths = {len(s.reference) for s in scenarios}
    if len(lengths) != 1:
        raise JaximpError(f"all scenarios must have the same number of samples, got {sorted(lengths)}")
    if any(s.arm is not arm for s in scenarios):
        raise JaximpError("all scenarios must share one arm (vary the load with Scenario.payload)")
    if any((s.wall is None) != (wall is None) for s in scenarios):
        raise JaximpError("either every scenario has a wall or none has")
    model = {}
    payloads = np.array([float(s.payload) for s in scenarios])
    if not np.all(np.isfinite(payloads) & (payloads >= 0)):
        raise JaximpError(f"Scenario.payload must be a mass >= 0 (kg), got {payloads.tolist()}")
    if np.any(payloads > 0):
        arm, model["payload"] = payload_template(arm), payloads
    if wall is not None and any(s.wall != wall for s in scenarios):
        wall, *model["scene"] = stack_walls(s.wall for s in scenarios)
    prepared = [prepare_inputs(arm, s.reference, s.q0, None, s.f_ext, dt) for s in scenarios]
    refs = tuple(jnp.stack([p[0][i] for p in prepared]) for i in range(5))
    q0 = jnp.stack([p[1] for p in prepared])
    dq0 = jnp.stack([p[2] for p in prepared])
    f_ext = jnp.stack([p[3] for p in prepared])
    return arm, wall, refs, q0, dq0, f_ext, prepared[0][4], model


def _scenario_list(scenarios, verb: str) -> list:
    scenarios = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    if not scenarios:
        raise JaximpError(f"{verb} needs at least one scenario")
    return scenarios


def _objective(objective, scenarios) -> Objective:
    """``objective``, checked, or the default for these scenarios (see :func:`tune`)."""
    if objective is None:
        return objectives.DEFAULT_CONTACT if any(s.wall is not None for s in scenarios) else objectives.DEFAULT
    if not isinstance(objective, Objective):
        raise JaximpError(f"objective must be a jaximp.objectives.Objective, got {type(objective).__name__}")
    return objective


def _setup(scenarios, law, actuator, law_config, dt, substeps):
    """What a batch of rollouts over the scenarios needs: ``(config, arm, engine, row inputs, dt)``
    with the row inputs ``(refs, q0, dq0, f_ext, model params)`` stacked per scenario."""
    config = make_config(law=law, actuator=actuator, law_config=law_config, scene_=scenarios[0].wall, substeps=substeps)
    arm, wall, refs, q0, dq0, f_ext, dt, model = _stack_scenarios(scenarios, dt)
    model = jax.tree_util.tree_map(lambda a: jnp.asarray(a, q0.dtype), model)
    engine = make_engine(arm, config.physics_step(dt), wall, config.engine)
    return config, arm, engine, (refs, q0, dq0, f_ext, model), dt


def _kept(build):
    """``build(*key)``, kept for the next call with an equal key (the last few): a jitted program
    built afresh is traced and compiled afresh, and ``tune`` called again on the same problem (a
    notebook's next cell, another seed) paid that again (benchmarks/tune_again.py: the gradient's
    second call took 64 s, 4.8 s with its program kept). A key that cannot be hashed (a
    parameterisation or optimiser of the user's holding arrays) builds afresh."""
    kept = functools.lru_cache(maxsize=8)(build)

    @functools.wraps(build)
    def get(*key):
        try:
            hash(key)
        except TypeError:
            return build(*key)
        return kept(*key)

    return get


@dataclasses.dataclass(frozen=True)
class _RowLoss:
    """``loss(theta, F_d, row)``: the objective of one (candidate, scenario) row (see
    :func:`_row_objective`) for a candidate's unconstrained parameters ``theta``; hashable, so that
    the programs built on it are kept (:func:`_kept`)."""

    engine: object
    config: object
    objective: Objective
    param: object
    checkpoint: bool
    truncation: int | None

    def __call__(self, th, F_d, row):
        return _row_objective(self.engine, self.config, self.objective, row, self.param.gains(th, F_d),
                              checkpoint=self.checkpoint, truncation=self.truncation)


def _row_objective(engine, config, objective, row, gains, **options):
    """The objective of one (gains, scenario) row: ``row = (reference, q0, dq0, f_ext, model
    params)`` of its scenario; ``options`` go to :func:`jaximp.rollout.rollout`."""
    ref, q, dq, f, params = row
    return objective(rollout.rollout(with_model_params(engine, params), config, ref, gains, q, dq, f, **options), gains.F_d)


def _rows(candidates: int, n_scenarios: int, row_inputs, devices, min_rows_per_device: int, dtype):
    """Rows for ``candidates`` x the scenarios, padded to a multiple of the device count with
    copies of row 0 at weight 0: ``(n_devices, rows_per_device, candidate_of_row, weight,
    inputs)``; a candidate's loss is the weighted sum of its rows'."""
    n_rows = candidates * n_scenarios
    n_dev = _devices.count(devices)
    if devices is None and n_rows < min_rows_per_device * n_dev:
        n_dev = 1
    per_device = -(-n_rows // n_dev)
    row = np.arange(per_device * n_dev)
    weight = jnp.asarray(np.where(row < n_rows, 1.0 / n_scenarios, 0.0), dtype)
    row = np.where(row < n_rows, row, 0)
    inputs = jax.tree_util.tree_map(lambda a: a[row % n_scenarios], row_inputs)
    return n_dev, per_device, row // n_scenarios, weight, inputs


def decay(steps_done: int, steps: int, elapsed: float = 0.0, compiled: float | None = None,
          time_budget: float | None = None) -> float:
    """The default optimiser's step multiplier: a cosine from 1 to 5 % over the run, as far along
    as its ``steps`` or as the time its budget left once the step was compiled (``compiled`` s
    into the run, ``elapsed`` now), whichever is further. With a budget the step so shrinks by
    the budget's end however many steps fit; a schedule over ``steps`` alone stayed at its start
    (on the contact task the best loss then stalled for the last 20 s of 60)."""
    done = steps_done / steps
    if time_budget is not None and compiled is not None and compiled < time_budget:
        done = max(done, (elapsed - compiled) / (time_budget - compiled))
    return float(optim.cosine(1.0, 1.0, 0.05)(done))


@dataclasses.dataclass(frozen=True)
class _Problem:
    """What both tuners share: the batched loss of candidates' unconstrained parameters, and the
    run's bookkeeping (progress, stopping, saving)."""

    param: object
    F_d: jax.Array
    row_loss: _RowLoss
    row_inputs: tuple  # per scenario, stacked on axis 0
    n_scenarios: int
    dtype: object
    devices: int | None
    steps: int
    time_budget: float | None
    patience: int | None
    min_improvement: float
    progress: bool
    report: object
    save_to: Path | None
    save_every: int
    fingerprint: str | None

    def rows(self, candidates: int, min_rows_per_device: int):
        return _rows(candidates, self.n_scenarios, self.row_inputs, self.devices, min_rows_per_device, self.dtype)

    @property
    def resuming(self) -> bool:
        """Whether a saved run is there to continue (its parameters and histories then come from it)."""
        return self.save_to is not None and self.save_to.exists()

    def bar(self, done: int):
        return tqdm(total=self.steps, initial=done, desc="tune", unit="step", disable=not self.progress, file=sys.stderr)

    def done(self, steps_done: int, since_best: int, elapsed: float) -> bool:
        """Whether to stop before the next step: no improvement for ``patience`` steps, or the
        time budget spent (choosing the starts may spend it: one step is always made)."""
        if steps_done == 0:
            return False
        stalled = bool(self.patience) and since_best >= self.patience
        return stalled or (self.time_budget is not None and elapsed >= self.time_budget)


def _diagonals(gains):
    """``(K, B)`` diagonals ``(..., 6)``: of a schedule their means over the run, of contact
    gains the free-space gains' (traceable: the gradient step returns them)."""
    gains = gains.free if isinstance(gains, ContactGains) else gains
    K, B = jnp.asarray(gains.K), jnp.asarray(gains.B)
    if isinstance(gains, GainSchedule):
        return K.mean(axis=-2), B.mean(axis=-2)
    diagonal = lambda a: jnp.diagonal(a, axis1=-2, axis2=-1) if a.shape[-2:] == (6, 6) else a  # noqa: E731
    return diagonal(K), diagonal(B)


def _checked(gains):
    """The gains rebuilt through their constructors, which validate them."""
    if isinstance(gains, ContactGains):
        return ContactGains(free=_checked(gains.free), contact=_checked(gains.contact), threshold=float(gains.threshold),
                            width=float(gains.width))
    return dataclasses.replace(gains)


def _descent_step(problem: _Problem, optimizer, starts: int):
    """``(step, inputs)``: the jitted multi-start update ``step(theta, opt_state, scale, inputs) ->
    (theta, opt_state, loss, grad norm, finite, (K, B))`` (one entry per start; the loss and the
    gains' diagonals, :func:`_diagonals`, are those of the parameters before the update) and its
    inputs."""
    n_dev, _, row_start, weight, inputs = problem.rows(starts, _MIN_ROWS_PER_DEVICE)
    return _descent_program(problem.row_loss, optimizer, starts, n_dev), (problem.F_d, jnp.asarray(row_start), weight, inputs)


@_kept
def _descent_program(row_loss: _RowLoss, optimizer, starts: int, n_dev: int):
    """:func:`_descent_step`'s program for rows sharded over ``n_dev`` devices."""

    def descent_step(th, state, scale, inputs):
        F_d, row_start, weight, row_inputs = inputs
        staged = _compile.stage_derivatives_for(len(weight) // n_dev)

        def one_row(th, row, w, F_d):
            return w * row_loss(th, F_d, row)

        # Observations paired only with staged derivatives: with plain ones (up to 47 rows) the
        # paired step ran slower (README, "One observation for the true and the measured state").
        rows = _devices.shard_batch(jax.vmap(one_row, in_axes=(0, 0, 0, None)), n_dev, (0, 0, 0, None), paired=staged)

        # The gradient of the rows' summed loss is each start's (the rows are independent). Taken
        # outside the rows' vmap, the rollout's loop is batched once, its reverse never: batching
        # the reverse loop ran JAX's fixpoint over the whole reverse step twice (2.6 s extra).
        def total(th):
            values = rows(jax.tree_util.tree_map(lambda a: a[row_start], th), row_inputs, weight, F_d)
            return jnp.sum(values), values

        with _compile.staged_derivatives(staged):
            (_, values), grads = jax.value_and_grad(total, has_aux=True)(th)
        loss = jax.ops.segment_sum(values, row_start, starts)

        def apply(th, state, scale, grads):
            finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads)]))
            grads = jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads)
            updates, state = optimizer.update(grads, state, th)
            updates = jax.tree_util.tree_map(lambda u: scale * u, updates)
            return optim.apply_updates(th, updates), state, optim.global_norm(grads), finite

        # The gains' diagonals for the histories, here rather than op by op on the host, where
        # the first step compiled each operation of the parameterisation (1.8 s for a schedule).
        diagonals = _diagonals(jax.vmap(lambda t: row_loss.param.gains(t, F_d))(th))
        th, state, norm, finite = jax.vmap(apply)(th, state, scale, grads)
        return th, state, loss, norm, finite, diagonals

    return _compile.jit(descent_step)


COMPILE_THREAD = "jaximp-gradient-compile"  # the name of the thread that _compiled_in_background starts


def _repeated(theta0, starts: int, dtype):
    """``starts`` copies of one candidate's parameters on a leading axis: the shapes to compile the
    gradient step for before its starts are known."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(np.repeat(np.asarray(a)[None], starts, 0), dtype), theta0)


def _lower_priority():
    """Give the calling thread the lowest CPU priority (``COMPILE_NICE``), where a thread has its
    own (Linux); elsewhere leave it."""
    if sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), COMPILE_NICE)
        except OSError:
            pass


def _compiled_in_background(problem: _Problem, theta, optimizer, starts: int,
                            traced: threading.Event | None = None, yielding: bool = False) -> concurrent.futures.Future:
    """The gradient step (:func:`_descent_step`) for ``theta``'s shapes, traced and compiled on a
    thread of its own, so that other work goes on meanwhile: beside a sweep loop on this 2-core
    machine the sweeps kept their pace and the compilation took 1.5x as long (9 s of tracing, 32 s
    in all, against 21 s alone). ``traced``, if given, is set once the trace is done (or failed):
    XLA's compilation releases Python's lock, the trace holds it. A run that ends first leaves
    the thread to finish (XLA's compilation cannot be stopped; the interpreter waits for it at
    exit). ``yielding``: trace and compile at the lowest CPU priority (:func:`_lower_priority`),
    so that the work beside it keeps its pace."""
    future = concurrent.futures.Future()
    traced = threading.Event() if traced is None else traced

    def build():
        if yielding:
            _lower_priority()
        try:
            step, inputs = _descent_step(problem, optimizer, starts)
            scale = jnp.ones(starts, problem.dtype)
            try:
                # Kept by JAX for the next call with the same program (tune called again).
                lowered = step.lower(theta, jax.vmap(optimizer.init)(theta), scale, inputs)
            finally:
                traced.set()
            future.set_result((lowered.compile(), inputs))
        except BaseException as error:  # noqa: BLE001  (raised again by future.result())
            traced.set()  # a failure before the trace (building the step)
            future.set_exception(error)

    threading.Thread(target=build, name=COMPILE_THREAD).start()
    return future


def _descend(problem: _Problem, theta, optimizer, starts: int, elapsed: float, scheduled: bool, seed: int, step=None):
    """Multi-start gradient descent with restarts, ``elapsed`` s into the run (choosing the
    starts); returns the winner's parameters and the histories. ``scheduled``: scale the updates
    by :func:`decay` (the default optimiser's schedule). ``seed``: of the restarts' draws.
    ``step``: ``(step, inputs)`` of :func:`_descent_step`, compiled already, or None to make it
    here."""
    step_fn, inputs = _descent_step(problem, optimizer, starts) if step is None else step
    # The step's state goes in on the host, as in the first call: a sharded step's outputs sit on
    # both devices, and passing them back in made jit compile the step again (55 s at 128 rows).
    host = lambda tree: jax.tree_util.tree_map(np.asarray, tree)  # noqa: E731
    fresh_state = host(jax.vmap(optimizer.init)(theta))  # also a restarted start's
    run = _RunState(theta=theta, opt_state=fresh_state, best_theta=theta, best_loss=np.full(starts, np.inf),
                    scale=np.ones(starts), elapsed=elapsed)
    if problem.resuming:
        run = _RunState.load(problem.save_to, problem.fingerprint, run)
    started = time.perf_counter() - run.elapsed
    bar = problem.bar(len(run.losses))
    compiled = None  # when this call's first step returned
    for k in range(len(run.losses), problem.steps):
        if problem.done(k, run.since_best, run.elapsed):
            break
        current = host(run.theta)
        scale = run.scale * (decay(k, problem.steps, run.elapsed, compiled, problem.time_budget) if scheduled else 1.0)
        theta, run.opt_state, loss, norm, finite, (K_now, B_now) = step_fn(current, host(run.opt_state), np.asarray(scale, problem.dtype), inputs)
        theta, loss, norm, finite = host(theta), np.asarray(loss), np.asarray(norm), np.asarray(finite)
        run.nonfinite += int((~finite).sum())
        # The loss returned belongs to the parameters before this update.
        # Against the best over all starts: a restarted start's own best starts again.
        best_before = run.best_loss.min()
        run.since_best = 0 if loss.min() < best_before * (1 - problem.min_improvement) else run.since_best + 1
        better = loss < run.best_loss
        # On the host, as the bookkeeping below: each jnp operation here compiled on the first step.
        run.best_theta = jax.tree_util.tree_map(lambda b, c: np.where(better.reshape((-1,) + (1,) * (c.ndim - 1)), c, b), run.best_theta, current)
        # A step that made the loss much worse (an unstable setting, a diverged run) is undone:
        # that start goes back to its best parameters and tries again with half the step (the
        # optimiser's state goes on, its schedule too); steps that improve grow it back, so a
        # learning rate that is too large costs a few halvings instead of the run.
        bad = ~(loss <= REJECT_RATIO * run.best_loss) & np.isfinite(run.best_loss)
        if bad.any():
            run.rejected += int(bad.sum())
            back = lambda b, c: np.where(bad.reshape((-1,) + (1,) * (c.ndim - 1)), b, c)  # noqa: E731
            theta = jax.tree_util.tree_map(back, run.best_theta, theta)
        run.theta = theta
        run.scale = np.where(bad, run.scale * 0.5, np.where(better, np.minimum(1.0, run.scale * 1.25), run.scale))
        run.stalled = 0 if loss.min() < best_before * (1 - RESTART_GAIN) else run.stalled + 1
        run.best_loss = np.minimum(run.best_loss, loss)
        if run.stalled >= RESTART_AFTER and starts > 1:
            restart = np.arange(starts) != np.argmin(run.best_loss)
            run.theta, run.opt_state = _restarted(restart, run, fresh_state, np.random.default_rng(None if seed is None else (seed, k)))
            run.best_loss = np.where(restart, np.inf, run.best_loss)
            run.scale = np.where(restart, 1.0, run.scale)
            run.stalled = 0
            run.restarts += int(restart.sum())
        run.losses.append(loss)
        run.norms.append(norm)
        run.Ks.append(np.asarray(K_now))
        run.Bs.append(np.asarray(B_now))
        run.elapsed = time.perf_counter() - started
        run.times.append(run.elapsed)
        compiled = run.elapsed if compiled is None else compiled
        if problem.save_to is not None and (k + 1) % problem.save_every == 0:
            run.save(problem.save_to, problem.fingerprint)
        bar.set_postfix(loss=f"{loss.min():.4g}", best=f"{run.best_loss.min():.4g}", grad=f"{norm[np.argmin(loss)]:.3g}", refresh=False)
        bar.update()
        problem.report(k + 1, problem.steps, float(run.best_loss.min()))
    bar.close()
    run.elapsed = time.perf_counter() - started
    if problem.save_to is not None:
        run.save(problem.save_to, problem.fingerprint)
    winner = int(np.argmin(run.best_loss))
    losses = np.stack(run.losses)
    return dict(winner=winner, params=jax.tree_util.tree_map(lambda a: np.asarray(a[winner]), run.best_theta),
                loss_history=losses[:, winner], loss_history_all=losses, grad_norm_history=np.stack(run.norms)[:, winner],
                K_history=np.stack(run.Ks)[:, winner], B_history=np.stack(run.Bs)[:, winner],
                nonfinite_gradients=run.nonfinite, rejected_steps=run.rejected, restarts=run.restarts, wall_time=run.elapsed,
                time_history=np.array(run.times, float))


def _restarted(restart, run: _RunState, fresh_state, rng):
    """``(theta, opt_state)`` with the starts where ``restart`` is True moved to a spread around
    the best start's best parameters, their optimiser state ``fresh_state``'s (on the host): when
    every start has stopped in a local minimum or on a kink of the loss, new draws near the best
    are the basin hopping that CMA-ES's samples do."""
    best = int(np.argmin(run.best_loss))
    where = lambda new, old: np.where(restart.reshape((-1,) + (1,) * (np.ndim(old) - 1)), new, old)  # noqa: E731
    theta = jax.tree_util.tree_map(lambda b, t: where(b[best] + START_SPREAD * rng.normal(size=t.shape).astype(t.dtype), t),
                                   run.best_theta, run.theta)
    opt_state = jax.tree_util.tree_map(lambda f, o: where(f, o), fresh_state, run.opt_state)
    return theta, opt_state


def _batch_loss(problem: _Problem, theta0, n: int):
    """``(loss, x0, unravel)``: ``loss(xs)`` is the loss of ``n`` candidates' flattened
    unconstrained parameters ``(n, P)`` (their mean over the scenarios, ``(n,)``, one sharded batch
    of forward rollouts); ``x0`` and ``unravel`` flatten and rebuild ``theta0``."""
    theta0 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, problem.dtype), theta0)
    x0, unravel = ravel_pytree(theta0)
    n_dev, _, row_candidate, weight, inputs = problem.rows(n, 1)
    leaves, treedef = jax.tree_util.tree_flatten(theta0)
    evaluate = _batch_loss_program(problem.row_loss, n, n_dev, treedef, tuple((a.shape, a.dtype) for a in leaves))
    inputs = (problem.F_d, jnp.asarray(row_candidate), weight, inputs)
    return lambda xs: np.asarray(evaluate(jnp.asarray(xs, problem.dtype), inputs), float), x0, unravel


@_kept
def _batch_loss_program(row_loss: _RowLoss, n: int, n_dev: int, treedef, leaves: tuple):
    """:func:`_batch_loss`'s program, for parameters of the structure ``treedef`` with ``leaves``
    ``((shape, dtype), ...)``."""
    _, unravel = ravel_pytree(jax.tree_util.tree_unflatten(treedef, [np.zeros(shape, dtype) for shape, dtype in leaves]))
    rows = _devices.shard_batch(jax.vmap(lambda th, row, w, F_d: w * row_loss(th, F_d, row), in_axes=(0, 0, 0, None)), n_dev,
                                (0, 0, 0, None))

    def evaluate(xs, inputs):
        F_d, row_candidate, weight, row_inputs = inputs
        values = rows(jax.vmap(unravel)(xs[row_candidate]), row_inputs, weight, F_d)
        return jax.ops.segment_sum(values, row_candidate, n)

    return _compile.jit(evaluate)


def _evolve(problem: _Problem, theta0, population: int, sigma: float, seed: int, first, until=None):
    """CMA-ES on the flattened unconstrained parameters, one generation per batch of rollouts. The
    first generation is ``first`` ``(population, P)`` when given (:func:`_scale_grid`), and CMA-ES
    starts from its best; otherwise from ``theta0``. ``until(generations done, elapsed s)``, if
    given, ends the run before a generation when it says True (one generation is always made)."""
    from cmaes import CMA

    evaluate, x0, unravel = _batch_loss(problem, theta0, population)
    ranked = lambda values: np.where(np.isfinite(values), values, np.finfo(float).max)  # noqa: E731
    new_cma = lambda mean: CMA(mean=np.asarray(mean, float), sigma=sigma, population_size=population, seed=seed)  # noqa: E731
    es = None if first is not None else new_cma(x0)

    def candidates():
        return first if es is None else np.array([es.ask() for _ in range(population)])

    def tell(xs, values):
        nonlocal es
        # A non-finite loss (a run the objective could not score) ranks last.
        if es is None:
            es = new_cma(xs[np.argmin(ranked(values))])
        else:
            es.tell(list(zip(xs, ranked(values))))

    xs_all, values_all, times, elapsed = [], [], [], 0.0
    if problem.resuming:
        data = _load_state(problem.save_to, problem.fingerprint)
        # cmaes draws every candidate from its seeded generator, so asking again and telling the
        # saved values rebuilds its state exactly, without a rollout.
        for xs, values in zip(data["candidates"], data["values"]):
            if not np.allclose(candidates(), xs, rtol=1e-6, atol=1e-9):
                raise JaximpError(f"{problem.save_to} cannot be replayed by this version of cmaes; delete it to start afresh")
            tell(xs, values)
            xs_all.append(xs)
            values_all.append(values)
        elapsed = float(data["elapsed"])
        times = _saved_times(data, len(values_all))

    def save():
        _save_state(problem.save_to, problem.fingerprint, {"candidates": np.array(xs_all).reshape(-1, population, x0.size),
                                                           "values": np.array(values_all).reshape(-1, population),
                                                           "elapsed": np.array(elapsed), "times": np.array(times, float)})

    def track(best_loss, since_best, values):
        since_best = 0 if values.min() < best_loss * (1 - problem.min_improvement) else since_best + 1
        return min(best_loss, float(values.min())), since_best

    # The best loss and the generations since it improved follow from the scores (resumed ones too).
    best_loss, since_best = np.inf, 0
    for values in values_all:
        best_loss, since_best = track(best_loss, since_best, values)
    started = time.perf_counter() - elapsed
    bar = problem.bar(len(values_all))
    for k in range(len(values_all), problem.steps):
        if problem.done(k, since_best, elapsed) or (k and until is not None and until(k, elapsed)):
            break
        xs = candidates()
        values = evaluate(xs)
        tell(xs, values)
        best_loss, since_best = track(best_loss, since_best, values)
        xs_all.append(xs)
        values_all.append(values)
        elapsed = time.perf_counter() - started
        times.append(elapsed)
        if problem.save_to is not None and (k + 1) % problem.save_every == 0:
            save()
        bar.set_postfix(loss=f"{values.min():.4g}", best=f"{best_loss:.4g}", refresh=False)
        bar.update()
        problem.report(k + 1, problem.steps, best_loss)
    bar.close()
    elapsed = time.perf_counter() - started
    if problem.save_to is not None:
        save()
    losses, candidates = np.array(values_all), np.array(xs_all)
    leader = np.argmin(losses, axis=1)
    gen_best = candidates[np.arange(len(leader)), leader]
    gains = jax.vmap(lambda x: problem.param.gains(unravel(x), problem.F_d))(jnp.asarray(gen_best, problem.dtype))
    K_history, B_history = map(np.asarray, _diagonals(gains))
    winner = np.unravel_index(np.argmin(losses), losses.shape)
    params = jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(candidates[winner], problem.dtype)))
    return dict(winner=0, params=params, loss_history=losses[np.arange(len(leader)), leader], loss_history_all=losses,
                grad_norm_history=None, K_history=K_history, B_history=B_history, nonfinite_gradients=0,
                rejected_steps=0, wall_time=elapsed, time_history=np.array(times, float), candidates=candidates, unravel=unravel)


def _best_distinct(xs, values, n: int) -> np.ndarray:
    """Indices of the ``n`` best distinct rows of ``xs (N, P)`` by ``values (N,)``, best first
    (non-finite values last)."""
    distinct = np.unique(xs, axis=0, return_index=True)[1]
    return distinct[np.argsort(np.where(np.isfinite(values), values, np.inf)[distinct], kind="stable")][:n]


def _cmaes_then_gradient(problem: _Problem, theta0, population: int, sigma: float, seed: int, first, optimizer,
                         starts: int, scheduled: bool):
    """CMA-ES (:func:`_evolve`) while the gradient step compiles on another thread, then, once it
    is compiled and ``GRADIENT_SWITCH`` of the steps or time budget is spent (or CMA-ES stalls),
    multi-start gradient descent (:func:`_descend`) from the ``starts`` best distinct candidates
    CMA-ES scored, for the steps and time left. With a time budget the compilation starts only if
    it should be done by the switch (``GRADIENT_COMPILE_RATIO``); otherwise the run stays CMA-ES
    unless CMA-ES stalls. Returns :func:`_descend`'s dict over both phases (``generations``: how
    many steps were CMA-ES's)."""
    template = _repeated(theta0, starts, problem.dtype)
    pending = []
    # CMA-ES's generations are saved in save_to, the gradient's steps beside it; a gradient file
    # without its CMA-ES file is left from an older run.
    gradient_file = None if problem.save_to is None else problem.save_to.with_name(problem.save_to.stem + ".gradient.npz")
    descending = problem.resuming and gradient_file.exists()
    if gradient_file is not None and not problem.resuming:
        gradient_file.unlink(missing_ok=True)

    started, judged = time.perf_counter(), {}

    def compiled():
        # Started after the first generation, so that CMA-ES's own compilation (and its first
        # result) does not share the machine with it.
        if not pending:
            pending.append(_compiled_in_background(problem, template, optimizer, starts, yielding=True))
        return pending[0]

    def worth_compiling(elapsed):
        # Judged once, from this process's first generation: would the compilation be done by
        # the switch? (A resumed run's first call comes before that generation.)
        if problem.time_budget is None or pending:
            return True
        if "verdict" not in judged:
            if problem.resuming and "waited" not in judged:
                judged["waited"] = True
                return False
            first = time.perf_counter() - started
            judged["verdict"] = elapsed + GRADIENT_COMPILE_RATIO * first <= GRADIENT_SWITCH * problem.time_budget
        return judged["verdict"]

    def switch(generations, elapsed):
        # Half the run at least to CMA-ES, so that the switch does not hang on how fast the
        # gradient compiled (from JAX's persistent cache: at once).
        if descending:  # the saved run had switched: only replay CMA-ES
            return True
        if not worth_compiling(elapsed):
            return False
        spent = max(generations / problem.steps, elapsed / problem.time_budget if problem.time_budget else 0.0)
        return compiled().done() and spent >= GRADIENT_SWITCH

    found = _evolve(problem, theta0, population, sigma, seed, first, until=switch)
    candidates, unravel = found.pop("candidates"), found.pop("unravel")
    generations = len(found["loss_history"])
    elapsed = found["wall_time"]  # a resumed run's earlier time included
    values = found["loss_history_all"]
    # The best starts of each generation, so that both phases have one row per start.
    top = np.sort(values, axis=1)[:, :starts]
    top = np.pad(top, ((0, 0), (0, starts - top.shape[1])), constant_values=np.nan)
    found.update(loss_history_all=top, grad_norm_history=np.full(generations, np.nan), generations=generations)
    if generations >= problem.steps or (problem.time_budget is not None and elapsed >= problem.time_budget):
        return found
    flat, xs = values.reshape(-1), candidates.reshape(-1, candidates.shape[-1])
    best = np.resize(_best_distinct(xs, flat, starts), starts)  # fewer distinct candidates than starts: some start twice
    theta = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[unravel(jnp.asarray(xs[i], problem.dtype)) for i in best])
    found_best = float(np.min(np.where(np.isfinite(flat), flat, np.inf)))
    rest = dataclasses.replace(problem, steps=problem.steps - generations, save_to=gradient_file,
                               report=lambda step, total, best: problem.report(generations + step, problem.steps, min(best, found_best)))
    refined = _descend(rest, theta, optimizer, starts, elapsed, scheduled, seed, step=compiled().result())
    merged = {k: np.concatenate([found[k], refined[k]]) for k in
              ("loss_history", "loss_history_all", "grad_norm_history", "K_history", "B_history", "time_history")}
    better = float(np.min(refined["loss_history_all"])) < found_best
    return dict(refined, **merged, winner=0, params=refined["params"] if better else found["params"], generations=generations)


def tune(
    scenarios: Sequence[Scenario] | Scenario,
    gains0: Gains,
    *,
    method: str = "cmaes",
    objective: Objective | None = None,
    steps: int = 100,
    time_budget: float | None = None,
    param=None,
    population: int | None = None,
    sigma: float | None = None,
    scale_grid: bool | None = None,
    optimizer: optim.GradientTransformation | None = None,
    starts: int | None = None,
    law: str = "jt",
    actuator: Actuator | None = None,
    law_config=None,
    dt: float | None = None,
    checkpoint: bool = True,
    truncation: int | None = None,
    patience: int | None = None,
    min_improvement: float = 1e-4,
    progress=None,
    save_to=None,
    save_every: int = 10,
    devices: int | None = None,
    substeps: int = 1,
    seed: int = 0,
) -> TuneResult:
    """Tune impedance gains through the rollout, by CMA-ES (default) or by gradient descent.

    The default is the method that measured best under equal wall-clock budgets (README,
    "Tuning benchmark", 60 s, both methods from the same scale grid): CMA-ES through batched
    rollouts, its first generation a grid of common stiffness and damping scales, ended lowest
    on 10 of 13 problems (gradient descent, with restarts, ended 1.01-1.05x above it on four of
    the five with 12 gains, 1.12x on contact with contact-switched gains, 1.00-1.42x on the three
    with 42 parameters and 1.03-1.05x on two of the three with 198); gradient descent was 4 % and
    6 % lower on the collision task with 12 and with contact-switched gains and 6 % in free space
    with 198 variable-impedance parameters, and its gains scored 15-16 % lower than CMA-ES's on
    held-out collision draws. CMA-ES also starts sooner (less to compile). On the contact task with a soft onset
    (:data:`jaximp.scene.SOFT_ONSET_SOLIMP`) gradient descent ended level with CMA-ES on 12 gains,
    3 % lower on contact-switched ones and 6 % lower on 198 variable-impedance parameters, 1.19x
    behind on 42 (README, "Tuning on a soft table").

    Args:
      scenarios: one or several :class:`jaximp.scenario.Scenario` sharing an arm and scene (their
        references must have equal length); the loss is their mean, so the gains are robust
        across them.
      gains0: initial gains (CMA-ES's initial mean). For ``method="gradient"`` a leading batch
        axis ``(S, 6)`` runs ``S`` starts at once and the best is returned.
      method: ``"cmaes"``: CMA-ES (the ``cmaes`` package) on the parameterisation's unconstrained
        values, each generation of ``population`` candidates one batch of rollouts, no
        derivatives; ``"gradient"``: multi-start gradient descent through the rollout;
        ``"cmaes+gradient"``: CMA-ES from the scale grid while the gradient step compiles on another
        thread (at the lowest CPU priority, ``COMPILE_NICE``), then, from half the steps or budget
        on, gradient descent from the ``starts`` best distinct candidates CMA-ES scored (its other
        options as for each; ``save_to`` keeps the gradient's steps in a second file beside it,
        ``<name>.gradient.npz``). With a
        ``time_budget`` the gradient is compiled only if it should be ready by the switch
        (``GRADIENT_COMPILE_RATIO``); otherwise the run stays CMA-ES. Measured against the
        default (README, "Tuning benchmark"): level at 60 s, where it stayed CMA-ES on this 2-core
        machine, and on 12 gains at 180 s; at 180 s in free space 0.3 % higher on 42 parameters
        and 1.5 % lower on 198, where CMA-ES stalls (the gradient alone: 2.2 % lower); 1.10x and
        1.07x higher on contact with 42 and 198 parameters, where CMA-ES was still improving when
        it switched, and 1.05x on the collision task with 42.
      objective: :class:`jaximp.objectives.Objective`; by default :data:`jaximp.objectives.DEFAULT`,
        RMS position error in mm plus RMS orientation error in deg plus 10 x the torque-limit
        penalty (on position alone the wrist goes limp), and where a scenario has a wall
        :data:`jaximp.objectives.DEFAULT_CONTACT`, which adds the contact force's RMS error in N.
      steps: generations (CMA-ES) or update steps (gradient), or both together (cmaes+gradient).
      time_budget: stop after the step during which this many seconds of tuning had passed
        (compilation included; a resumed run counts its earlier time), or at ``steps``, whichever
        comes first. The default optimiser's decay then ends with the budget (give a large
        ``steps``). The before/after runs of the result come after it.
      param: parameterisation (:mod:`jaximp.param`), default :class:`jaximp.param.Diagonal`.
      population, sigma: CMA-ES's candidates per generation (default
        :func:`default_population`: 256 up to 24 parameters, else 64) and initial step size in
        the unconstrained values (default ``GRID_SIGMA``, 0.15, from the scale grid's best;
        ``DEFAULT_SIGMA``, 1.0, from ``gains0`` with ``scale_grid=False``).
      scale_grid: start from a grid of common scales of ``gains0`` (default: unless ``gains0``
        holds a batch of starts): ``gains0``, and ``gains0`` with every stiffness scaled by one
        factor and every damping by another, each factor over ``10^-1 ... 10^3`` (15 x 17
        settings for 256 candidates, 7 x 9 for 64), scored as one batch. CMA-ES's first
        generation is that grid, and it starts from the best. Gradient descent starts from the
        ``starts`` best distinct settings of a grid of :func:`default_population` candidates,
        traced once its step's trace is done and scored while that step compiles on a thread
        of its own (the two traces would share Python's lock). Against ``scale_grid=False``
        over 60 s, two seeds (README, "Tuning benchmark"): 0.371, 0.377 against 0.677, 1.59 on
        the 5 s default move with 12 gains; 0.120, 0.159 against 0.195, 2.74 on it with 42; 0.949,
        0.958 against 1.070, 1.021 in free space with 42 parameters; level on contact with 42
        (12.12, 12.12 against 11.96, 12.16).
      optimizer: ``"gradient"`` and ``"cmaes+gradient"`` only; default Adam at learning rate
        ``DEFAULT_LR`` (on the unconstrained values) with a cosine decay to 5 % over ``steps`` or over the time budget left once the
        step is compiled, whichever runs out first, after global-norm clipping at 100;
        steps that make a start's loss ``REJECT_RATIO`` times worse than its best are undone and
        its step halved either way (``TuneResult.rejected_steps``).
      starts: ``"gradient"`` and ``"cmaes+gradient"`` only, for unbatched ``gains0``: how many
        starts run at once (default ``DEFAULT_STARTS``): the scale grid's best (cmaes+gradient:
        CMA-ES's best), or with ``scale_grid=False`` ``gains0`` itself and ``starts - 1`` random
        perturbations of its unconstrained parameters (normal, standard deviation
        ``START_SPREAD``, from ``seed``). When the best loss over all starts has fallen by less
        than ``RESTART_GAIN`` (relative) over ``RESTART_AFTER`` steps, every start but the best
        restarts from such a perturbation of the best start's best parameters, with a fresh
        optimiser state (``TuneResult.restarts``).
      law, actuator, law_config, dt, substeps: as in :func:`jaximp.simulate`; the default actuator
        is the smooth saturation (hard clipping has zero gradient beyond the limits).
      checkpoint, truncation: gradient only: rematerialise steps in reverse mode (memory ~ one
        step, not T); an optional truncated backpropagation window (steps).
      patience: stop when the best loss has not improved by ``min_improvement`` (relative) for
        this many steps.
      progress: a progress bar on stderr showing the loss and the best loss (default: when stderr
        is a terminal), or a callable ``progress(step, steps, best_loss)`` called after each step.
      save_to: a ``.npz`` path where the run's state is written atomically every ``save_every``
        steps and at the end. Called again with the same arguments, ``tune`` resumes from it,
        after checking that it holds the same run; ``steps`` may be raised to continue a
        finished one.
      devices: how many of this process's devices to shard the (candidate, scenario) rows across
        (see :func:`jaximp.use_cpu_cores`); default all of them, except for gradients with fewer
        than 64 rows per device (sharding those was measured slower).
      seed: CMA-ES's sampling, or the gradient starts' spread and restarts.

    Called again on the same problem, ``tune`` reuses the programs it compiled (kept for the last
    few problems): the same arm and scenes, as many scenarios of the same length, and the same law,
    actuator, objective, parameterisation, method, population or starts, optimiser (an equal one:
    the built-ins of :mod:`jaximp.optim` compare by their settings), checkpointing and devices.
    Other ``gains0``, seeds, steps, budgets, and the scenarios' references and start poses do not
    matter.

    Returns:
      a :class:`TuneResult`.

    Warns:
      CompileWarning: a gradient method in a process whose XLA flags hoist the rollout's loop
      (:func:`jaximp.compile.use_process_flags`), under which its step compiles several times longer.
      GradientWarning: a gradient method with a wall whose force jumps at touchdown (``solimp``'s
      ``dmin`` above ``jaximp.scene.HARD_ONSET_DMIN``), where the gradient can point uphill.

    Example:
      >>> from jaximp import Actuator, param, scenario
      >>> sc = scenario.default()
      >>> result = tune(sc, sc.gains, actuator=Actuator.realistic(sc.arm), steps=10_000, time_budget=60,
      ...               param=param.Diagonal(K_bounds=(1, 1e5), B_bounds=(0.01, 1e4)))   # doctest: +SKIP
    """
    scenarios = _scenario_list(scenarios, "tune")
    if method not in METHODS:
        raise JaximpError(f"method must be one of {METHODS}, got {method!r}")
    if not (isinstance(steps, int) and steps >= 1):
        raise JaximpError(f"steps must be a positive integer, got {steps!r}")
    objective = _objective(objective, scenarios)
    if not isinstance(gains0, Gains) or len(gains0.batch_shape) > 1:
        raise JaximpError("gains0 must be jaximp.Gains, optionally with one leading axis of starts")
    held = [name for name in LAW_GAINS if getattr(gains0, name) is not None and name not in getattr(param, "law_gains", ())]
    if held:
        raise JaximpError(f"gains0 gives {' and '.join(held)}, which param= would not tune (it keeps the LawConfig's): tune "
                          "them too with param=jaximp.param.ForceGains(...) (force_kp, force_ki) or VirtualMass(...) (M_d), "
                          "or give their values in law_config=LawConfig(force_kp=..., force_ki=..., admittance_mass=...)")
    if not (time_budget is None or (isinstance(time_budget, (int, float)) and not isinstance(time_budget, bool)
                                    and 0 < time_budget < np.inf)):
        raise JaximpError(f"time_budget must be a positive number of seconds, got {time_budget!r}")
    if not (isinstance(save_every, int) and save_every >= 1):
        raise JaximpError(f"save_every must be a positive integer, got {save_every!r}")
    if save_to is not None and Path(save_to).suffix != ".npz":
        raise JaximpError(f"save_to must be a .npz path, got {str(save_to)!r}")
    gradient_only = {"optimizer": optimizer, "starts": starts, "truncation": truncation}
    if method == "cmaes":
        given = [name for name, value in gradient_only.items() if value is not None]
        if given or gains0.batch_shape:
            raise JaximpError(f"{', '.join(given) or 'a batch of gains0'} applies to method='gradient' or 'cmaes+gradient' only; "
                              "CMA-ES searches around one gains0 with population= candidates per generation")
    elif method == "gradient" and (population is not None or sigma is not None):
        raise JaximpError("population and sigma apply to method='cmaes' or 'cmaes+gradient' only")
    if method != "cmaes":
        starts = DEFAULT_STARTS if starts is None else starts
        if not (isinstance(starts, int) and starts >= 1):
            raise JaximpError(f"starts must be a positive integer, got {starts!r}")
    if method != "gradient":
        if not (population is None or (isinstance(population, int) and population >= 2)):
            raise JaximpError(f"population must be an integer >= 2, got {population!r}")
        if not (sigma is None or (isinstance(sigma, (int, float)) and 0 < sigma < np.inf)):
            raise JaximpError(f"sigma must be a positive step size, got {sigma!r}")
    if method == "cmaes+gradient" and gains0.batch_shape:
        raise JaximpError("method='cmaes+gradient' searches around one gains0 (its gradient starts are CMA-ES's best candidates)")
    scale_grid = not gains0.batch_shape if scale_grid is None else scale_grid
    if not isinstance(scale_grid, bool):
        raise JaximpError(f"scale_grid must be True or False, got {scale_grid!r}")
    if scale_grid and gains0.batch_shape:
        raise JaximpError("scale_grid searches around one gains0; a batch of gains0 is the starts themselves")
    if method != "gradient" and sigma is None:
        sigma = GRID_SIGMA if scale_grid else DEFAULT_SIGMA
    if method != "cmaes" and _compile.loops_hoisted():
        warnings.warn(
            f"tune(method={method!r}): this process's XLA flags compile the rollout's loop into one kernel "
            "(jaximp.compile.use_process_flags, or xla_cpu_small_while_loop_byte_threshold in XLA_FLAGS), and under them "
            "the gradient step compiles several times longer (the PUMA 560's 42 full gains: 148 s against 40 s, README "
            "\"Process flags\"); to tune, start Python without them", CompileWarning, stacklevel=2)
    wall = scenarios[0].wall
    if method != "cmaes" and wall is not None and wall.solimp[0] > HARD_ONSET_DMIN:
        warnings.warn(
            f"tune(method={method!r}) with a contact whose force jumps at touchdown: the wall's solimp has dmin = "
            f"{wall.solimp[0]:g}, so its damping acts from the first step inside, and the loss jumps each time the "
            "touchdown moves by a step. The gradient, exact between the jumps, cannot see them and can point uphill "
            "(on the contact task it did: README, \"Gradients through a touchdown\"). For gradient tuning give the wall "
            "a soft onset, Wall(..., solimp=jaximp.scene.SOFT_ONSET_SOLIMP), or use method='cmaes'", GradientWarning,
            stacklevel=2)
    actuator = Actuator(saturation="smooth") if actuator is None else actuator
    config, arm, engine, (refs, q0, dq0, f_ext, model), dt = _setup(scenarios, law, actuator, law_config, dt, substeps)
    param = Diagonal() if param is None else param
    if method != "cmaes":
        # The default's decay follows the run's progress (steps or time budget) in _descend.
        scheduled = optimizer is None
        optimizer = optimizer or DEFAULT_OPTIMIZER

    gains_np = jax.tree_util.tree_map(np.asarray, gains0)
    if gains0.batch_shape:
        starts = gains0.batch_shape[0]
        start_gains = [jax.tree_util.tree_map(lambda a: a[i], gains_np) for i in range(starts)]
    else:
        start_gains = [gains_np]
    F_d = jnp.asarray(np.asarray(start_gains[0].F_d), q0.dtype)
    theta = jax.tree_util.tree_map(lambda *a: np.stack(a), *[param.init(g) for g in start_gains])
    theta0 = jax.tree_util.tree_map(lambda a: a[0], theta)  # the first start's: CMA-ES's mean, the grid's centre

    fp = None
    if save_to is not None:
        save_to = Path(save_to)
        inputs = [*jax.tree_util.tree_leaves(gains_np), *refs, q0, dq0, f_ext, *jax.tree_util.tree_leaves(model)]
        options = (method, objective, param, config, checkpoint, truncation, min_improvement, starts, population, sigma,
                   scale_grid, seed)
        fp = fingerprint(arm, options, inputs)
    report = progress if callable(progress) else (lambda step, total, best: None)
    problem = _Problem(param=param, F_d=F_d, row_loss=_RowLoss(engine, config, objective, param, checkpoint, truncation),
                       row_inputs=(refs, q0, dq0, f_ext, model),
                       n_scenarios=len(scenarios), dtype=q0.dtype, devices=devices, steps=steps,
                       time_budget=time_budget, patience=patience, min_improvement=min_improvement,
                       progress=sys.stderr.isatty() if progress is None else progress is True, report=report,
                       save_to=save_to, save_every=save_every, fingerprint=fp)
    n_params = sum(np.size(a[0]) for a in jax.tree_util.tree_leaves(theta))
    extra_rollouts = 0
    if method != "gradient":
        population = default_population(n_params) if population is None else population
        grid = _scale_grid(param, gains_np, population) if scale_grid else None
    if method == "cmaes":
        out = _evolve(problem, theta0, population, float(sigma), seed, grid)
        del out["candidates"], out["unravel"]
        rollouts = len(out["loss_history"]) * population
    elif method == "cmaes+gradient":
        out = _cmaes_then_gradient(problem, theta0, population, float(sigma), seed,
                                   grid, optimizer, starts, scheduled)
        generations = out.pop("generations")
        rollouts = generations * population + (len(out["loss_history"]) - generations) * starts
    else:
        started = time.perf_counter()
        step = None
        if scale_grid and not problem.resuming:
            # The gradient step compiles on a thread of its own meanwhile, and the grid waits for
            # its trace: the two traces share Python's lock, XLA's compilation does not. The
            # first step then came at 27-31 s against 35-37 s with the grid traced alongside
            # (free space, 198 schedule parameters; 29-33 s against 32-33 s with 42, 34-35 s
            # against 35-37 s on contact with 12).
            traced = threading.Event()
            step = _compiled_in_background(problem, _repeated(theta0, starts, q0.dtype), optimizer, starts, traced)
            traced.wait()
            # The best distinct settings of the grid CMA-ES starts from (one forward batch).
            grid = _scale_grid(param, gains_np, default_population(n_params))
            loss, _, unravel = _batch_loss(problem, theta0, len(grid))
            values = loss(grid)
            best = _best_distinct(grid, values, starts)
            theta = jax.tree_util.tree_map(lambda *a: np.stack(a), *[unravel(jnp.asarray(grid[i], q0.dtype)) for i in best])
            extra_rollouts = len(grid) * len(scenarios)
        if not gains0.batch_shape and len(jax.tree_util.tree_leaves(theta)[0]) < starts:
            leaves, treedef = jax.tree_util.tree_flatten(theta)
            rng = np.random.default_rng(seed)
            # The first starts are gains0 itself (or the grid's best settings); the others are spread
            # around the first in the unconstrained space.
            more = starts - len(leaves[0])
            leaves = [np.concatenate([a, a[0] + START_SPREAD * rng.normal(size=(more,) + a.shape[1:])]) for a in leaves]
            theta = jax.tree_util.tree_unflatten(treedef, leaves)
        step = None if step is None else step.result()  # before reading the clock: waiting for it counts
        out = _descend(problem, jax.tree_util.tree_map(lambda a: jnp.asarray(a, q0.dtype), theta), optimizer, starts,
                       time.perf_counter() - started, scheduled, seed, step=step)
        rollouts = len(out["loss_history"]) * starts
    winner = out.pop("winner")
    tuned = jax.tree_util.tree_map(np.asarray, param.gains(jax.tree_util.tree_map(jnp.asarray, out["params"]), F_d))
    tuned = _checked(tuned)
    first = scenarios[0]
    first_arm = with_payload(first.arm, first.payload) if first.payload > 0 else first.arm
    run = lambda g: simulate(first_arm, first.reference, g, q0=np.asarray(q0[0]), law=law, f_ext=first.f_ext, scene=first.wall, actuator=actuator, dt=dt, law_config=law_config, engine=config.engine, substeps=substeps).numpy()  # noqa: E731
    steps_run = len(out["loss_history"])
    return TuneResult(method=method, gains=tuned, before=run(start_gains[winner] if gains0.batch_shape else gains_np),
                      after=run(tuned), steps=steps_run, rollouts=rollouts * len(scenarios) + extra_rollouts, **out)


@functools.lru_cache(maxsize=16)
def _evaluator(engine, config, objective: Objective, n_dev: int):
    """:func:`evaluate`'s compiled batch of rows, kept so that calling it again (a search loop,
    held-out checks) reuses the program; the engine is itself cached per arm, step and scene."""

    def row_loss(g, row):
        return _row_objective(engine, config, objective, row, g, checkpoint=False)

    return _compile.jit(_devices.shard_batch(jax.vmap(row_loss), n_dev, (0, 0)))


_SETTINGS = (Gains, GainSchedule, ContactGains)


def _settings_batch(gains):
    """``(batch, batched)``: ``gains`` as one pytree with a leading axis of settings, and whether
    :func:`evaluate` was given several."""
    if isinstance(gains, (list, tuple)):
        kind = type(gains[0]) if gains else None
        if kind not in _SETTINGS or not all(type(g) is kind for g in gains):
            raise JaximpError("a list of gains must hold settings of one kind: jaximp.Gains, GainSchedule or ContactGains")
        if kind is Gains and any(g.batch_shape for g in gains):
            raise JaximpError("a list of gains holds unbatched settings; give a batch of Gains on its own instead")
        try:
            return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x, float) for x in a]), *gains), True
        except (ValueError, TypeError):
            raise JaximpError("the settings in a list of gains must have one form: all diagonal or all full, "
                              "all with force gains or none, schedules of the same length") from None
    batch_shape = gains.batch_shape if isinstance(gains, Gains) else ()
    if not isinstance(gains, _SETTINGS) or len(batch_shape) > 1:
        raise JaximpError("gains must be jaximp.Gains (optionally with one leading axis of settings), a GainSchedule, "
                          "ContactGains, or a list of settings of one kind")
    if batch_shape:
        return gains, True
    return jax.tree_util.tree_map(lambda a: np.asarray(a, float)[None], gains), False


def evaluate(
    scenarios: Sequence[Scenario] | Scenario,
    gains,
    *,
    objective: Objective | None = None,
    law: str = "jt",
    actuator: Actuator | None = None,
    law_config=None,
    dt: float | None = None,
    substeps: int = 1,
    devices: int | None = None,
) -> np.ndarray:
    """The objective of gains on each scenario, as :func:`tune` scores them (one batch of
    rollouts, sharded like its rows): e.g. tuned gains on scenarios they were not tuned on.

    Args:
      scenarios, objective, law, actuator, law_config, dt, substeps, devices: as in :func:`tune`
        (same default actuator, smooth saturation).
      gains: :class:`jaximp.Gains`, unbatched or with one leading axis ``(G, 6)`` of settings; a
        :class:`jaximp.GainSchedule` or :class:`jaximp.schedule.ContactGains`; or a list of ``G``
        settings of one of these kinds (e.g. random search over schedules), scored as one batch.

    Returns:
      ``(S,)`` losses per scenario, or ``(G, S)`` for batched gains or a list.

    Example:
      >>> losses = evaluate(task.held_out, result.gains, objective=task.objective)   # doctest: +SKIP
    """
    scenarios = _scenario_list(scenarios, "evaluate")
    batch, batched = _settings_batch(gains)
    objective = _objective(objective, scenarios)
    actuator = Actuator(saturation="smooth") if actuator is None else actuator
    config, _, engine, row_inputs, _ = _setup(scenarios, law, actuator, law_config, dt, substeps)
    dtype = row_inputs[1].dtype
    batch = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), batch)
    n_gains = len(jax.tree_util.tree_leaves(batch)[0])
    n_dev, _, row_gains, _, inputs = _rows(n_gains, len(scenarios), row_inputs, devices, 1, dtype)
    rows = _evaluator(engine, config, objective, n_dev)
    values = np.asarray(rows(jax.tree_util.tree_map(lambda a: a[row_gains], batch), inputs), float)
    values = values[:n_gains * len(scenarios)].reshape(n_gains, len(scenarios))
    return values if batched else values[0]
