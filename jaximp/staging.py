"""Staging: computing a piece of the step once, in forward and in reverse mode.

XLA's CPU fusion copies cheap producers into every consumer, so in the unrolled, scalar code of a
rigid-body step each output would recompute everything before it (the sines of the chain about
35 times per PUMA step; with the fusion emitters that are XLA's default since jaxlib 0.7 the
compile time grows exponentially instead). No fusion crosses a conditional, so :func:`staged`
puts a piece behind ``lax.cond(token, ...)``, and so does its derivative: the JVP is a second
conditional, whose transpose (reverse mode) is a conditional again. The whole program, gradient
included, is then safe under plain ``jax.jit``/``jax.grad`` without jaximp's compiler options.
Under those options (:func:`jaximp.jit`) the derivative is left plain unless asked for
(:func:`jaximp.compile.derivatives_staged`): each conditional has a fixed cost, which dominates
small batches; where XLA compiles the whole loop into one kernel
(:func:`jaximp.compile.loops_hoisted`) that cost is gone, and derivatives are staged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import compile as _compile
from jaximp import linalg
from jaximp.linalg import is_constant


def staged(fn, token, *args, tangent=None):
    """``fn(*args)``, computed behind ``lax.cond(token, ...)`` when a ``token`` is given.

    ``token`` is a traced boolean, True at run time and not batched (the rollout passes
    ``k >= 0`` of its step index); a batched one turns the cond into a select, still correct.
    ``token=None`` computes ``fn`` plainly. Python numbers among the arguments and results stay
    outside the conditional, so constants keep folding across pieces. The derivative is staged
    where :func:`jaximp.compile.derivatives_staged` says so (decided when ``staged`` is called).
    ``tangent(args, dargs, out) -> dout``, if given, is the derivative to use
    instead of differentiating ``fn`` (trees like ``args`` and ``fn``'s result; constants'
    tangents are ``0.0``); it is linear in ``dargs``, and applies with or without a token.
    """
    if token is None and tangent is None:
        return fn(*args)
    stage_derivative = _compile.derivatives_staged()
    leaves, tree = jax.tree_util.tree_flatten(args)
    traced = [i for i, leaf in enumerate(leaves) if not is_constant(leaf)]
    out_info = {}

    def inner(*xs):
        full = list(leaves)
        for i, x in zip(traced, xs):
            full[i] = x
        out_leaves, out_info["tree"] = jax.tree_util.tree_flatten(fn(*jax.tree_util.tree_unflatten(tree, full)))
        if "where" not in out_info:
            # Decided on the first trace and kept: each distinct traced result leaves the
            # conditional once (a symmetric matrix's entries are shared), numbers stay outside.
            unique, out_info["where"], out_info["pick"] = {}, [], []
            for i, leaf in enumerate(out_leaves):
                if is_constant(leaf):
                    out_info["where"].append((True, leaf))
                else:
                    if id(leaf) not in unique:
                        unique[id(leaf)] = len(unique)
                        out_info["pick"].append(i)
                    out_info["where"].append((False, unique[id(leaf)]))
        picked = [out_leaves[i] for i in out_info["pick"]]
        out_info.setdefault("shapes", [jax.ShapeDtypeStruct(jnp.shape(o), jnp.result_type(o)) for o in picked])
        return picked

    xs = [leaves[i] for i in traced]

    def result_shapes():
        # Known from inner's first trace (lax.cond traces its true branch first); else traced for them.
        return out_info["shapes"] if "shapes" in out_info else jax.eval_shape(inner, *xs)

    zeros = lambda *_: [jax.lax.full(s.shape, 0, s.dtype) for s in result_shapes()]  # noqa: E731

    @jax.custom_jvp
    def run(token, *xs):
        return jax.lax.cond(token, inner, zeros, *xs) if token is not None else inner(*xs)

    inexact = lambda a: jnp.issubdtype(a.dtype, jnp.inexact)  # noqa: E731  (ints have float0 tangents)
    float0 = lambda a: np.zeros(a.shape, jax.dtypes.float0)  # noqa: E731

    @run.defjvp
    def _(primals, tangents):
        token, *xs = primals
        shapes = result_shapes()
        floats = [i for i, x in enumerate(xs) if inexact(x)]
        float_out = [i for i, s in enumerate(shapes) if inexact(s)]

        def jvp(xs, dxs):
            full = [float0(x) for x in xs]
            for i, dx in zip(floats, dxs):
                full[i] = dx
            if tangent is None:
                out, dout = jax.jvp(inner, tuple(xs), tuple(full))
            else:
                out = inner(*xs)
                dout = _tangent(xs, full, out)
            return out, [dout[i] for i in float_out]

        def _tangent(xs, dxs, out):
            args, dargs = list(leaves), [0.0] * len(leaves)
            for i, x, dx in zip(traced, xs, dxs):
                args[i] = x
                dargs[i] = dx if inexact(x) else 0.0
            tree_out = out_info["tree"]
            out_full = [w if const else out[w] for const, w in out_info["where"]]
            dout = jax.tree_util.tree_leaves(tangent(jax.tree_util.tree_unflatten(tree, args), jax.tree_util.tree_unflatten(tree, dargs),
                                                     jax.tree_util.tree_unflatten(tree_out, out_full)))
            return [jnp.broadcast_to(jnp.asarray(dout[i], s.dtype), s.shape) for i, s in zip(out_info["pick"], shapes)]

        dxs = [tangents[1 + i] for i in floats]
        if stage_derivative and token is not None:
            def none(*_):
                z = zeros()
                return z, [z[i] for i in float_out]

            out, dout = jax.lax.cond(token, jvp, none, xs, dxs)
        else:
            out, dout = jvp(xs, dxs)
        full = [float0(s) for s in shapes]
        for i, d in zip(float_out, dout):
            full[i] = d
        return out, full

    outs = run(token, *xs)
    return jax.tree_util.tree_unflatten(out_info["tree"], [w if const else outs[w] for const, w in out_info["where"]])


def spd_factor(token, A):
    """The Cholesky factor of an SPD ``A`` (nested lists of scalars), staged and without a
    derivative: for :func:`spd_solve`, which differentiates through ``A`` instead."""
    return staged(linalg.cholesky, token, jax.tree_util.tree_map(lambda a: a if is_constant(a) else jax.lax.stop_gradient(a), A))


def spd_solve(token, factor, A, columns):
    """``[A^-1 b for b in columns]`` (lists of n scalars) given ``factor = spd_factor(token, A)``,
    staged, with the derivative :func:`jaximp.linalg.solve_columns_tangent` (exact: the factor's
    own derivative is never needed)."""
    return staged(linalg.solve_columns, token, factor, A, columns, tangent=linalg.solve_columns_tangent)


def stager(token):
    """``stage(fn, *args)``: :func:`staged` with this ``token`` (a plain call when it is None)."""
    return lambda fn, *args: staged(fn, token, *args)
