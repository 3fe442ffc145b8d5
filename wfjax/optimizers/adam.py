"""Gradient descent with optax's Adam through the simulator, projected onto the gain bounds.

One walker: each generation asks for its current gains, the driver returns the fitness
and its gradient (``jax.vjp`` through the rollout; see ``wfjax.objective`` for how kinks
are differentiated), and ``tell`` takes an Adam step and clips the gains to the bounds
(projected gradient descent). The learning rate follows an optax schedule over the run:
``constant``, ``cosine`` (cosine decay to 1% of the rate) or ``exponential`` (to 1%).
It starts at ``adam.start`` or, by default, at the centre of the bounds. ``aca+adam`` starts
it instead at the ACA's best gains (a chain: see ``wfjax.optimizers.base``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from wfjax.checks import choice, fail, integer, number, triple
from wfjax.optimizers.base import Optimizer, factory, register, scalar

SCHEDULES = ("constant", "cosine", "exponential")


@dataclass(frozen=True)
class AdamConfig:
    """Projected gradient descent with optax's Adam: ``learning_rate`` (gain units per step),
    ``schedule`` (``constant``, ``cosine`` or ``exponential``, over the run), ``start``
    (Kp, Ki, Kd; default the centre of the bounds), and ``steps``, the polishing steps that
    ``aca+adam`` adds after the ACA (``adam`` alone runs ``generations`` steps)."""

    learning_rate: float = 0.01
    schedule: str = "cosine"
    start: tuple | None = None
    steps: int = 100

    def __post_init__(self):
        number("adam.learning_rate", self.learning_rate, 0.0, low_open=True)
        choice("adam.schedule", self.schedule, SCHEDULES)
        integer("adam.steps", self.steps, 1)
        if self.start is not None:
            object.__setattr__(
                self, "start", triple("adam.start", self.start, "three finite gains (Kp, Ki, Kd)")
            )

    def check(self, cfg) -> None:
        """Checks against the rest of the configuration (when adam runs)."""
        if self.start is not None:
            lower, upper = cfg.encoding.lower, cfg.encoding.upper
            if np.any(np.asarray(self.start) < lower) or np.any(np.asarray(self.start) > upper):
                fail(
                    "adam.start",
                    self.start,
                    f"gains inside the search box [{lower.tolist()}, {upper.tolist()}] (encoding)",
                )


class AdamParams(NamedTuple):
    """Attributes: learning_rate () float32; start (3,) float32, the default start gains."""

    learning_rate: jax.Array
    start: jax.Array


class AdamState(NamedTuple):
    """Attributes: gains (1, 3) float32, the walker; opt_state: optax's Adam state."""

    gains: jax.Array
    opt_state: Any


def schedule(kind: str, learning_rate, steps: int):
    """The optax learning-rate schedule ``kind`` from ``learning_rate`` over ``steps`` steps."""
    if kind == "cosine":
        return optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.01)
    if kind == "exponential":
        return optax.exponential_decay(learning_rate, max(steps, 1), decay_rate=0.01)
    return optax.constant_schedule(learning_rate)


def adam_params(cfg) -> AdamParams:
    """AdamParams of a TuneConfig: ``adam.start`` or the centre of the encoding's bounds."""
    lower, upper = cfg.encoding.lower, cfg.encoding.upper
    start = (lower + upper) / 2 if cfg.adam.start is None else cfg.adam.start
    return AdamParams(scalar(cfg.adam.learning_rate), jnp.asarray(start, jnp.float32))


@factory()
def make_adam(lower: tuple, upper: tuple, kind: str, steps: int) -> Optimizer:
    """Projected Adam in the box [lower, upper] ((3,) tuples) with schedule ``kind`` over
    ``steps`` steps."""
    lower = jnp.asarray(lower, jnp.float32)
    upper = jnp.asarray(upper, jnp.float32)

    def transform(params):
        return optax.adam(schedule(kind, params.learning_rate, steps))

    def init_at(gains, params):
        gains = jnp.clip(jnp.asarray(gains, jnp.float32).reshape(1, 3), lower, upper)
        return AdamState(gains, transform(params).init(gains))

    def init(key, params):
        del key
        return init_at(params.start, params)

    def ask(key, state, params):
        del key, params
        return state.gains, state.gains

    def tell(key, state, gains, fitness, params, gradient=None):
        del key, gains, fitness
        updates, opt_state = transform(params).update(
            gradient.astype(jnp.float32), state.opt_state, state.gains
        )
        return AdamState(jnp.clip(optax.apply_updates(state.gains, updates), lower, upper), opt_state)

    return Optimizer(init, ask, tell, uses_gradient=True, init_at=init_at)


@register("adam", AdamConfig, adam_params, stage_steps=lambda cfg: cfg.adam.steps)
def adam_from_config(cfg) -> Optimizer:
    """Adam over ``cfg.generations`` steps (a chain stage gets ``generations = adam.steps``)."""
    e = cfg.encoding
    return make_adam(tuple(e.lower.tolist()), tuple(e.upper.tolist()), cfg.adam.schedule, cfg.generations)
