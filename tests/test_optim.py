"""Our optimisers against a NumPy Adam, and on a quadratic and Rosenbrock."""

import jax
import jax.numpy as jnp
import numpy as np

from jaximp import optim


def run(opt, loss, x0, steps):
    x, state = jnp.asarray(x0), opt.init(jnp.asarray(x0))

    @jax.jit
    def step(x, state):
        g = jax.grad(loss)(x)
        updates, state = opt.update(g, state, x)
        return optim.apply_updates(x, updates), state

    for _ in range(steps):
        x, state = step(x, state)
    return np.asarray(x)


def rosenbrock(x):
    return (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2


def test_adam_matches_numpy_step_for_step():
    lr, b1, b2, eps = 0.01, 0.9, 0.999, 1e-8
    opt = optim.adam(lr, b1, b2, eps)
    x = jnp.array([-1.5, 2.0])
    state = opt.init(x)
    xn, m, v = np.array([-1.5, 2.0]), np.zeros(2), np.zeros(2)
    grad = jax.jit(jax.grad(rosenbrock))
    for t in range(1, 51):
        g = np.asarray(grad(jnp.asarray(xn)), dtype=np.float64)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        xn = xn - lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
        updates, state = opt.update(grad(x), state, x)
        x = optim.apply_updates(x, updates)
        np.testing.assert_allclose(np.asarray(x), xn, rtol=1e-5, atol=1e-6)


def test_converge_on_quadratic_and_rosenbrock():
    A = jnp.array([[3.0, 0.5], [0.5, 1.0]])
    quad = lambda x: 0.5 * x @ A @ x  # noqa: E731
    np.testing.assert_allclose(run(optim.adam(0.1), quad, [3.0, -2.0], 300), 0, atol=1e-3)
    np.testing.assert_allclose(run(optim.sgd(0.1, momentum=0.9), quad, [3.0, -2.0], 300), 0, atol=1e-4)
    np.testing.assert_allclose(run(optim.sgd(0.1, momentum=0.9, nesterov=True), quad, [3.0, -2.0], 300), 0, atol=1e-4)
    opt = optim.chain(optim.clip_by_global_norm(10.0), optim.adam(optim.cosine(0.02, 4000, alpha=0.05)))
    np.testing.assert_allclose(run(opt, rosenbrock, [-1.2, 1.0], 4000), [1.0, 1.0], atol=2e-2)


def test_clipping_and_schedules():
    clip = optim.clip_by_global_norm(1.0)
    g, _ = clip.update({"a": jnp.array([3.0]), "b": jnp.array([4.0])}, clip.init(None))
    np.testing.assert_allclose(optim.global_norm(g), 1.0, rtol=1e-6)
    sched = optim.cosine(1.0, 10, alpha=0.1)
    np.testing.assert_allclose([sched(0), sched(10), sched(20)], [1.0, 0.1, 0.1], rtol=1e-6)


def test_optimisers_made_again_with_the_same_settings_are_equal():
    """So that jaximp.tune keeps its program for an optimiser made again (a cell run twice)."""
    made = lambda: optim.chain(optim.clip_by_global_norm(10.0), optim.adam(optim.cosine(0.02, 400, alpha=0.05)))  # noqa: E731
    assert made() == made() and hash(made()) == hash(made())
    assert optim.sgd(0.1, momentum=0.9) == optim.sgd(0.1, momentum=0.9)
    for other in (optim.adam(0.1), optim.adam(0.02, b1=0.8), optim.adam(optim.constant(0.02)), optim.adam(optim.cosine(0.02, 400)),
                  optim.sgd(0.02), optim.clip_by_global_norm(10.0), optim.chain(optim.adam(optim.cosine(0.02, 400, alpha=0.05)))):
        assert other != made()
    assert optim.sgd(0.1) != optim.sgd(0.1, momentum=0.9) != optim.sgd(0.1, momentum=0.9, nesterov=True)
    # One of the user's own, from functions: equal only to itself.
    adam = optim.adam(0.1)
    own = optim.GradientTransformation(adam.init, adam.update)
    assert own == own and own != optim.GradientTransformation(adam.init, adam.update) and own != adam
