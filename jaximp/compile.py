"""jaximp's jit: the one place that chooses XLA compiler options for the public entry points.

XLA's CPU fusion emitters (default since jaxlib 0.7) fuse the deep elementwise chains of a
rigid-body step into single kernels that recompute shared subexpressions, exponentially in the
chain depth: a vmapped MJX step at B=64 ran 50x slower with them. They are switched off per
compiled function, never through global flags, so users' own JAX code is untouched.

JAX accepts compiler options only on a top-level jit. So a function wrapped here, when called
inside someone else's trace (``jax.grad``, ``jax.vmap``, ``jax.jit``), becomes a plain nested
``jax.jit`` of that trace: a differentiated or vmapped call is then still compiled once and
cached, but with XLA's default options. The serial-chain engine is staged so that it does not
need the options (:mod:`jaximp.staging`); MJX does, and :func:`inside` lets ``simulate`` say so.
Under the options derivatives are left unstaged (:func:`derivatives_staged`), faster for small
batches; so they are under any trace when the user's ``XLA_FLAGS`` switch the emitters off for the
whole process (:func:`process_options`), unless those flags also compile the rollout's loop into one
kernel (:func:`loops_hoisted`), where the staged derivative's conditionals cost nothing per kernel.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import os
import threading
from pathlib import Path

import jax

from jaximp.errors import JaximpError

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
_state = threading.local()


def _compiler_options() -> dict:
    return CPU_COMPILER_OPTIONS if jax.default_backend() == "cpu" else {}


def inside() -> bool:
    """True while a function wrapped by :func:`jit` is being traced with jaximp's options."""
    return getattr(_state, "depth", 0) > 0


def process_options() -> bool:
    """True when this process's ``XLA_FLAGS`` switch the CPU fusion emitters off for every
    compilation (``--xla_cpu_use_fusion_emitters=false``, set before JAX started): then any
    ``jax.jit`` compiles as :func:`jit` does. Importing jaximp never sets it."""
    values = [value.lower() for name, value in _xla_flags() if name == "--xla_cpu_use_fusion_emitters"]
    return bool(values) and values[-1] in ("false", "0")  # XLA keeps the last


def _xla_flags() -> list[tuple[str, str]]:
    """This process's ``XLA_FLAGS`` as ``(name, value)`` pairs, in order."""
    return [tuple(flag.split("=", 1)) if "=" in flag else (flag, "") for flag in os.environ.get("XLA_FLAGS", "").split()]


# Loops moving less than this per iteration compile into one kernel (XLA:CPU's small-while-loop
# hoisting; its default leaves the rollout's scan as ~400 kernels a step, each with a fixed cost).
SMALL_LOOP_BYTES = 10_000_000
PROCESS_FLAGS = ("--xla_cpu_use_fusion_emitters=false",
                 f"--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES}")


def use_process_flags() -> str:
    """Add jaximp's XLA flags to this process's ``XLA_FLAGS``: the fusion emitters off (so every
    ``jax.jit`` compiles as :func:`jit` does, see :func:`process_options`) and the rollout's loop
    compiled into one kernel, which runs small batches several times faster but makes gradients
    compile several times longer, too long for tuning by gradient (:func:`jaximp.tune` warns; the
    README's "Process flags"). A flag the user already set is left as it is. XLA reads its flags
    once, so call this right after ``import jaximp``, before any JAX computation; ``jaximp
    simulate`` does. They apply to every program of the process, which is why importing jaximp
    does not set them.

    Returns:
      the ``XLA_FLAGS`` now set.

    Raises:
      JaximpError: JAX has already started without them (restart the process or kernel and call
      this first).
    """
    from jax._src import xla_bridge  # the one place that tells whether XLA has read its flags

    current = os.environ.get("XLA_FLAGS", "")
    names = {name for name, _ in _xla_flags()}
    missing = [flag for flag in PROCESS_FLAGS if flag.split("=")[0] not in names]
    if missing and xla_bridge.backends_are_initialized():
        raise JaximpError("too late to set jaximp's XLA flags: JAX has already started. Call "
                          "jaximp.compile.use_process_flags() right after importing jaximp, before any computation "
                          f"(restart the kernel in a notebook), or start Python with XLA_FLAGS=\"{' '.join(PROCESS_FLAGS)}\"")
    os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()
    return os.environ["XLA_FLAGS"]


def options_in_effect() -> bool:
    """Whether what is traced now will compile without the fusion emitters: inside :func:`jit`,
    or anywhere under :func:`process_options`."""
    return inside() or process_options()


def loops_hoisted() -> bool:
    """True when this process's ``XLA_FLAGS`` compile a rollout's loop into one kernel: an
    ``xla_cpu_small_while_loop_byte_threshold`` of 1 MB or more in ``--xla_backend_extra_options``
    (the smallest measured to hoist the PUMA's rollout; :func:`use_process_flags` sets
    :data:`SMALL_LOOP_BYTES`). XLA keeps the last ``--xla_backend_extra_options``."""
    values = [value for name, value in _xla_flags() if name == "--xla_backend_extra_options"]
    options = dict(option.split("=", 1) for option in (values[-1].split(",") if values else []) if "=" in option)
    threshold = options.get("xla_cpu_small_while_loop_byte_threshold", "").strip()
    return threshold.isdigit() and int(threshold) >= 1_000_000


# Without hoisted loops the staged derivative's conditionals, a few hundred kernels more per step
# each with a fixed cost, pay only from about this many rows per device (the PUMA's checkpointed
# gradient at B = 1: 3x a forward run against 12x staged).
STAGED_FROM_ROWS = 48


def stage_derivatives_for(rows: int) -> bool:
    """Whether a gradient of ``rows`` rollouts per device is faster with staged derivatives
    (:func:`staged_derivatives`): always with hoisted loops (:func:`loops_hoisted`; T = 1000, f32,
    2 cores: 2.5x faster at 8 rows, 3.5x at 32, 4.2x at 64, level at 1), where the conditionals
    cost nothing per kernel; otherwise from :data:`STAGED_FROM_ROWS`."""
    return loops_hoisted() or rows >= STAGED_FROM_ROWS


def derivatives_staged() -> bool:
    """Whether :func:`jaximp.staging.staged` stages derivatives now: inside
    :func:`staged_derivatives`, what that says; with hoisted loops (:func:`loops_hoisted`), yes;
    otherwise only where :func:`options_in_effect` is not. Under its compiler options the plain
    derivative is safe, and for a few rows faster (:func:`stage_derivatives_for`)."""
    chosen = getattr(_state, "staged", None)
    if chosen is not None:
        return chosen
    return loops_hoisted() or not options_in_effect()


@contextlib.contextmanager
def _chosen(name: str, on: bool):
    """A tracing choice ``name`` set to ``on`` for the block (this thread's; nested blocks restore it)."""
    before = getattr(_state, name, None)
    setattr(_state, name, bool(on))
    try:
        yield
    finally:
        setattr(_state, name, before)


def staged_derivatives(on: bool):
    """Stage (``True``) or not (``False``) the derivatives of pieces traced in this block."""
    return _chosen("staged", on)


# Below this many rows per device a step with sensors observes the true and the measured state
# as one vmapped pair (jaximp.rollout): half the observation's kernels, for a step's arithmetic
# that grows by an eighth to a fifth (four fifths of it the measured state's mass matrix, which
# only the "full" law reads; README, "One observation for the true and the measured state"). Measured
# on the realistic PUMA, T = 1000, f32, 2 cores, the pair against two observations: forward 0.37-0.43x
# the time at 1 row, 0.64-0.76x at 64, level at 128, 1.1-1.35x at 256-512; gradients 0.6-0.7x
# at 1 row, 0.85-0.9x at 64 (staged) but 1.05-1.32x at 32 (plain; tune pairs only staged ones);
# traced and compiled 5-35 % sooner.
PAIRED_BELOW_ROWS = 128


def observations_paired() -> bool:
    """Whether a step with sensors traced now observes the true and the measured state as one
    pair: inside :func:`paired_observations`, what that says; otherwise yes (one run, a gradient,
    a user's own ``vmap``)."""
    chosen = getattr(_state, "paired", None)
    return True if chosen is None else chosen


def paired_observations(on: bool):
    """Pair (``True``) or not (``False``) the observations of steps traced in this block; the
    batched entry points choose by rows per device (:data:`PAIRED_BELOW_ROWS`)."""
    return _chosen("paired", on)


@contextlib.contextmanager
def _tracing():
    _state.depth = getattr(_state, "depth", 0) + 1
    try:
        yield
    finally:
        _state.depth -= 1


@contextlib.contextmanager
def _collector_paused():
    """Python's cyclic garbage collector paused: tracing a rollout's gradient makes millions of
    short-lived objects, and the collector's passes over them took a sixth of the trace (the
    contact task's gradient step: 11.7 s against 10.0 s paused)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _traced_by(fn, *contexts):
    """``fn`` called inside the ``contexts`` (context manager factories)."""
    @functools.wraps(fn)
    def traced(*args, **kw):
        with contextlib.ExitStack() as stack:
            for context in contexts:
                stack.enter_context(context())
            return fn(*args, **kw)

    return traced


def jit(fn=None, **kwargs):
    """``jax.jit`` with jaximp's compiler options (decorator or call); see the module docstring.

    Example:
      >>> fast_grad = jaximp.jit(jax.grad(loss))   # loss(gains) calls jaximp.simulate  # doctest: +SKIP
    """
    if fn is None:
        return functools.partial(jit, **kwargs)
    # Inside a foreign trace: one nested jit per derivative-staging choice (see
    # derivatives_staged), since JAX caches a nested jit's trace by its function
    # and would hand the plain derivative made for jaximp's options to a default compile
    # (each call of _traced_by is a new function).
    nested = {flag: jax.jit(_traced_by(fn, _collector_paused), **kwargs) for flag in (False, True)}
    kwargs.setdefault("compiler_options", _compiler_options())

    compiled = jax.jit(_traced_by(fn, _tracing, _collector_paused), **kwargs)

    @functools.wraps(fn)
    def call(*args, **kw):
        leaves = jax.tree_util.tree_leaves((args, kw))
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return nested[derivatives_staged()](*args, **kw)
        return compiled(*args, **kw)

    call.lower = compiled.lower
    return call


CACHE_ENV = "JAXIMP_NO_CACHE"


def cache_folder() -> Path:
    """Where :func:`persistent_cache` keeps compiled programs by default:
    ``$XDG_CACHE_HOME/jaximp``, else ``~/.cache/jaximp``."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaximp"


def persistent_cache(folder=None) -> Path:
    """Keep compiled programs on disk, so that a new process with the same arm, options and shapes
    loads them instead of compiling again (JAX's persistent compilation cache; the command line
    turns it on, a notebook calls ``jaximp.compile.persistent_cache()`` once, before its first run).
    Every program is kept, however fast it compiled: jaximp's many small ones add up.

    Returns:
      the cache folder (``folder``, default :func:`cache_folder`).
    """
    folder = Path(folder) if folder is not None else cache_folder()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return folder
