"""The genetic-algorithm baseline (the paper's ref. [24]).

A generational GA with tournament selection, uniform crossover, mutation and elitism.
By default its chromosome is the ACA's search space, 15 decimal digits decoded by eq.
(11), so the comparison is fair; ``ga.encoding = "real"`` evolves the three gains as
reals in the same bounds instead.

- Selection: each parent is the fittest of ``tournament_size`` members drawn uniformly
  with replacement.
- Crossover: with probability ``crossover_rate`` a pair of parents is recombined by
  uniform crossover (each gene from either parent with probability 1/2); otherwise the
  children are copies.
- Mutation: each gene, with probability ``mutation_rate``, becomes a uniform random digit
  (``digits``) or is moved by a Gaussian step of ``mutation_scale`` x the bound width and
  clipped to the bounds (``real``).
- Elitism: the ``elitism`` fittest members pass to the next generation unchanged.

Generation 0 asks for a uniformly random population; every later ``ask`` breeds the
population that the last ``tell`` scored.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.optimizers.base import Optimizer, decode_digits, register


class GAState(NamedTuple):
    """State of the GA.

    Attributes:
        genomes: (N, genes) the last scored population: int32 digits or float32 gains.
        fitness: (N,) their fitness (+inf before the first tell).
        generation: () int32, number of tells so far.
    """

    genomes: jax.Array
    fitness: jax.Array
    generation: jax.Array


def tournament(key, fitness, num_parents, size):
    """(num_parents,) indices: the fittest of ``size`` uniform draws, for each parent."""
    entrants = jax.random.randint(key, (num_parents, size), 0, fitness.shape[0])
    winner = jnp.argmin(fitness[entrants], axis=1)
    return jnp.take_along_axis(entrants, winner[:, None], axis=1)[:, 0]


def uniform_crossover(key, mothers, fathers, rate):
    """Children of pairs: with probability ``rate`` a pair swaps each gene with probability 1/2."""
    k_pair, k_gene = jax.random.split(key)
    n, genes = mothers.shape
    crossed = jax.random.uniform(k_pair, (n, 1)) < rate
    swap = crossed & (jax.random.uniform(k_gene, (n, genes)) < 0.5)
    return jnp.where(swap, fathers, mothers), jnp.where(swap, mothers, fathers)


@functools.lru_cache(maxsize=64)
def make_ga(ga, encoding, population: int) -> Optimizer:
    """Build the GA for a ``GAConfig``, an ``EncodingConfig`` and the population size."""
    place_values = encoding.place_values
    lower = jnp.asarray(encoding.lower, jnp.float32)
    upper = jnp.asarray(encoding.upper, jnp.float32)
    digits = ga.encoding == "digits"
    genes = 3 * encoding.digits if digits else 3
    pairs = (population + 1) // 2

    def random_genomes(key, n):
        if digits:
            return jax.random.randint(key, (n, genes), 0, 10, jnp.int32)
        return lower + (upper - lower) * jax.random.uniform(key, (n, genes))

    def decode(genomes):
        return decode_digits(genomes, place_values) if digits else genomes

    def mutate(key, genomes):
        k_where, k_value = jax.random.split(key)
        hit = jax.random.uniform(k_where, genomes.shape) < ga.mutation_rate
        if digits:
            return jnp.where(hit, random_genomes(k_value, genomes.shape[0]), genomes)
        step = ga.mutation_scale * (upper - lower) * jax.random.normal(k_value, genomes.shape)
        return jnp.clip(jnp.where(hit, genomes + step, genomes), lower, upper)

    def init(key):
        return GAState(
            genomes=random_genomes(key, population),
            fitness=jnp.full((population,), jnp.inf, jnp.float32),
            generation=jnp.zeros((), jnp.int32),
        )

    def breed(key, state):
        k_mother, k_father, k_cross, k_mutate = jax.random.split(key, 4)
        mothers = state.genomes[tournament(k_mother, state.fitness, pairs, ga.tournament_size)]
        fathers = state.genomes[tournament(k_father, state.fitness, pairs, ga.tournament_size)]
        first, second = uniform_crossover(k_cross, mothers, fathers, ga.crossover_rate)
        children = mutate(k_mutate, jnp.concatenate([first, second])[:population])
        elite = jnp.argsort(state.fitness)[: ga.elitism]
        return children.at[: ga.elitism].set(state.genomes[elite])

    def ask(key, state):
        genomes = jax.lax.cond(state.generation == 0, lambda: state.genomes, lambda: breed(key, state))
        return decode(genomes), genomes

    def tell(state, genomes, fitness):
        return GAState(genomes, fitness.astype(jnp.float32), state.generation + 1)

    return Optimizer(
        init,
        ask,
        tell,
        tuple(np.asarray(encoding.lower).tolist()),
        tuple(np.asarray(encoding.upper).tolist()),
        population,
    )


@register("ga")
def ga_from_config(cfg) -> Optimizer:
    return make_ga(cfg.ga, cfg.encoding, cfg.population)
