"""The paper's ant colony algorithm on the 15-layer digit graph (eqs. 11-17).

Each of ``3 * D`` layers (D = 5 digits for each of Kp, Ki, Kd) has 10 nodes, the digits
0..9. Every generation each ant walks the layers, choosing one digit per layer with
eq. (12), ``P(i, j) = tau[i, j]^alpha eta[i, j]^beta / sum_j' (...)``, by roulette: a
uniform ``r`` and the first node whose cumulative probability exceeds it. The path
decodes to gains by eq. (11). After scoring:

- visibility, eqs. (13)-(14): ``eta[i, j] += (10 - |j - best_i|) / 10``;
- pheromone, eqs. (15)-(17): ``tau = (1 - gamma) tau + sum over the ants that visited
  (i, j) of Q / (|j - best_i| + 1)``,

where ``best_i`` is layer i's digit on the best path found so far (the paper's "current
optimal path"; this generation's ants included). Probabilities are computed in log space,
``alpha log tau + beta log eta`` followed by a max-shifted softmax, so no valid alpha,
beta or generation count overflows float32.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.checks import number
from wfjax.optimizers.base import Optimizer, factory, register, scalar
from wfjax.optimizers.encoding import decode_digits

NODES = 10


@dataclass(frozen=True)
class ACAConfig:
    """The paper's ant colony: ``alpha`` (pheromone weight), ``beta`` (visibility
    weight), ``evaporation`` (gamma), ``q`` (Q), initial ``tau0`` and ``eta0``."""

    alpha: float = 1.0
    beta: float = 5.0
    evaporation: float = 0.1
    q: float = 0.5
    tau0: float = 1.0
    eta0: float = 1.0

    def __post_init__(self):
        number("aca.alpha", self.alpha, 0.0, 100.0)
        number("aca.beta", self.beta, 0.0, 100.0)
        number("aca.evaporation", self.evaporation, 0.0, 1.0, high_open=True)
        number("aca.q", self.q, 0.0, low_open=True)
        number("aca.tau0", self.tau0, 0.0, low_open=True)
        number("aca.eta0", self.eta0, 0.0, low_open=True)


class ACAParams(NamedTuple):
    """The ACA's numbers, () float32 each (traced: a new value never recompiles)."""

    alpha: jax.Array
    beta: jax.Array
    evaporation: jax.Array
    q: jax.Array
    tau0: jax.Array
    eta0: jax.Array


class ACAState(NamedTuple):
    """State of the colony.

    Attributes:
        pheromone: (layers, 10) tau, float32.
        visibility: (layers, 10) eta, float32.
        best_path: (layers,) int32 digits of the best path so far (zeros before the first tell).
        best_fitness: () float32, +inf before the first tell.
    """

    pheromone: jax.Array
    visibility: jax.Array
    best_path: jax.Array
    best_fitness: jax.Array


def transition_log_probabilities(pheromone, visibility, alpha, beta):
    """Eq. (12) in log space: (layers, 10) log P of each node of each layer."""
    logits = alpha * jnp.log(pheromone) + beta * jnp.log(visibility)
    return jax.nn.log_softmax(logits, axis=-1)


def roulette(key, log_probabilities, num_ants):
    """(num_ants, layers) nodes: per layer a uniform r, the first node whose cumulative
    probability exceeds r (the paper's roulette)."""
    cumulative = jnp.cumsum(jnp.exp(log_probabilities), axis=-1)  # (layers, 10)
    r = jax.random.uniform(key, (num_ants, log_probabilities.shape[0], 1))
    # Float rounding can leave the last cumulative value just below r: clip to node 9.
    chosen = jnp.sum(cumulative[None, :, :] <= r, axis=-1)
    return jnp.minimum(chosen, NODES - 1).astype(jnp.int32)


def visibility_update(visibility, best_path):
    """Eqs. (13)-(14)."""
    nodes = jnp.arange(NODES)
    distance = jnp.abs(nodes[None, :] - best_path[:, None])
    return visibility + (NODES - distance) / NODES


def pheromone_update(pheromone, paths, best_path, evaporation, q):
    """Eqs. (15)-(17): evaporate, then each ant deposits Q / (|j - best_i| + 1) on its nodes."""
    deposit = q / (jnp.abs(paths - best_path[None, :]) + 1.0)  # (ants, layers)
    visits = jax.nn.one_hot(paths, NODES, dtype=pheromone.dtype)  # (ants, layers, 10)
    delta = jnp.einsum("al,aln->ln", deposit, visits)
    return (1.0 - evaporation) * pheromone + delta


def aca_params(cfg) -> ACAParams:
    """ACAParams of a TuneConfig's ``aca`` section."""
    a = cfg.aca
    return ACAParams(*(scalar(v) for v in (a.alpha, a.beta, a.evaporation, a.q, a.tau0, a.eta0)))


@factory()
def make_aca(place_values: tuple, population: int) -> Optimizer:
    """The ACA over digits with ``place_values`` ((3, D) nested tuple) and ``population`` ants."""
    place_values = np.asarray(place_values)
    layers = 3 * place_values.shape[1]

    def init(key, params):
        del key
        return ACAState(
            pheromone=jnp.full((layers, NODES), params.tau0, jnp.float32),
            visibility=jnp.full((layers, NODES), params.eta0, jnp.float32),
            best_path=jnp.zeros((layers,), jnp.int32),
            best_fitness=jnp.asarray(jnp.inf, jnp.float32),
        )

    def ask(key, state, params):
        log_p = transition_log_probabilities(state.pheromone, state.visibility, params.alpha, params.beta)
        paths = roulette(key, log_p, population)
        return decode_digits(paths, place_values), paths

    def tell(key, state, paths, fitness, params, gradient=None):
        del key, gradient
        k = jnp.argmin(fitness)
        improved = fitness[k] < state.best_fitness
        best_path = jnp.where(improved, paths[k], state.best_path)
        best_fitness = jnp.where(improved, fitness[k], state.best_fitness)
        return ACAState(
            pheromone=pheromone_update(state.pheromone, paths, best_path, params.evaporation, params.q),
            visibility=visibility_update(state.visibility, best_path),
            best_path=best_path,
            best_fitness=best_fitness.astype(jnp.float32),
        )

    return Optimizer(init, ask, tell)


@register("aca", ACAConfig, aca_params)
def aca_from_config(cfg) -> Optimizer:
    return make_aca(tuple(map(tuple, cfg.encoding.place_values.tolist())), cfg.population)
