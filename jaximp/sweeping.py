"""``sweep``: many gain settings (and per-setting scenarios) in one jitted, vmapped call per chunk,
sharded across all JAX devices, returning a table of metrics per setting.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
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
from jaximp import metrics as _metrics
from jaximp import rollout
from jaximp.arm import Arm, payload_template
from jaximp.control import GAIN_FIELDS, Gains
from jaximp.errors import JaximpError
from jaximp.files import atomic_write, fingerprint, read_npz
from jaximp.engines import make_engine, with_model_params
from jaximp.simulate import cast_gains, make_config, prepare_inputs
from jaximp.scene import stack_walls
from jaximp.trajectory import Reference

DEFAULT_METRICS = (
    "rms_position_error",
    "rms_orientation_error",
    "max_position_error",
    "final_position_error",
    "overshoot",
    "settling_time",
    "peak_torque",
    "rms_torque",
    "saturation_fraction",
)
SCENARIO_AXES = ("q0", "dq0", "f_ext")
MODEL_AXES = ("payload", "scene")  # model parameters, set per setting
BATCHABLE = SCENARIO_AXES + MODEL_AXES
# Upper bound on the floats a step keeps per setting when whole trajectories are stacked.
_FLOATS_PER_STEP = 90
FORMAT = "jaximp-sweep"
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Per-setting outcome of a sweep.

    Attributes:
      gains: the batched :class:`jaximp.Gains` that were run (leading axis ``B``).
      metrics: ``{name: (B,)}`` metric values (see :mod:`jaximp.metrics`).
      diverged: ``(B,)`` bool; diverged_step: ``(B,)`` int, -1 where the run did not diverge.
      trajectories: with ``keep="trajectories"``, a batched :class:`jaximp.Result` sampled every
        ``stride`` steps; otherwise None.
      wall_time: seconds spent running (compile included).

    Example:
      >>> table = sweep(arm, ref, gains)                          # doctest: +SKIP
      >>> table.metrics["rms_position_error"][table.best()]      # doctest: +SKIP
      >>> table.save("sweep.csv")                                 # doctest: +SKIP
    """

    gains: Gains
    metrics: dict
    diverged: np.ndarray
    diverged_step: np.ndarray
    trajectories: object = None
    wall_time: float = 0.0

    def __len__(self) -> int:
        return len(self.diverged)

    def best(self, metric: str = "rms_position_error") -> int:
        """Index of the non-diverged setting with the smallest ``metric``."""
        values = np.where(self.diverged, np.inf, self.metrics[metric])
        if not np.isfinite(values).any():
            raise JaximpError("every setting diverged: no best setting")
        return int(np.argmin(values))

    def columns(self) -> dict:
        """The table as ``{column: (B,) array}``: diagonal K and B, F_d and the laws' other gains
        if set (per axis), metrics, divergence."""
        K, B = (np.asarray(m) for m in self.gains.matrices())
        cols = {}
        for i in range(6):
            cols[f"K{i}"] = K[:, i, i]
        for i in range(6):
            cols[f"B{i}"] = B[:, i, i]
        for name in GAIN_FIELDS[2:]:
            if getattr(self.gains, name) is not None:
                for i in range(6):
                    cols[f"{name}{i}"] = np.asarray(getattr(self.gains, name))[:, i]
        cols.update({k: np.asarray(v) for k, v in self.metrics.items()})
        cols["diverged"] = np.asarray(self.diverged)
        cols["diverged_step"] = np.asarray(self.diverged_step)
        return cols

    def save(self, path) -> Path:
        """Write the table to ``.csv`` or ``.npz`` (with the full gains), atomically."""
        path = Path(path)
        if path.suffix == ".csv":
            cols = self.columns()
            buf = io.StringIO()
            writer = csv.writer(buf)
            writer.writerow(cols)
            for row in zip(*cols.values()):
                writer.writerow([int(v) if isinstance(v, (bool, np.bool_)) else v for v in row])
            atomic_write(path, lambda f: f.write(buf.getvalue().encode()))
        elif path.suffix == ".npz":
            self._save_npz(path)
        else:
            raise JaximpError(f"cannot save a sweep as {path.suffix!r}; use .csv or .npz")
        return path


    def _save_npz(self, path: Path, **extra) -> None:
        arrays = {f"metric_{k}": np.asarray(v) for k, v in self.metrics.items()}
        arrays.update(
            {name: np.asarray(getattr(self.gains, name)) for name in GAIN_FIELDS if getattr(self.gains, name) is not None},
            diverged=np.asarray(self.diverged), diverged_step=np.asarray(self.diverged_step),
            format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION), **extra,
        )
        atomic_write(path, lambda f: np.savez(f, **arrays))


def _from_arrays(data: dict) -> SweepResult:
    metrics = {k[len("metric_"):]: v for k, v in data.items() if k.startswith("metric_")}
    gains = Gains(**{name: data[name] for name in GAIN_FIELDS if name in data})
    return SweepResult(gains, metrics, data["diverged"], data["diverged_step"])


def load_sweep(path) -> SweepResult:
    """Read a sweep saved as ``.npz`` by :meth:`SweepResult.save`, or the settings finished so far
    in the ``save_to`` file of an interrupted :func:`sweep`.

    Example:
      >>> table = load_sweep("sweep.npz")   # doctest: +SKIP
    """
    return _from_arrays(read_npz(Path(path), FORMAT, FORMAT_VERSION, "sweep"))


def _resume(path: Path, fingerprint: str, n: int):
    """Finished outputs (as the chunk loop produces them) from an earlier run's ``save_to`` file."""
    if not path.exists():
        return None
    data = read_npz(path, FORMAT, FORMAT_VERSION, "sweep")
    if str(data.get("fingerprint", "")) != fingerprint or int(data.get("total", -1)) != n:
        raise JaximpError(
            f"{path} holds a different sweep (other gains, reference, arm or options); delete it or "
            "pass another save_to to start afresh"
        )
    done = _from_arrays(data)
    return dict(done.metrics, diverged=done.diverged, diverged_step=done.diverged_step)


def bytes_per_setting(T: int, nv: int, itemsize: int) -> int:
    """Upper estimate of the memory one rollout of ``T`` steps needs inside a vmapped sweep."""
    return int(T * (_FLOATS_PER_STEP + 4 * nv) * itemsize)


def _per_setting(engine, config, names, keep, stride, F_d_metric, model_axes, reference, gains, q0, dq0, f_ext, *model):
    engine = with_model_params(engine, dict(zip(model_axes, model)))
    r = rollout.rollout(engine, config, reference, gains, q0, dq0, f_ext)
    out = {name: _metrics.ALL[name](r) for name in names}
    if F_d_metric:
        out["contact_force_rms_error"] = _metrics.contact_force_rms_error(r, gains.F_d)
    out["diverged"] = r.diverged
    out["diverged_step"] = r.diverged_step
    if keep == "trajectories":
        out["trajectories"] = jax.tree_util.tree_map(lambda a: a[::stride] if a.ndim and a.shape[0] == r.time.shape[0] else a, r)
    return out


@functools.lru_cache(maxsize=32)
def _compiled_chunk(arm: Arm, dt: float, config, names: tuple, keep: str, stride: int, F_d_metric: bool, axes: tuple, n_devices: int, x64: bool):
    del x64  # cache key
    engine = make_engine(arm, config.physics_step(dt), config.wall, config.engine)
    model_axes = tuple(a for a in MODEL_AXES if a in axes)
    per = functools.partial(_per_setting, engine, config, names, keep, stride, F_d_metric, model_axes)
    in_axes = (None, 0) + tuple(0 if name in axes else None for name in SCENARIO_AXES) + (0,) * len(model_axes)
    return _compile.jit(_devices.shard_batch(jax.vmap(per, in_axes=in_axes), n_devices, in_axes))


def sweep(
    arm: Arm,
    reference: Reference,
    gains: Gains,
    *,
    q0=None,
    dq0=None,
    law: str = "jt",
    scene=None,
    f_ext=None,
    actuator=None,
    law_config=None,
    dt: float | None = None,
    payload=None,
    in_axes: Sequence[str] = (),
    chunk: int | None = None,
    memory_budget: float = 4e9,
    metrics: Sequence[str] = DEFAULT_METRICS,
    keep: str = "metrics",
    stride: int = 10,
    devices: int | None = None,
    progress=None,
    save_to=None,
    max_speed: float = 100.0,
    engine: str = "auto",
    substeps: int = 1,
) -> SweepResult:
    """Run every setting of a batched ``gains`` (leading axis ``B``) and tabulate metrics.

    Args:
      arm, reference, law, scene, actuator, law_config, dt, max_speed, engine, substeps: as in
        :func:`jaximp.simulate`.
      gains: batched :class:`jaximp.Gains`, ``K (B, 6)`` or ``(B, 6, 6)`` (see :mod:`jaximp.sampling`).
      q0, dq0: ``(nv,)`` shared, or ``(B, nv)`` per setting when named in ``in_axes``. Default q0:
        inverse kinematics of the first reference pose.
      f_ext: ``(T, 6)`` shared, or ``(B, T, 6)`` per setting when ``"f_ext"`` is in ``in_axes``.
      payload: ``(B,)`` payload masses (kg), one per setting (name ``"payload"`` in ``in_axes``):
        a solid sphere at the end-effector site, part of the model as with
        :func:`jaximp.with_payload` (its mass is an input of the program on both engines).
      scene: a :class:`jaximp.Wall`, or with ``"scene"`` in ``in_axes`` a sequence of ``B`` walls
        (one per setting; they may differ in ``point``, ``normal`` and ``solref``, see
        :func:`jaximp.scene.stack_walls`).
      in_axes: which of ``"q0"``, ``"dq0"``, ``"f_ext"``, ``"payload"``, ``"scene"`` carry a
        leading batch axis.
      chunk: settings per compiled call; default from ``memory_budget`` (bytes), rounded to a
        multiple of the device count. Every chunk has the same size (the last is padded), so the
        program compiles once.
      metrics: names from :data:`jaximp.metrics.ALL`.
      keep: ``"metrics"``, or ``"trajectories"`` to also return every ``stride``-th sample.
      devices: how many of this process's devices (``jax.local_devices()``) to shard across
        (default all; under ``jax.distributed`` each process sweeps its own settings).
      progress: a progress bar on stderr, advanced per chunk (default: when stderr is a
        terminal), or a callable ``progress(done, total)`` called after each chunk.
      save_to: a ``.npz`` path. The settings finished so far are written there atomically after
        every chunk, so an interrupted sweep loses at most one chunk; called again with the same
        arguments, ``sweep`` continues from that file (and checks that it holds the same sweep).
        :func:`load_sweep` reads it, finished or not. Needs ``keep="metrics"``.

    Returns:
      a :class:`SweepResult`.

    Example:
      >>> from jaximp import sampling, scenario
      >>> sc = scenario.default()
      >>> grid = sampling.scaled_grid(sc.gains.K, sc.gains.B, np.logspace(-1, 1, 64), np.logspace(-1, 1, 64))
      >>> table = sweep(sc.arm, sc.reference, grid, save_to="sweep.npz")   # doctest: +SKIP
    """
    walls = None
    if "scene" in in_axes:
        scene, *walls = stack_walls(scene if scene is not None else ())
    config = make_config(law=law, actuator=actuator, scene_=scene, law_config=law_config, max_speed=max_speed, engine=engine,
                         substeps=substeps)
    if not isinstance(gains, Gains) or len(gains.batch_shape) != 1:
        raise JaximpError("sweep needs gains with one leading batch axis, e.g. K of shape (B, 6); see jaximp.sampling "
                          "(gain schedules run through simulate or tune)")
    n = gains.batch_shape[0]
    unknown = set(in_axes) - set(BATCHABLE)
    if unknown:
        raise JaximpError(f"in_axes may name {BATCHABLE}, got unknown {sorted(unknown)}")
    if (payload is None) != ("payload" not in in_axes):
        raise JaximpError("payload holds one mass per setting: pass payload=(B,) masses together with in_axes=(..., 'payload'); "
                          "for one payload shared by all settings, sweep jaximp.with_payload(arm, mass) instead")
    if payload is not None:
        payload = np.asarray(payload, dtype=float)
        if payload.shape != (n,) or not np.all(np.isfinite(payload) & (payload >= 0)):
            raise JaximpError(f"payload must be {n} finite masses >= 0 (kg), one per setting; got shape {payload.shape}")
        arm = payload_template(arm)
    if walls is not None and len(walls[0]) != n:
        raise JaximpError(f"scene is named in in_axes, so it needs {n} walls, one per setting; got {len(walls[0])}")
    unknown = set(metrics) - set(_metrics.ALL)
    if unknown:
        raise JaximpError(f"unknown metrics {sorted(unknown)}; available: {sorted(_metrics.ALL)}")
    if keep not in ("metrics", "trajectories"):
        raise JaximpError(f"keep must be 'metrics' or 'trajectories', got {keep!r}")
    if not (isinstance(stride, int) and stride >= 1):
        raise JaximpError(f"stride must be a positive integer, got {stride!r}")
    batched = {"q0": q0, "dq0": dq0, "f_ext": f_ext}
    for name in [a for a in in_axes if a in SCENARIO_AXES]:
        value = np.asarray(batched[name], dtype=float) if batched[name] is not None else None
        if value is None or value.shape[0] != n:
            raise JaximpError(f"{name} is named in in_axes, so it needs a leading axis of {n} settings; got {None if value is None else value.shape}")
    # Check one setting's inputs with simulate's own validation (shapes, limits, IK).
    first = {k: (np.asarray(v)[0] if k in in_axes else v) for k, v in batched.items()}
    ref, q0_1, dq0_1, f_1, dt = prepare_inputs(arm, reference, first["q0"], first["dq0"], first["f_ext"], dt)
    dtype = q0_1.dtype
    shared = {"q0": q0_1, "dq0": dq0_1, "f_ext": f_1}
    per_setting_inputs = {}
    for name in SCENARIO_AXES:
        if name in in_axes:
            arr = np.asarray(batched[name], dtype=float)
            if arr.shape[1:] != shared[name].shape or not np.all(np.isfinite(arr)):
                raise JaximpError(f"{name} per setting must have shape ({n}, {', '.join(map(str, shared[name].shape))}) and be finite, got {arr.shape}")
            if name == "q0":
                lo, hi = arm.joint_range.T
                bad = np.flatnonzero(np.any((arr < lo - 1e-9) | (arr > hi + 1e-9), axis=1))
                if bad.size:
                    raise JaximpError(f"q0 of settings {bad[:10].tolist()} is outside the joint limits")
            per_setting_inputs[name] = arr

    n_dev = _devices.count(devices)
    T = len(reference)
    per_bytes = bytes_per_setting(T, arm.nv, jnp.dtype(dtype).itemsize)
    if chunk is None:
        chunk = max(1, int(memory_budget // per_bytes))
    # Equal chunks (least padding), each a multiple of the device count.
    n_chunks = -(-n // max(1, int(min(chunk, n))))
    chunk = -(-n // n_chunks)
    chunk = -(-chunk // n_dev) * n_dev
    report = progress if callable(progress) else (lambda done, total: None)
    if progress is None:
        progress = sys.stderr.isatty()

    names = tuple(metrics)
    F_d_metric = config.wall is not None
    fn = _compiled_chunk(arm, dt, config, names, keep, stride, F_d_metric, tuple(sorted(in_axes)), n_dev, bool(jax.config.jax_enable_x64))
    gains_np = jax.tree_util.tree_map(np.asarray, gains)
    outputs = []
    if save_to is not None:
        save_to = Path(save_to)
        if save_to.suffix != ".npz" or keep != "metrics":
            raise JaximpError(f"save_to must be a .npz path and needs keep='metrics', got {str(save_to)!r} with keep={keep!r}")
        inputs = [*jax.tree_util.tree_leaves(gains_np), *jax.tree_util.tree_leaves(ref)]
        inputs += [per_setting_inputs[k] if k in in_axes else shared[k] for k in SCENARIO_AXES]
        inputs += ([] if payload is None else [payload]) + ([] if walls is None else walls)
        fp = fingerprint(arm, (config, names, float(dt)), inputs)
        earlier = _resume(save_to, fp, n)
        if earlier is not None:
            outputs.append(earlier)
    done = len(outputs[0]["diverged"]) if outputs else 0
    bar = tqdm(total=n, initial=done, desc="sweep", unit="setting", disable=progress is not True, file=sys.stderr,
               postfix=f"{T} steps each, chunks of {chunk} on {n_dev} device(s)")
    start = time.perf_counter()
    for lo in range(done, n, chunk):
        idx = np.arange(lo, lo + chunk)
        idx = np.where(idx < n, idx, lo)  # pad the last chunk with copies of its first setting
        g = cast_gains(jax.tree_util.tree_map(lambda a: a[idx], gains_np))
        args = [ref, g] + [jnp.asarray(per_setting_inputs[k][idx], dtype) if k in in_axes else shared[k] for k in SCENARIO_AXES]
        if payload is not None:
            args.append(jnp.asarray(payload[idx], dtype))
        if walls is not None:
            args.append(tuple(jnp.asarray(a[idx], dtype) for a in walls))
        out = jax.tree_util.tree_map(np.asarray, fn(*args))
        valid = min(chunk, n - lo)
        outputs.append(jax.tree_util.tree_map(lambda a: a[:valid], out))
        done = lo + valid
        if save_to is not None:
            partial = _table(jax.tree_util.tree_map(lambda a: a[:done], gains_np), outputs, 0.0)
            partial._save_npz(save_to, fingerprint=np.array(fp), total=np.array(n))
        bar.update(valid)
        report(done, n)
    bar.close()
    return _table(gains_np, outputs, time.perf_counter() - start)


def _table(gains: Gains, outputs: list, wall_time: float) -> SweepResult:
    merged = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *outputs)
    return SweepResult(
        gains=gains,
        metrics={k: merged[k] for k in merged if k not in ("diverged", "diverged_step", "trajectories")},
        diverged=merged["diverged"],
        diverged_step=merged["diverged_step"],
        trajectories=merged.get("trajectories"),
        wall_time=wall_time,
    )
