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

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.checks import choice, fail, integer, number
from wfjax.optimizers.base import Optimizer, factory, register, scalar
from wfjax.optimizers.encoding import decode_digits

GA_ENCODINGS = ("digits", "real")


@dataclass(frozen=True)
class GAConfig:
    """Genetic algorithm baseline: ``tournament_size``, ``crossover_rate`` (probability a
    pair is recombined; uniform crossover over genes), ``mutation_rate`` (per gene),
    ``elitism`` (best kept unchanged), ``encoding`` ``digits`` (15-digit chromosome, the
    ACA's search space) or ``real`` (three reals in the gain bounds, Gaussian mutation of
    ``mutation_scale`` x the bound width)."""

    tournament_size: int = 3
    crossover_rate: float = 0.8
    mutation_rate: float = 0.05
    elitism: int = 2
    encoding: str = "digits"
    mutation_scale: float = 0.1

    def __post_init__(self):
        integer("ga.tournament_size", self.tournament_size, 1)
        number("ga.crossover_rate", self.crossover_rate, 0.0, 1.0)
        number("ga.mutation_rate", self.mutation_rate, 0.0, 1.0)
        integer("ga.elitism", self.elitism, 0)
        choice("ga.encoding", self.encoding, GA_ENCODINGS)
        number("ga.mutation_scale", self.mutation_scale, 0.0, low_open=True)

    def check(self, cfg) -> None:
        """Checks against the rest of the configuration."""
        if self.elitism >= cfg.population:
            fail("ga.elitism", self.elitism, f"< population = {cfg.population}")
        if self.tournament_size > cfg.population:
            fail("ga.tournament_size", self.tournament_size, f"<= population = {cfg.population}")


class GAParams(NamedTuple):
    """The GA's numbers, () float32 each (sizes such as the tournament are structure)."""

    crossover_rate: jax.Array
    mutation_rate: jax.Array
    mutation_scale: jax.Array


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


def ga_params(cfg) -> GAParams:
    """GAParams of a TuneConfig's ``ga`` section."""
    g = cfg.ga
    return GAParams(scalar(g.crossover_rate), scalar(g.mutation_rate), scalar(g.mutation_scale))


@factory()
def make_ga(
    place_values: tuple, population: int, encoding: str, tournament_size: int, elitism: int
) -> Optimizer:
    """The GA over digits with ``place_values`` ((3, D) nested tuple; the bounds are all zeros
    to all nines) or over reals in the same bounds, for ``population`` members."""
    place_values = np.asarray(place_values)
    lower = jnp.zeros(3, jnp.float32)
    upper = jnp.asarray(9.0 * place_values.sum(axis=1), jnp.float32)
    digits = encoding == "digits"
    genes = place_values.size if digits else 3
    pairs = (population + 1) // 2

    def random_genomes(key, n):
        if digits:
            return jax.random.randint(key, (n, genes), 0, 10, jnp.int32)
        return lower + (upper - lower) * jax.random.uniform(key, (n, genes))

    def decode(genomes):
        return decode_digits(genomes, place_values) if digits else genomes

    def mutate(key, genomes, params):
        k_where, k_value = jax.random.split(key)
        hit = jax.random.uniform(k_where, genomes.shape) < params.mutation_rate
        if digits:
            return jnp.where(hit, random_genomes(k_value, genomes.shape[0]), genomes)
        step = params.mutation_scale * (upper - lower) * jax.random.normal(k_value, genomes.shape)
        return jnp.clip(jnp.where(hit, genomes + step, genomes), lower, upper)

    def init(key, params):
        del params
        return GAState(
            genomes=random_genomes(key, population),
            fitness=jnp.full((population,), jnp.inf, jnp.float32),
            generation=jnp.zeros((), jnp.int32),
        )

    def breed(key, state, params):
        k_mother, k_father, k_cross, k_mutate = jax.random.split(key, 4)
        mothers = state.genomes[tournament(k_mother, state.fitness, pairs, tournament_size)]
        fathers = state.genomes[tournament(k_father, state.fitness, pairs, tournament_size)]
        first, second = uniform_crossover(k_cross, mothers, fathers, params.crossover_rate)
        children = mutate(k_mutate, jnp.concatenate([first, second])[:population], params)
        elite = jnp.argsort(state.fitness)[:elitism]
        return children.at[:elitism].set(state.genomes[elite])

    def ask(key, state, params):
        genomes = jax.lax.cond(
            state.generation == 0, lambda: state.genomes, lambda: breed(key, state, params)
        )
        return decode(genomes), genomes

    def tell(key, state, genomes, fitness, params, gradient=None):
        del key, params, gradient
        return GAState(genomes, fitness.astype(jnp.float32), state.generation + 1)

    return Optimizer(init, ask, tell)


@register("ga", GAConfig, ga_params)
def ga_from_config(cfg) -> Optimizer:
    g = cfg.ga
    return make_ga(
        tuple(map(tuple, cfg.encoding.place_values.tolist())),
        cfg.population,
        g.encoding,
        g.tournament_size,
        g.elitism,
    )
