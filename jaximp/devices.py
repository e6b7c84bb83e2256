"""Using every CPU core: JAX runs a jitted CPU program on one core unless the host is split into
several JAX devices, which must be decided before JAX starts its backend.

Importing jaximp changes nothing; :func:`use_cpu_cores` is the one opt-in call (the CLI makes it
for you). jaximp's sweeps then shard their batch across ``jax.local_devices()``.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from jaximp import compile as _compile
from jaximp.errors import JaximpError


def use_cpu_cores(n: int | None = None) -> int:
    """Split the CPU into ``n`` JAX devices (default: the cores this process may use).

    Call it right after ``import jax``/``import jaximp``, before any JAX computation.

    Returns:
      the number of CPU devices now configured.

    Raises:
      JaximpError: JAX has already started (it is too late: restart the kernel or process and call
      this first), or ``n`` is not a positive integer.

    Example:
      >>> import jax, jaximp                    # doctest: +SKIP
      >>> jaximp.use_cpu_cores()               # doctest: +SKIP
      2
    """
    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if not (isinstance(n, int) and n >= 1):
        raise JaximpError(f"n must be a positive number of devices, got {n!r}")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError as exc:
        have = len(jax.devices("cpu"))
        raise JaximpError(
            f"too late to split the CPU into {n} devices: JAX has already started with {have}. Call "
            "jaximp.use_cpu_cores() right after importing jax, before any computation (restart the "
            "kernel in a notebook)."
        ) from exc
    return n


def count(devices: int | None) -> int:
    """How many of this process's devices (``jax.local_devices()``) to shard across: all of them
    by default, else ``devices``, checked."""
    local = len(jax.local_devices())
    n = local if devices is None else devices
    if not (isinstance(n, (int, np.integer)) and 1 <= n <= local):
        raise JaximpError(f"devices must be between 1 and {local}, got {devices!r}")
    return int(n)


def shard_batch(fn, n_devices: int, in_axes: tuple, paired: bool | None = None):
    """``fn``, a function batched along axis 0 of the arguments whose ``in_axes`` entry is 0 (the
    others are shared), run with that axis split over the first ``n_devices`` devices (unchanged
    for one). The batch must be a multiple of ``n_devices``; outputs are batched along axis 0.
    ``paired``: whether its steps observe the true and the measured state as one pair
    (:func:`jaximp.compile.paired_observations`); by default below
    :data:`jaximp.compile.PAIRED_BELOW_ROWS` rows per device."""
    if n_devices > 1:
        mesh = Mesh(np.array(jax.local_devices()[:n_devices]), ("batch",))
        specs = tuple(PartitionSpec() if a is None else PartitionSpec("batch") for a in in_axes)
        # A rollout's scan carry mixes batched and unbatched values; skip the varying-axes check.
        fn = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=PartitionSpec("batch"), check_vma=False)

    def batched(*args):
        # The step's tracing choices that depend on the rows each device runs.
        leaves = jax.tree_util.tree_leaves([arg for arg, axis in zip(args, in_axes) if axis == 0])
        rows = leaves[0].shape[0] // n_devices if leaves else 1
        with _compile.paired_observations(rows < _compile.PAIRED_BELOW_ROWS if paired is None else paired):
            return fn(*args)

    return batched
