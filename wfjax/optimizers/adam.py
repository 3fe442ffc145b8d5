"""Gradient descent with optax's Adam through the simulator, projected onto the gain bounds.

One walker: each generation asks for its current gains, the driver returns the fitness
and its gradient (``jax.vjp`` through the rollout; see ``wfjax._gradient`` for how kinks
are differentiated), and ``tell`` takes an Adam step and clips the gains to the bounds
(projected gradient descent). The learning rate follows an optax schedule over the run:
``constant``, ``cosine`` (cosine decay to 1% of the rate) or ``exponential`` (to 1%).
It starts at ``adam.start`` or, by default, at the centre of the bounds. ``aca+adam`` starts
it instead at the ACA's best gains (see ``wfjax._tune``).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from wfjax.optimizers.base import Optimizer, register


class AdamState(NamedTuple):
    """Attributes: gains (1, 3) float32, the walker; opt_state: optax's Adam state."""

    gains: jax.Array
    opt_state: Any


def schedule(adam, steps: int):
    """The optax learning-rate schedule of an ``AdamConfig`` over ``steps`` steps."""
    if adam.schedule == "cosine":
        return optax.cosine_decay_schedule(adam.learning_rate, max(steps, 1), alpha=0.01)
    if adam.schedule == "exponential":
        return optax.exponential_decay(adam.learning_rate, max(steps, 1), decay_rate=0.01)
    return optax.constant_schedule(adam.learning_rate)


@functools.lru_cache(maxsize=64)
def make_adam(adam, encoding, steps: int) -> Optimizer:
    """Build projected Adam for an ``AdamConfig``, the bounds of an ``EncodingConfig`` and
    the number of steps (for the schedule)."""
    lower = jnp.asarray(encoding.lower, jnp.float32)
    upper = jnp.asarray(encoding.upper, jnp.float32)
    transform = optax.adam(schedule(adam, steps))
    start = (lower + upper) / 2 if adam.start is None else jnp.asarray(adam.start, jnp.float32)

    def init_at(gains):
        gains = jnp.clip(jnp.asarray(gains, jnp.float32).reshape(1, 3), lower, upper)
        return AdamState(gains, transform.init(gains))

    def init(key):
        del key
        return init_at(start)

    def ask(key, state):
        del key
        return state.gains, state.gains

    def tell(state, gains, fitness, gradient):
        del gains, fitness
        updates, opt_state = transform.update(gradient.astype(jnp.float32), state.opt_state, state.gains)
        return AdamState(jnp.clip(optax.apply_updates(state.gains, updates), lower, upper), opt_state)

    optimizer = Optimizer(
        init, ask, tell, tuple(encoding.lower.tolist()), tuple(encoding.upper.tolist()), 1, uses_gradient=True
    )
    return optimizer, init_at


@register("adam")
def adam_from_config(cfg) -> Optimizer:
    return make_adam(cfg.adam, cfg.encoding, cfg.generations)[0]
