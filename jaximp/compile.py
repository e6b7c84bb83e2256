"""jaximp's jit: the one place that chooses XLA compiler options for the public entry points.

XLA's CPU fusion emitters (default since jaxlib 0.7) fuse the deep elementwise chains of a
rigid-body step into single kernels that recompute shared subexpressions, exponentially in the
chain depth: a vmapped MJX step at B=64 ran 50x slower with them. They are switched off per
compiled function, never through global flags, so users' own JAX code is untouched.

JAX accepts compiler options only on a top-level jit. So a function wrapped here, when called
inside someone else's trace (``jax.grad``, ``jax.vmap``, ``jax.jit``), runs as the plain function
and joins that trace; wrap the outermost function in :func:`jit` to get the options there too.
"""

from __future__ import annotations

import functools

import jax

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def _compiler_options() -> dict:
    return CPU_COMPILER_OPTIONS if jax.default_backend() == "cpu" else {}


def jit(fn=None, **kwargs):
    """``jax.jit`` with jaximp's compiler options (decorator or call); see the module docstring.

    Example:
      >>> fast_grad = jaximp.jit(jax.grad(loss))   # loss(gains) calls jaximp.simulate  # doctest: +SKIP
    """
    if fn is None:
        return functools.partial(jit, **kwargs)
    kwargs.setdefault("compiler_options", _compiler_options())
    compiled = jax.jit(fn, **kwargs)

    @functools.wraps(fn)
    def call(*args, **kw):
        leaves = jax.tree_util.tree_leaves((args, kw))
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return fn(*args, **kw)
        return compiled(*args, **kw)

    call.lower = compiled.lower
    return call
