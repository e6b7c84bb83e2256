"""Small matrix products written as broadcast multiply-and-sum.

Under ``vmap`` a ``jnp.matmul`` of tiny matrices becomes a batched dot that XLA's CPU backend runs
slowly; the same product as elementwise multiplies and a short reduction fuses with its
neighbours. Used on the per-step hot path.
"""

import jax.numpy as jnp


def matvec(A, x):
    """``A @ x`` for ``A (..., m, n)``, ``x (..., n)``."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def rmatvec(A, x):
    """``A.T @ x`` for ``A (..., m, n)``, ``x (..., m)``."""
    return jnp.sum(A * x[..., :, None], axis=-2)


def matmul_t(A, B):
    """``A @ B.T`` for ``A (..., m, k)``, ``B (..., n, k)``."""
    return jnp.sum(A[..., :, None, :] * B[..., None, :, :], axis=-1)
