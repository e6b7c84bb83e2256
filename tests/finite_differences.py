"""Derivatives against central finite differences, all compiled by ``jaximp.jit``.

``jax.test_util.check_grads`` of a ``jaximp.jit`` function differentiates it from outside, so its
derivative programs compile with XLA's default options, in the staged form: two compilations in
reverse mode, a third in forward mode. This check asks check_grads' first-order question, one
random direction per mode, of derivatives compiled under jaximp's options (the kinematics'
gradient test took 108 s of CPU with it for the PUMA's pose and Jacobian, 182 s with
check_grads; through joint friction's rollouts it made no difference, and those keep check_grads)."""

import jax
import jax.numpy as jnp
import numpy as np

import jaximp


def central_difference(fn, args, direction, eps=1e-6):
    """``(fn(args + eps d) - fn(args - eps d)) / (2 eps)`` for a scalar ``fn``: ``direction`` has
    one array per argument, or None for an argument held fixed."""
    def moved(sign):
        return float(fn(*(a if d is None else a + sign * eps * d for a, d in zip(args, direction))))

    return (moved(1) - moved(-1)) / (2 * eps)


def check_directional_derivatives(fn, args, modes=("rev",), eps=1e-6, rtol=1e-4, atol=1e-5, seed=0):
    """``fn(*args)`` (``args`` arrays; outputs any tree of arrays, contracted with fixed random
    weights to one number): its derivative along a random direction of ``args``, by reverse
    (``"rev"``) and forward (``"fwd"``) mode, against the central difference along it with step
    ``eps``."""
    rng = np.random.default_rng(seed)
    direction = tuple(jnp.asarray(rng.normal(size=np.shape(a)), jnp.result_type(a)) for a in args)
    shapes = jax.eval_shape(fn, *args)
    weights = jax.tree_util.tree_map(lambda s: jnp.asarray(rng.normal(size=s.shape), s.dtype), shapes)

    def loss(*a):
        return sum(jnp.vdot(w, out) for w, out in zip(jax.tree_util.tree_leaves(weights), jax.tree_util.tree_leaves(fn(*a))))

    expected = central_difference(jaximp.jit(loss), args, direction, eps)
    derivative = {
        "rev": lambda: sum(float(jnp.vdot(g, d)) for g, d in zip(jaximp.jit(jax.grad(loss, argnums=tuple(range(len(args)))))(*args), direction)),
        "fwd": lambda: float(jaximp.jit(lambda *a: jax.jvp(loss, a, direction)[1])(*args)),
    }
    for mode in modes:
        np.testing.assert_allclose(derivative[mode](), expected, rtol=rtol, atol=atol, err_msg=mode)
