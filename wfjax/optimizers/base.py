"""The optimiser interface and its registry.

An optimiser is a factory returning pure ``init / ask / tell`` functions over a
NamedTuple state of arrays (optax and evosax are the models). Hyperparameters are
closed over by the factory and checked by the configuration, never stored in the state.
Factories are cached on their (hashable) configuration, so equal configurations give
the same functions and compiled runs are reused.

Adding an optimiser is one new module in ``wfjax/optimizers/`` that calls ``register``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

State = Any
Population = Any


class Optimizer(NamedTuple):
    """Pure functions of one optimiser.

    Attributes:
        init: ``key -> state``.
        ask: ``(key, state) -> (gains (N, 3), population)``; ``population`` is the
            optimiser's own representation (digit paths, genomes) passed back to ``tell``.
        tell: ``(state, population, fitness (N,)) -> state``; fitness has NaN replaced
            by +inf by the caller. With ``uses_gradient`` it is
            ``(state, population, fitness, gradient (N, 3)) -> state``.
        lower, upper: (3,) box bounds of the gains the optimiser proposes.
        population: N, candidates per generation.
        uses_gradient: whether ``tell`` needs d fitness / d gains.
    """

    init: Callable[[jax.Array], State]
    ask: Callable[[jax.Array, State], tuple[jax.Array, Population]]
    tell: Callable[[State, Population, jax.Array], State]
    lower: tuple
    upper: tuple
    population: int
    uses_gradient: bool = False


_REGISTRY: dict[str, Callable[..., Optimizer]] = {}


def register(name: str):
    """Decorator: make ``factory(cfg: TuneConfig) -> Optimizer`` available as ``optimizer=name``."""

    def wrap(factory):
        _REGISTRY[name] = factory
        return factory

    return wrap


def registered() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def make(cfg) -> Optimizer:
    """The optimiser ``cfg.optimizer`` for a TuneConfig."""
    if cfg.optimizer not in _REGISTRY:
        raise ValueError(f"optimizer={cfg.optimizer!r} is invalid: must be one of {registered()}")
    return _REGISTRY[cfg.optimizer](cfg)


def decode_digits(digits: jax.Array, place_values: np.ndarray) -> jax.Array:
    """Eq. (11): (N, 3 * D) digits 0..9 -> (N, 3) gains, ``gain = sum_k digit_k 10^(e - k)``.

    Args:
        digits: (N, 3 * D) integers, layer order Kp's D digits, then Ki's, then Kd's.
        place_values: (3, D) value of one unit of each digit.
    """
    n = digits.shape[0]
    grouped = digits.reshape(n, 3, place_values.shape[1]).astype(jnp.float32)
    return jnp.sum(grouped * jnp.asarray(place_values, jnp.float32), axis=-1)


def sanitize(fitness: jax.Array) -> jax.Array:
    """NaN -> +inf, so that a failed evaluation can never become the best."""
    return jnp.where(jnp.isnan(fitness), jnp.inf, fitness)
