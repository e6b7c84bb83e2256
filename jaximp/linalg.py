"""Small linear algebra written out entry by entry: matrix products on arrays, and scalar
helpers, an unrolled Cholesky solve and a smallest-eigenvalue estimate on nested lists of
scalars (the per-step code of the fast path and the laws; no LAPACK call).

Under ``vmap`` a ``jnp.matmul`` of tiny matrices becomes a batched dot, and a ``jnp.sum`` over a
tiny axis a reduction, both of which XLA's CPU backend runs slowly (a J^T f of a 6 x 6 Jacobian
cost more than a whole rigid-body pass). Written as sums of products of entries, every entry is
elementwise over the batch: it fuses with its neighbours, and a matrix stacked from scalars is
never built. For the small, static shapes of the per-step hot path only.

Entries are taken with :func:`unstack` (``lax.split``), whose transpose in reverse mode is a
concatenation. Static slices would transpose to zero pads, and XLA's CPU pad kernels crashed
(jaxlib 0.10.2, fusion emitters off) on the gradients of a rollout built that way.
"""

import functools
import math
import operator

import jax
import jax.numpy as jnp
import numpy as np


def unstack(x, axis: int = 0) -> list:
    """The slices of ``x`` along ``axis`` (static size), each without that axis."""
    axis = axis % x.ndim
    return [jnp.squeeze(p, axis) for p in jax.lax.split(x, [1] * x.shape[axis], axis=axis)]


def entries(A) -> list:
    """``A (..., m, n)`` as nested lists ``[i][j]`` of ``(...)`` arrays."""
    return [unstack(row, -1) for row in unstack(A, -2)]


def is_constant(x) -> bool:
    """A Python number: a model constant, folded at trace time by the scalar helpers below."""
    return isinstance(x, (int, float))


# Scalar helpers for code unrolled over tuples of scalars (the serial-chain engine, the laws'
# small solves). Constants are folded at trace time: XLA keeps ``x * 0.0`` (it is NaN for
# x = inf), and the axis-aligned frames of real arms are mostly zeros and ones, so folding
# removes about half of a step's operations, forward and in every derivative.


def _binary(lax_op, py_op, a, b):
    """``a op b`` of two traced scalars, or of a traced scalar and a number, through lax's
    primitive when their types agree: jnp's operators dispatch through a jitted function on every
    call, which cost a fifth of tracing a rigid-body step's gradient. Other operands (weak types,
    mixed shapes or dtypes) keep Python's operator and its promotion rules."""
    ta, tb = getattr(a, "aval", None), getattr(b, "aval", None)
    if ta is None and tb is not None and isinstance(a, float) and tb.dtype.kind == "f" and not tb.weak_type:
        return lax_op(np.asarray(a, tb.dtype), b)
    if tb is None and ta is not None and isinstance(b, float) and ta.dtype.kind == "f" and not ta.weak_type:
        return lax_op(a, np.asarray(b, ta.dtype))
    if ta is not None and tb is not None and ta.shape == tb.shape and ta.dtype == tb.dtype and not (ta.weak_type or tb.weak_type):
        return lax_op(a, b)
    return py_op(a, b)


def mul(a, b):
    if is_constant(b):
        a, b = b, a
    if is_constant(a):
        if is_constant(b):
            return float(a * b)
        if a == 0:
            return 0.0
        if a == 1:
            return b
        if a == -1:
            return neg(b)
        a = float(a)
    return _binary(jax.lax.mul, operator.mul, a, b)


def _add(a, b):
    return _binary(jax.lax.add, operator.add, a, b)


def total(*terms):
    """Sum of scalars, constants folded (0.0 when every term is a zero constant)."""
    const = sum(float(t) for t in terms if is_constant(t))
    traced = [t for t in terms if not is_constant(t)]
    if not traced:
        return const
    out = functools.reduce(_add, traced)
    return _add(out, const) if const else out


def neg(a):
    if is_constant(a):
        return -float(a)
    aval = getattr(a, "aval", None)
    return jax.lax.neg(a) if aval is not None and not aval.weak_type else -a


def minus(a, b):
    if is_constant(b):
        return total(a, -float(b))
    if is_constant(a):
        return neg(b) if a == 0 else _binary(jax.lax.sub, operator.sub, float(a), b)
    return _binary(jax.lax.sub, operator.sub, a, b)


def cholesky(A):
    """Unrolled Cholesky factor of an SPD ``A`` (n x n nested lists of scalars): ``(L, inv)`` with
    ``inv[i] = 1 / L[i][i]`` (multiplications fuse with their neighbours, XLA keeps divisions apart)."""
    n = len(A)
    L = [[None] * n for _ in range(n)]
    inv = [None] * n
    for i in range(n):
        for j in range(i + 1):
            acc = minus(A[i][j], total(*(mul(L[i][k], L[j][k]) for k in range(j))))
            if i == j:
                inv[i] = 1.0 / math.sqrt(acc) if is_constant(acc) else jax.lax.rsqrt(acc)
                L[i][i] = mul(acc, inv[i])
            else:
                L[i][j] = mul(acc, inv[j])
    return L, inv


def solve_factored(factor, b):
    """``x`` with ``L L^T x = b`` for ``factor = cholesky(A)`` and a list ``b`` of n scalars."""
    L, inv = factor
    n = len(L)
    y = [None] * n
    for i in range(n):
        y[i] = mul(minus(b[i], total(*(mul(L[i][k], y[k]) for k in range(i)))), inv[i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = mul(minus(y[i], total(*(mul(L[k][i], x[k]) for k in range(i + 1, n)))), inv[i])
    return x


def solve_columns(factor, A, columns):
    """``[A^-1 b for b in columns]`` for ``factor = cholesky(A)``; ``A`` itself is not read here, only
    by :func:`solve_columns_tangent` (the pair is one solve with its derivative)."""
    del A
    return [solve_factored(factor, b) for b in columns]


def solve_columns_tangent(args, dargs, X):
    """Derivative of :func:`solve_columns` through ``A`` and the columns, the factor reused:
    ``dX = A^-1 (dB - dA X)``. Differentiating the unrolled factorisation instead costs more than
    the rest of a rigid-body step, in both modes."""
    factor, _, _ = args
    _, dA, dB = dargs
    n = len(dA)
    return [solve_factored(factor, [minus(db[i], total(*(mul(dA[i][j], x[j]) for j in range(n)))) for i in range(n)])
            for db, x in zip(dB, X)]


def matvec(A, x):
    """``A @ x`` for ``A (..., m, n)``, ``x (..., n)``."""
    a, v = entries(A), unstack(x, -1)
    return jnp.stack([total(*(a_ij * v_j for a_ij, v_j in zip(row, v))) for row in a], axis=-1)


def rmatvec(A, x):
    """``A.T @ x`` for ``A (..., m, n)``, ``x (..., m)``."""
    a, v = entries(A), unstack(x, -1)
    return jnp.stack([total(*(a[i][j] * v[i] for i in range(len(a)))) for j in range(len(a[0]))], axis=-1)


def matmul_t(A, B):
    """``A @ B.T`` for ``A (..., m, k)``, ``B (..., n, k)``."""
    a, b = entries(A), entries(B)
    return jnp.stack([jnp.stack([total(*(x * y for x, y in zip(ra, rb))) for rb in b], axis=-1) for ra in a], axis=-2)


def gram(J) -> list:
    """``J J^T`` of ``J (6, n)`` as nested lists of entries (symmetric, each computed once)."""
    a = entries(J)
    G = [[None] * len(a) for _ in a]
    for i in range(len(a)):
        for j in range(i + 1):
            G[i][j] = G[j][i] = total(*(x * y for x, y in zip(a[i], a[j])))
    return G


def smallest_eigenvalue(A, iterations: int = 8, shift: float = 1e-6, stage=None):
    """An estimate of the smallest eigenvalue of a symmetric positive semi-definite ``A`` (nested
    lists of entries), by inverse iteration without any LAPACK call: ``A + shift I`` factored
    once (unrolled Cholesky), ``iterations`` solves from a fixed start, then the Rayleigh
    quotient. Never below the true value (a Rayleigh quotient), exact to rounding where the
    smallest eigenvalue is well separated from the next (near a singularity, where it matters),
    smooth and differentiable; ``shift`` keeps the factorisation finite at an exact singularity.
    ``stage(fn, *args)``, if given, runs the factorisation and each iteration (e.g.
    :func:`jaximp.staging.stager`), so that a fusing compiler computes each once.
    """
    stage = stage or (lambda fn, *args: fn(*args))
    n = len(A)
    shifted = [[total(A[i][j], shift if i == j else 0.0) for j in range(n)] for i in range(n)]
    factor = stage(cholesky, shifted)

    def iteration(factor, v):
        w = solve_factored(factor, v)
        scale = jax.lax.rsqrt(total(*(x * x for x in w)))
        return [x * scale for x in w]

    v = [1.0 / math.sqrt(n)] * n
    for _ in range(iterations):
        v = stage(iteration, factor, v)
    Av = [total(*(mul(A[i][j], v[j]) for j in range(n))) for i in range(n)]
    return jnp.maximum(total(*(x * y for x, y in zip(v, Av))), 0.0)
