"""``tune``: gradient descent on impedance gains through the whole closed-loop rollout.

One jitted update differentiates the objective, averaged over a batch of scenarios, with respect
to unconstrained parameters (:mod:`jaximp.param`), for one or several starting gains at once
(multi-start). Every (start, scenario) pair is one row of a single batch, sharded across the
process's devices as :func:`jaximp.sweep` shards its settings; each start's gradient is the mean
of its rows'. Reverse mode rematerialises each step (``jax.checkpoint``), so memory stays bounded
on long rollouts.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaximp import compile as _compile
from jaximp import devices as _devices
from jaximp import optim, rollout
from jaximp.actuator import Actuator
from jaximp.control import Gains
from jaximp.errors import JaximpError
from jaximp.files import atomic_write, fingerprint, read_npz
from jaximp.objectives import Objective
from jaximp.param import Diagonal
from jaximp.result import Result
from jaximp.scenario import Scenario
from jaximp.arm import payload_template, with_payload
from jaximp.engines import make_engine, with_model_params
from jaximp.scene import stack_walls
from jaximp.simulate import make_config, prepare_inputs, simulate


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes:
      gains: the best gains found (lowest loss seen; of the best start with multi-start).
      params: their unconstrained parameters.
      loss_history: ``(steps,)`` loss per step (of the best start); ``(steps, starts)`` in
        ``loss_history_all``.
      grad_norm_history: ``(steps,)`` global gradient norm per step.
      K_history, B_history: ``(steps, 6)`` diagonals of the gains at each step (best start).
      before, after: results of the first scenario with the initial and the tuned gains.
      steps: update steps run; rollouts: rollouts differentiated (steps x scenarios x starts).
      nonfinite_gradients: steps whose gradient had a non-finite entry (set to zero, counted here).
      rejected_steps: steps undone (over all starts) because they made the loss more than
        ``REJECT_RATIO`` times the start's best.
      wall_time: seconds, compile included.

    Example:
      >>> result = tune(sc, sc.gains, steps=100)                      # doctest: +SKIP
      >>> result.gains, result.loss_history[-1], result.after.q.shape  # doctest: +SKIP
    """

    gains: Gains
    params: object
    loss_history: np.ndarray
    loss_history_all: np.ndarray
    grad_norm_history: np.ndarray
    K_history: np.ndarray
    B_history: np.ndarray
    before: Result
    after: Result
    steps: int
    rollouts: int
    nonfinite_gradients: int
    rejected_steps: int
    wall_time: float


# Sharding a gradient batch pays only from about this many rows per device: a step's fixed cost
# (thousands of small kernels) dominates below it, and two devices then ran 0.6x the speed of one
# (benchmarks/tune_devices.py: 64 rows 0.62x, 128 rows 1.04x, 256 rows 1.31x, 1024 rows 1.50x).
_MIN_ROWS_PER_DEVICE = 64
# From about this many rows per device the staged derivative (jaximp.compile.derivatives_staged) is faster.
_STAGED_FROM_ROWS = 48
# A step whose loss exceeds this many times the start's best is undone (see tune).
REJECT_RATIO = 1.5
# The default optimiser's initial learning rate: on the realistic plant (experiments/realistic_tuning.py)
# 0.05 had reached a loss of 12.6 after 60 s, 0.5 reached 1.05 in 25 steps, 1.0 and 2.0 overshot into
# unstable settings (undone, but slower).
DEFAULT_LR = 0.5
# Default starts from one gains0, and their spread in the unconstrained parameters: on the realistic
# plant 8 starts took 0.8 s a step against 0.7 s for one, and reached a loss of 0.67 where single
# starts ended between 1.05 and 12 (experiments/realistic_tuning.py).
DEFAULT_STARTS = 8
START_SPREAD = 0.5

FORMAT = "jaximp-tune-state"
FORMAT_VERSION = 2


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

    TREES = ("theta", "opt_state", "best_theta")
    HISTORIES = ("losses", "norms", "Ks", "Bs")

    def save(self, path: Path, fp: str) -> None:
        arrays = {"format": np.array(FORMAT), "format_version": np.array(FORMAT_VERSION), "fingerprint": np.array(fp),
                  "best_loss": self.best_loss, "nonfinite": np.array(self.nonfinite),
                  "since_best": np.array(self.since_best), "elapsed": np.array(self.elapsed), "scale": self.scale,
                  "rejected": np.array(self.rejected)}
        for name in self.TREES:
            for i, leaf in enumerate(jax.tree_util.tree_leaves(getattr(self, name))):
                arrays[f"{name}_{i}"] = np.asarray(leaf)
        for name in self.HISTORIES:
            arrays[name] = np.stack(getattr(self, name))
        atomic_write(path, lambda f: np.savez(f, **arrays))

    @classmethod
    def load(cls, path: Path, fp: str, template: "_RunState") -> "_RunState":
        """The saved state, its pytrees rebuilt on the structure (and dtype) of ``template``'s."""
        data = read_npz(path, FORMAT, FORMAT_VERSION, "tuning state")
        if str(data["fingerprint"]) != fp:
            raise JaximpError(f"{path} holds a different tuning run (other scenarios, gains, objective or options); "
                              "delete it or pass another save_to to start afresh")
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
                   rejected=int(data["rejected"]))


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


def tune(
    scenarios: Sequence[Scenario] | Scenario,
    gains0: Gains,
    *,
    objective: Objective = Objective(),
    steps: int = 100,
    optimizer: optim.GradientTransformation | None = None,
    param=None,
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
    starts: int = DEFAULT_STARTS,
    seed: int = 0,
) -> TuneResult:
    """Tune impedance gains by gradient descent through the rollout.

    Args:
      scenarios: one or several :class:`jaximp.scenario.Scenario` sharing an arm and scene (their
        references must have equal length); the loss is their mean, so the gains are robust
        across them.
      gains0: initial gains; with a leading batch axis ``(S, 6)``, ``S`` starts run at once and
        the best is returned.
      starts: for unbatched ``gains0``, how many starts run at once: ``gains0`` itself and
        ``starts - 1`` random perturbations of its unconstrained parameters (normal, standard
        deviation ``START_SPREAD``, from ``seed``), all in one batch; the best is returned. A
        batch of a few starts costs little more per step than one, and on a rough loss (a plant
        near its stability boundary) it is what finds a good basin (see the README's tuning
        section). ``starts=1`` runs ``gains0`` alone.
      objective: :class:`jaximp.objectives.Objective` (default: RMS position error in mm).
      steps: update steps. optimizer: default Adam at learning rate ``DEFAULT_LR`` (on the
        parameterisation's unconstrained values) with a cosine decay to 5 % over ``steps``, after
        global-norm clipping at 100; steps that make the loss much worse are undone either way
        (``TuneResult.rejected_steps``).
      param: parameterisation (:mod:`jaximp.param`), default :class:`jaximp.param.Diagonal`.
      law, actuator, law_config, dt, substeps: as in :func:`jaximp.simulate`; the default actuator
        is the smooth saturation (hard clipping has zero gradient beyond the limits).
      checkpoint: rematerialise steps in reverse mode (memory ~ one step, not T).
      truncation: optional truncated backpropagation window (steps).
      patience: stop when the best loss has not improved by ``min_improvement`` (relative) for
        this many steps.
      progress: a progress bar on stderr showing the loss, the best loss and the gradient norm
        (default: when stderr is a terminal), or a callable ``progress(step, steps, best_loss)``
        called after each step.
      save_to: a ``.npz`` path where the run's state (parameters, optimiser state, best so far,
        histories) is written atomically every ``save_every`` steps and at the end. Called again
        with the same arguments (and optimiser), ``tune`` resumes from it, after checking that it
        holds the same run; ``steps`` may be raised to continue a finished one.
      devices: how many of this process's devices to shard the (start, scenario) rows across
        (see :func:`jaximp.use_cpu_cores`); default all of them once there are at least 64 rows
        per device, else one (below that, sharding a gradient was measured slower).

    Returns:
      a :class:`TuneResult`.

    Example:
      >>> from jaximp import param, scenario
      >>> from jaximp.objectives import Objective
      >>> sc = scenario.default()
      >>> result = tune(sc, sc.gains, objective=Objective(position=1.0, torque_limit=10.0), steps=100,
      ...               param=param.Diagonal(K_bounds=(1, 1e4), B_bounds=(0.01, 1e3)))   # doctest: +SKIP
    """
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    scenarios = list(scenarios)
    if not scenarios:
        raise JaximpError("tune needs at least one scenario")
    if not (isinstance(steps, int) and steps >= 1):
        raise JaximpError(f"steps must be a positive integer, got {steps!r}")
    if not isinstance(objective, Objective):
        raise JaximpError(f"objective must be a jaximp.objectives.Objective, got {type(objective).__name__}")
    if not isinstance(gains0, Gains) or len(gains0.batch_shape) > 1:
        raise JaximpError("gains0 must be jaximp.Gains, optionally with one leading axis of starts")
    if not (isinstance(starts, int) and starts >= 1):
        raise JaximpError(f"starts must be a positive integer, got {starts!r}")
    if not (isinstance(save_every, int) and save_every >= 1):
        raise JaximpError(f"save_every must be a positive integer, got {save_every!r}")
    if save_to is not None and Path(save_to).suffix != ".npz":
        raise JaximpError(f"save_to must be a .npz path, got {str(save_to)!r}")
    actuator = Actuator(saturation="smooth") if actuator is None else actuator
    config = make_config(law=law, actuator=actuator, law_config=law_config, scene_=scenarios[0].wall, substeps=substeps)
    arm, wall, refs, q0, dq0, f_ext, dt, model = _stack_scenarios(scenarios, dt)
    model = jax.tree_util.tree_map(lambda a: jnp.asarray(a, q0.dtype), model)
    param = Diagonal() if param is None else param
    optimizer = optimizer or optim.chain(optim.clip_by_global_norm(100.0), optim.adam(optim.cosine(DEFAULT_LR, steps, 0.05)))
    engine = make_engine(arm, config.physics_step(dt), wall, config.engine)

    multistart = bool(gains0.batch_shape)
    gains_np = jax.tree_util.tree_map(np.asarray, gains0)
    if multistart:
        starts = gains0.batch_shape[0]
        start_gains = [jax.tree_util.tree_map(lambda a: a[i], gains_np) for i in range(starts)]
    else:
        start_gains = [gains_np]
    F_d = jnp.asarray(np.asarray(start_gains[0].F_d), q0.dtype)
    theta = jax.tree_util.tree_map(lambda *a: np.stack(a), *[param.init(g) for g in start_gains])
    if not multistart:
        leaves, treedef = jax.tree_util.tree_flatten(theta)
        rng = np.random.default_rng(seed)
        # Start 0 is gains0 itself; the others are spread around it in the unconstrained space.
        leaves = [np.concatenate([a, a + START_SPREAD * rng.normal(size=(starts - 1,) + a.shape[1:])]) for a in leaves]
        theta = jax.tree_util.tree_unflatten(treedef, leaves)
    theta = jax.tree_util.tree_map(lambda a: jnp.asarray(a, q0.dtype), theta)
    opt_state = jax.vmap(optimizer.init)(theta)

    # One row per (start, scenario), padded to a multiple of the device count with copies of row
    # 0 at weight 0; a start's loss and gradient are the weighted sums of its rows'.
    n_rows = starts * len(scenarios)
    n_dev = _devices.count(devices)
    if devices is None and n_rows < _MIN_ROWS_PER_DEVICE * n_dev:
        n_dev = 1
    rows_per_device = -(-n_rows // n_dev)
    row = np.arange(rows_per_device * n_dev)
    weight = jnp.asarray(np.where(row < n_rows, 1.0 / len(scenarios), 0.0), q0.dtype)
    row = np.where(row < n_rows, row, 0)
    row_start, row_scenario = row // len(scenarios), row % len(scenarios)
    row_inputs = jax.tree_util.tree_map(lambda a: a[row_scenario], (refs, q0, dq0, f_ext, model))

    def one_row(th, inputs, w):
        ref, q, dq, f, params = inputs

        def loss(th):
            r = rollout.rollout(with_model_params(engine, params), config, ref, param.gains(th, F_d), q, dq, f,
                                checkpoint=checkpoint, truncation=truncation)
            return objective(r, F_d)

        with _compile.staged_derivatives(rows_per_device >= _STAGED_FROM_ROWS):
            value, grads = jax.value_and_grad(loss)(th)
        return w * value, jax.tree_util.tree_map(lambda g: w * g, grads)

    rows = _devices.shard_batch(jax.vmap(one_row), n_dev, (0, 0, 0))

    def update(th, state, scale, inputs):
        values, grads = rows(jax.tree_util.tree_map(lambda a: a[row_start], th), inputs, weight)
        per_start = lambda a: jax.ops.segment_sum(a, row_start, starts)  # noqa: E731
        loss, grads = per_start(values), jax.tree_util.tree_map(per_start, grads)

        def apply(th, state, scale, grads):
            finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads)]))
            grads = jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads)
            updates, state = optimizer.update(grads, state, th)
            updates = jax.tree_util.tree_map(lambda u: scale * u, updates)
            return optim.apply_updates(th, updates), state, optim.global_norm(grads), finite

        th, state, norm, finite = jax.vmap(apply)(th, state, scale, grads)
        return th, state, loss, norm, finite

    step_fn = _compile.jit(update)
    diag = lambda a: np.diagonal(a, axis1=-2, axis2=-1) if a.shape[-2:] == (6, 6) else a  # noqa: E731

    report = progress if callable(progress) else (lambda step, total, best: None)
    if progress is None:
        progress = sys.stderr.isatty()
    progress = progress is True
    run = _RunState(theta=theta, opt_state=opt_state, best_theta=theta, best_loss=np.full(starts, np.inf),
                    scale=np.ones(starts))
    if save_to is not None:
        save_to = Path(save_to)
        inputs = [*jax.tree_util.tree_leaves(gains_np), *refs, q0, dq0, f_ext, *jax.tree_util.tree_leaves(model)]
        fp = fingerprint(arm, (objective, param, config, checkpoint, truncation, min_improvement, starts, seed), inputs)
        if save_to.exists():
            run = _RunState.load(save_to, fp, run)
    losses, norms, Ks, Bs = run.losses, run.norms, run.Ks, run.Bs
    theta, opt_state, best_theta, best_loss = run.theta, run.opt_state, run.best_theta, run.best_loss
    nonfinite, since_best, scale, rejected = run.nonfinite, run.since_best, run.scale, run.rejected
    started = time.perf_counter() - run.elapsed

    def save():
        _RunState(theta, opt_state, best_theta, best_loss, losses, norms, Ks, Bs, nonfinite, since_best,
                  time.perf_counter() - started, scale, rejected).save(save_to, fp)

    bar = tqdm(total=steps, initial=len(losses), desc="tune", unit="step", disable=not progress, file=sys.stderr)
    for k in range(len(losses), steps):
        if patience and since_best >= patience:
            break
        current = theta
        gains_now = jax.vmap(lambda th: param.gains(th, F_d))(current)
        theta, opt_state, loss, norm, finite = step_fn(theta, opt_state, jnp.asarray(scale, q0.dtype), row_inputs)
        loss, norm, finite = np.asarray(loss), np.asarray(norm), np.asarray(finite)
        nonfinite += int((~finite).sum())
        # The loss returned belongs to the parameters before this update.
        improved = loss < best_loss * (1 - min_improvement)
        since_best = 0 if improved.any() else since_best + 1
        better = loss < best_loss
        best_theta = jax.tree_util.tree_map(lambda b, c: jnp.where(better.reshape((-1,) + (1,) * (c.ndim - 1)), c, b), best_theta, current)
        # A step that made the loss much worse (an unstable setting, a diverged run) is undone:
        # that start goes back to its best parameters and tries again with half the step (the
        # optimiser's state goes on, its schedule too); steps that improve grow it back, so a
        # learning rate that is too large costs a few halvings instead of the run.
        bad = ~(loss <= REJECT_RATIO * best_loss) & np.isfinite(best_loss)
        if bad.any():
            rejected += int(bad.sum())
            back = lambda b, c: jnp.where(jnp.asarray(bad).reshape((-1,) + (1,) * (c.ndim - 1)), b, c)  # noqa: E731
            theta = jax.tree_util.tree_map(back, best_theta, theta)
        scale = np.where(bad, scale * 0.5, np.where(better, np.minimum(1.0, scale * 1.25), scale))
        best_loss = np.minimum(best_loss, loss)
        losses.append(loss)
        norms.append(norm)
        Ks.append(diag(np.asarray(gains_now.K)))
        Bs.append(diag(np.asarray(gains_now.B)))
        if save_to is not None and (k + 1) % save_every == 0:
            save()
        bar.set_postfix(loss=f"{loss.min():.4g}", best=f"{best_loss.min():.4g}", grad=f"{norm[np.argmin(loss)]:.3g}", refresh=False)
        bar.update()
        report(k + 1, steps, float(best_loss.min()))
    bar.close()
    if save_to is not None:
        save()
    wall_time = time.perf_counter() - started
    winner = int(np.argmin(best_loss))
    params = jax.tree_util.tree_map(lambda a: np.asarray(a[winner]), best_theta)
    tuned = jax.tree_util.tree_map(np.asarray, param.gains(jax.tree_util.tree_map(jnp.asarray, params), F_d))
    tuned = Gains(K=tuned.K, B=tuned.B, F_d=tuned.F_d)  # validate the final gains
    first = scenarios[0]
    first_arm = with_payload(first.arm, first.payload) if first.payload > 0 else first.arm
    run = lambda g: simulate(first_arm, first.reference, g, q0=np.asarray(q0[0]), law=law, f_ext=first.f_ext, scene=first.wall, actuator=actuator, dt=dt, law_config=law_config, engine=config.engine, substeps=substeps).numpy()  # noqa: E731
    losses_all = np.stack(losses)
    return TuneResult(
        gains=tuned,
        params=params,
        loss_history=losses_all[:, winner],
        loss_history_all=losses_all,
        grad_norm_history=np.stack(norms)[:, winner],
        K_history=np.stack(Ks)[:, winner],
        B_history=np.stack(Bs)[:, winner],
        before=run(start_gains[winner] if multistart else gains_np),
        after=run(tuned),
        steps=len(losses),
        rollouts=len(losses) * len(scenarios) * starts,
        nonfinite_gradients=nonfinite,
        rejected_steps=rejected,
        wall_time=wall_time,
    )
