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

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from wfjax.checks import choice, integer, number
from wfjax.optimizers.base import Optimizer, factory, register, scalar


@dataclass(frozen=True)
class ACORConfig:
    """ACOR (Socha and Dorigo 2008): ``archive_size`` k, locality ``q``, spread ``xi``, and
    whether the guiding solution is picked per ``ant`` (default) or per ``dimension``.

    Defaults: k = 50 and xi = 0.85 are Socha and Dorigo's; their q = 1e-4 was tuned for m = 2
    ants per iteration, and with 50 ants a generation it makes every ant follow the best
    solution (rank 2 weighs e^-200 of rank 1). q = 0.1 (rank l weighs exp(-(l-1)^2 / 50):
    e^-0.5 at rank 6) was chosen by measurement, 10 seeds x 300 generations of 50: on the
    default problem median 7.0178 and worst 7.0178 (q = 1e-4: 7.0926 and 7.2797); on
    off-centre 3-D Rastrigin median 0 (q = 1e-4: 1.99), Sphere and Ackley solved by both,
    Rosenbrock 1.5e-3 (q = 1e-4: 2.3e-7, its one loss). Per-dimension guides were no better.
    """

    archive_size: int = 50
    q: float = 0.1
    xi: float = 0.85
    guide: str = "ant"

    def __post_init__(self):
        integer("acor.archive_size", self.archive_size, 2, 1_000_000)  # 3 gains: far past any use
        number("acor.q", self.q, 0.0, low_open=True)
        number("acor.xi", self.xi, 0.0, low_open=True)
        choice("acor.guide", self.guide, ("ant", "dimension"))


class ACORParams(NamedTuple):
    """Attributes: weights (k,) float32 rank weights (from ``q``); xi () float32 spread."""

    weights: jax.Array
    xi: jax.Array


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
    # xi / (k - 1) first: the product XLA formed when xi was a constant (results unchanged).
    return distance * (xi / max(k - 1, 1))


def acor_params(cfg) -> ACORParams:
    """ACORParams of a TuneConfig's ``acor`` section (the weights are computed here, once)."""
    return ACORParams(rank_weights(cfg.acor.archive_size, cfg.acor.q), scalar(cfg.acor.xi))


@factory()
def make_acor(lower: tuple, upper: tuple, population: int, archive_size: int, guide: str) -> Optimizer:
    """ACOR in the box [lower, upper] ((3,) tuples) with ``population`` ants and an archive of
    ``archive_size``; ``guide`` is ``ant`` or ``dimension``."""
    lower = jnp.asarray(lower, jnp.float32)
    upper = jnp.asarray(upper, jnp.float32)
    k = archive_size

    def init(key, params):
        del params
        archive = lower + (upper - lower) * jax.random.uniform(key, (k, 3))
        return ACORState(archive, jnp.full((k,), jnp.inf, jnp.float32))

    def ask(key, state, params):
        k_guide, k_noise = jax.random.split(key)
        shape = (population, 1) if guide == "ant" else (population, 3)
        chosen = jax.random.choice(k_guide, k, shape, p=params.weights)
        chosen = jnp.broadcast_to(chosen, (population, 3))
        mean = jnp.take_along_axis(state.archive, chosen, axis=0)
        sigma = jnp.take_along_axis(spreads(state.archive, params.xi), chosen, axis=0)
        gains = mean + sigma * jax.random.normal(k_noise, (population, 3))
        gains = jnp.clip(gains, lower, upper)
        return gains, gains

    def tell(key, state, gains, fitness, params, gradient=None):
        del key, params, gradient
        pool = jnp.concatenate([state.archive, gains])
        pool_fitness = jnp.concatenate([state.fitness, fitness.astype(jnp.float32)])
        best = jnp.argsort(pool_fitness, stable=True)[:k]
        return ACORState(pool[best], pool_fitness[best])

    return Optimizer(init, ask, tell)


@register("acor", ACORConfig, acor_params)
def acor_from_config(cfg) -> Optimizer:
    e, a = cfg.encoding, cfg.acor
    return make_acor(
        tuple(e.lower.tolist()), tuple(e.upper.tolist()), cfg.population, a.archive_size, a.guide
    )
