"""Small first-order optimisers in optax's style, pure pytrees and jittable.

An optimiser is a :class:`GradientTransformation` pair ``init(params) -> state`` and
``update(grads, state, params) -> (updates, state)``; apply with :func:`apply_updates`. Learning
rates may be a number or a schedule ``step -> rate``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True, eq=False)
class GradientTransformation:
    """An optimiser: ``init(params) -> state`` and ``update(grads, state, params) -> (updates,
    state)``. ``key``: what makes two equal, the built-ins' name and settings, so that a program
    built on one (``jaximp.tune``'s step) is reused for an equal one made again (a notebook cell run
    twice); None: equal only to itself.

    Example:
      >>> adam(0.1) == adam(0.1), adam(0.1) == adam(0.2)
      (True, False)
    """

    init: Callable
    update: Callable
    key: tuple | None = None

    def __eq__(self, other):
        if not isinstance(other, GradientTransformation):
            return NotImplemented
        return self is other or (self.key is not None and self.key == other.key)

    def __hash__(self):
        return id(self) if self.key is None else hash(self.key)


@dataclasses.dataclass(frozen=True)
class constant:
    """Schedule returning ``value`` at every step.

    Example:
      >>> round(float(constant(0.01)(7)), 6)
      0.01
    """

    value: float

    def __call__(self, step):
        return jnp.asarray(self.value, jnp.float32)


@dataclasses.dataclass(frozen=True)
class cosine:
    """Cosine decay from ``init_value`` to ``alpha * init_value`` over ``decay_steps``, then held.

    Example:
      >>> lr = cosine(1.0, 100, alpha=0.1)
      >>> [round(float(lr(k)), 3) for k in (0, 50, 100, 200)]
      [1.0, 0.55, 0.1, 0.1]
    """

    init_value: float
    decay_steps: int
    alpha: float = 0.0

    def __call__(self, step):
        frac = jnp.minimum(step, self.decay_steps) / self.decay_steps
        return self.init_value * ((1 - self.alpha) * 0.5 * (1 + jnp.cos(jnp.pi * frac)) + self.alpha)


def _schedule(lr) -> Callable:
    return lr if callable(lr) else constant(lr)


def _tree_zeros(params):
    return jax.tree_util.tree_map(jnp.zeros_like, params)


class AdamState(NamedTuple):
    count: jax.Array
    mu: object
    nu: object


def adam(learning_rate=1e-3, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> GradientTransformation:
    """Adam (Kingma & Ba 2015) with bias correction.

    Example:
      >>> opt = adam(0.1)
      >>> params = {"x": jnp.array([1.0, -2.0])}
      >>> state = opt.init(params)
      >>> grads = {"x": 2 * params["x"]}   # gradient of |x|^2
      >>> updates, state = opt.update(grads, state, params)
      >>> np.asarray(apply_updates(params, updates)["x"]).round(4)   # each moved by the learning rate
      array([ 0.9, -1.9], dtype=float32)
    """
    lr = _schedule(learning_rate)

    def init(params):
        return AdamState(jnp.zeros((), jnp.int32), _tree_zeros(params), _tree_zeros(params))

    def update(grads, state, params=None):
        del params
        count = state.count + 1
        mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, state.mu, grads)
        nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, state.nu, grads)
        c1 = 1 - b1 ** count.astype(jnp.float32)
        c2 = 1 - b2 ** count.astype(jnp.float32)
        rate = lr(state.count)
        updates = jax.tree_util.tree_map(lambda m, v: -rate * (m / c1) / (jnp.sqrt(v / c2) + eps), mu, nu)
        return updates, AdamState(count, mu, nu)

    return GradientTransformation(init, update, ("adam", learning_rate, b1, b2, eps))


class SgdState(NamedTuple):
    count: jax.Array
    velocity: object


def sgd(learning_rate=1e-2, momentum: float = 0.0, nesterov: bool = False) -> GradientTransformation:
    """Stochastic gradient descent with optional (Nesterov) momentum.

    Example:
      >>> opt = sgd(0.1, momentum=0.9)
      >>> params = jnp.array([1.0])
      >>> updates, _ = opt.update(2 * params, opt.init(params), params)
      >>> apply_updates(params, updates)
      Array([0.8], dtype=float32)
    """
    lr = _schedule(learning_rate)

    def init(params):
        return SgdState(jnp.zeros((), jnp.int32), _tree_zeros(params))

    def update(grads, state, params=None):
        del params
        velocity = jax.tree_util.tree_map(lambda v, g: momentum * v + g, state.velocity, grads)
        direction = jax.tree_util.tree_map(lambda v, g: momentum * v + g, velocity, grads) if nesterov else velocity
        rate = lr(state.count)
        return jax.tree_util.tree_map(lambda d: -rate * d, direction), SgdState(state.count + 1, velocity)

    return GradientTransformation(init, update, ("sgd", learning_rate, momentum, nesterov))


def global_norm(tree):
    """Euclidean norm of all leaves together."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def clip_by_global_norm(max_norm: float) -> GradientTransformation:
    """Scale gradients down so their global norm is at most ``max_norm``.

    Example:
      >>> clip = clip_by_global_norm(1.0)
      >>> updates, _ = clip.update(jnp.array([3.0, 4.0]), clip.init(None), None)
      >>> updates
      Array([0.6, 0.8], dtype=float32)
    """

    def init(params):
        return ()

    def update(grads, state, params=None):
        norm = global_norm(grads)
        scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-30))
        return jax.tree_util.tree_map(lambda g: g * scale, grads), state

    return GradientTransformation(init, update, ("clip_by_global_norm", max_norm))


def chain(*transforms: GradientTransformation) -> GradientTransformation:
    """Apply transformations in order (e.g. clipping, then Adam).

    Example:
      >>> opt = chain(clip_by_global_norm(1.0), adam(cosine(0.5, 100)))
      >>> state = opt.init(jnp.zeros(3))
    """

    def init(params):
        return tuple(t.init(params) for t in transforms)

    def update(grads, state, params=None):
        new_state = []
        for t, s in zip(transforms, state):
            grads, s = t.update(grads, s, params)
            new_state.append(s)
        return grads, tuple(new_state)

    return GradientTransformation(init, update, ("chain", transforms))


def apply_updates(params, updates):
    """``params + updates``, leaf by leaf (updates already carry the sign of a descent step).

    Example:
      >>> apply_updates({"K": jnp.ones(2)}, {"K": jnp.array([0.5, -0.5])})["K"]
      Array([1.5, 0.5], dtype=float32)
    """
    return jax.tree_util.tree_map(lambda p, u: p + u, params, updates)
