"""ACOR, the ant colony for continuous domains (Socha and Dorigo, 2008).

An archive of the ``k`` best solutions found so far, sorted by fitness, is a Gaussian
mixture: solution l (rank 1..k) has weight ``w_l = exp(-(l - 1)^2 / (2 q^2 k^2))`` and, in
dimension i, spread ``sigma_l^i = xi * sum_e |s_e^i - s_l^i| / (k - 1)``. Each ant picks a
guiding solution with probability proportional to ``w_l`` and samples each gain from
``N(s_l^i, sigma_l^i)``, clipped to the bounds. ``guide = "ant"`` (the original, default)
picks one guiding solution per ant for all three gains; ``guide = "dimension"`` picks one per
gain. After scoring, the archive keeps the k best of itself and the new ants. The archive
starts as k uniform random points of unknown (+inf) fitness, so the first generation's ants
replace it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from wfjax.optimizers.base import Optimizer, register


class ACORState(NamedTuple):
    """Attributes:
    archive: (k, 3) solutions, best first, float32.
    fitness: (k,) their fitness, ascending (+inf before they are scored).
    """

    archive: jax.Array
    fitness: jax.Array


def rank_weights(k: int, q: float) -> jax.Array:
    """(k,) normalised weights of ranks 1..k (log-space, so a tiny q gives one-hot, not NaN)."""
    rank = jnp.arange(k, dtype=jnp.float32)
    log_w = -(rank**2) / (2.0 * (q * k) ** 2)
    return jax.nn.softmax(log_w)


def spreads(archive: jax.Array, xi: float) -> jax.Array:
    """(k, 3) sigma: xi x mean absolute distance of each solution to the others, per dimension."""
    k = archive.shape[0]
    distance = jnp.abs(archive[:, None, :] - archive[None, :, :]).sum(axis=1)
    return xi * distance / max(k - 1, 1)


@functools.lru_cache(maxsize=64)
def make_acor(acor, encoding, population: int) -> Optimizer:
    """Build ACOR for an ``ACORConfig``, the gain bounds of an ``EncodingConfig`` and the ants."""
    lower = jnp.asarray(encoding.lower, jnp.float32)
    upper = jnp.asarray(encoding.upper, jnp.float32)
    k = acor.archive_size
    weights = rank_weights(k, acor.q)

    def init(key):
        archive = lower + (upper - lower) * jax.random.uniform(key, (k, 3))
        return ACORState(archive, jnp.full((k,), jnp.inf, jnp.float32))

    def ask(key, state):
        k_guide, k_noise = jax.random.split(key)
        shape = (population, 1) if acor.guide == "ant" else (population, 3)
        guide = jax.random.choice(k_guide, k, shape, p=weights)
        guide = jnp.broadcast_to(guide, (population, 3))
        mean = jnp.take_along_axis(state.archive, guide, axis=0)
        sigma = jnp.take_along_axis(spreads(state.archive, acor.xi), guide, axis=0)
        gains = mean + sigma * jax.random.normal(k_noise, (population, 3))
        gains = jnp.clip(gains, lower, upper)
        return gains, gains

    def tell(state, gains, fitness):
        pool = jnp.concatenate([state.archive, gains])
        pool_fitness = jnp.concatenate([state.fitness, fitness.astype(jnp.float32)])
        best = jnp.argsort(pool_fitness, stable=True)[:k]
        return ACORState(pool[best], pool_fitness[best])

    return Optimizer(
        init, ask, tell, tuple(encoding.lower.tolist()), tuple(encoding.upper.tolist()), population
    )


@register("acor")
def acor_from_config(cfg) -> Optimizer:
    return make_acor(cfg.acor, cfg.encoding, cfg.population)
