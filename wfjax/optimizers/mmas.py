"""MAX-MIN Ant System on the paper's digit graph, in the hyper-cube framework, with restarts.

The same 15-layer graph, roulette and eq. (11) decoding as the paper's ACA (``wfjax.optimizers.aca``),
with the rules that keep an ant system searching instead of re-sampling one path:

- **Bounded pheromone** (Stuetzle and Hoos 2000, "MAX-MIN Ant System", Future Generation
  Computer Systems 16(8): 889-914): every trail stays in ``[tau_min, tau_max]``, so no node's
  probability reaches 0 and the colony cannot freeze on one path.
- **Hyper-cube update** (Blum and Dorigo 2004, "The hyper-cube framework for ant colony
  optimization", IEEE Trans. SMC-B 34(2): 1161-1172): ``tau <- tau + rho (d - tau)``, with
  ``d`` the weighted indicator of the depositing paths; trails live in [0, 1] whatever the
  scale of the fitness, so the defaults hold for any objective.
- **Deposit by iteration-best and restart-best**, weighted by the convergence factor
  ``cf = 2 (mean over trails of max(tau_max - tau, tau - tau_min) / (tau_max - tau_min) - 0.5)``
  (Blum and Dorigo 2004, table of ``kappa``): iteration-best alone while the colony is open
  (cf < 0.4), then more and more of the best path since the last restart (2/3 - 1/3 below 0.6,
  1/3 - 2/3 below 0.8, restart-best alone above).
- **Pheromone reinitialisation on stagnation** (Stuetzle and Hoos 2000, section 4.3): when
  ``cf`` exceeds ``restart_cf`` every trail goes back to 0.5 and the restart-best is
  forgotten (the driver keeps the best so far), so later generations search anew.
- **A visibility that does not grow** (in place of eqs. (13)-(14), which add up to 1 per
  generation without bound): ``eta[i, j] = 1 + (10 - |j - rb_i|) / 10`` around the
  restart-best path, in [1.1, 2], weighted by ``beta`` (0 turns it off).

Every quantity is per colony (no sum over ants or colonies), so a colony's run does not depend
on how many colonies share the call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.checks import fail, number
from wfjax.optimizers.aca import NODES, roulette, transition_log_probabilities
from wfjax.optimizers.base import Optimizer, factory, register, scalar
from wfjax.optimizers.encoding import decode_digits


@dataclass(frozen=True)
class MMASConfig:
    """MAX-MIN ant system: ``alpha`` (pheromone weight), ``beta`` (bounded visibility weight),
    ``evaporation`` (rho, the hyper-cube learning rate), trail bounds ``tau_min`` and
    ``tau_max`` (in (0, 1)), and ``restart_cf``, the convergence factor at which the trails
    are reinitialised."""

    alpha: float = 1.0
    beta: float = 1.0
    evaporation: float = 0.15
    tau_min: float = 0.001
    tau_max: float = 0.999
    restart_cf: float = 0.95

    def __post_init__(self):
        number("mmas.alpha", self.alpha, 0.0, 100.0)
        number("mmas.beta", self.beta, 0.0, 100.0)
        number("mmas.evaporation", self.evaporation, 0.0, 1.0, low_open=True)
        number("mmas.tau_min", self.tau_min, 0.0, 1.0, low_open=True, high_open=True)
        number("mmas.tau_max", self.tau_max, 0.0, 1.0, low_open=True, high_open=True)
        if self.tau_min >= self.tau_max:
            fail("mmas.tau_min", self.tau_min, f"below mmas.tau_max={self.tau_max}")
        number("mmas.restart_cf", self.restart_cf, 0.0, 1.0, low_open=True)


class MMASParams(NamedTuple):
    """The MMAS's numbers, () float32 each (traced: a new value never recompiles)."""

    alpha: jax.Array
    beta: jax.Array
    evaporation: jax.Array
    tau_min: jax.Array
    tau_max: jax.Array
    restart_cf: jax.Array


class MMASState(NamedTuple):
    """State of the colony.

    Attributes:
        pheromone: (layers, 10) trails in [tau_min, tau_max], float32.
        restart_path: (layers,) int32 best path since the last reinitialisation.
        restart_fitness: () float32, +inf right after a reinitialisation.
        restarts: () int32 reinitialisations so far.
    """

    pheromone: jax.Array
    restart_path: jax.Array
    restart_fitness: jax.Array
    restarts: jax.Array


def convergence_factor(pheromone, tau_min, tau_max):
    """Blum and Dorigo's cf in [0, 1]: 0 with every trail halfway, 1 with every trail on a bound."""
    spread = jnp.maximum(tau_max - pheromone, pheromone - tau_min) / (tau_max - tau_min)
    return 2.0 * (jnp.mean(spread) - 0.5)


def deposit_weights(cf):
    """(iteration-best, restart-best) weights of the deposit at convergence factor ``cf``."""
    restart_share = jnp.select([cf < 0.4, cf < 0.6, cf < 0.8], [0.0, 1.0 / 3.0, 2.0 / 3.0], 1.0)
    return 1.0 - restart_share, restart_share


def bounded_visibility(restart_path):
    """(layers, 10) ``1 + (10 - |j - rb_i|) / 10``: eq. (13)'s shape, not accumulated."""
    distance = jnp.abs(jnp.arange(NODES)[None, :] - restart_path[:, None])
    return 1.0 + (NODES - distance) / NODES


def pheromone_update(pheromone, iteration_path, restart_path, params):
    """Hyper-cube update towards the weighted paths, then the MAX-MIN clip."""
    weight_ib, weight_rb = deposit_weights(convergence_factor(pheromone, params.tau_min, params.tau_max))
    target = weight_ib * jax.nn.one_hot(iteration_path, NODES) + weight_rb * jax.nn.one_hot(
        restart_path, NODES
    )
    updated = pheromone + params.evaporation * (target - pheromone)
    return jnp.clip(updated, params.tau_min, params.tau_max)


def mmas_params(cfg) -> MMASParams:
    """MMASParams of a TuneConfig's ``mmas`` section."""
    m = cfg.mmas
    return MMASParams(
        *(scalar(v) for v in (m.alpha, m.beta, m.evaporation, m.tau_min, m.tau_max, m.restart_cf))
    )


@factory()
def make_mmas(place_values: tuple, population: int) -> Optimizer:
    """MMAS over digits with ``place_values`` ((3, D) nested tuple) and ``population`` ants."""
    place_values = np.asarray(place_values)
    layers = 3 * place_values.shape[1]

    def fresh(state_restarts):
        return MMASState(
            pheromone=jnp.full((layers, NODES), 0.5, jnp.float32),
            restart_path=jnp.zeros((layers,), jnp.int32),
            restart_fitness=jnp.asarray(jnp.inf, jnp.float32),
            restarts=state_restarts,
        )

    def init(key, params):
        del key, params
        return fresh(jnp.zeros((), jnp.int32))

    def ask(key, state, params):
        visibility = jnp.where(
            jnp.isfinite(state.restart_fitness), bounded_visibility(state.restart_path), 1.0
        )
        log_p = transition_log_probabilities(state.pheromone, visibility, params.alpha, params.beta)
        paths = roulette(key, log_p, population)
        return decode_digits(paths, place_values), paths

    def tell(key, state, paths, fitness, params, gradient=None):
        del key, gradient
        k = jnp.argmin(fitness)
        improved = fitness[k] < state.restart_fitness
        restart_path = jnp.where(improved, paths[k], state.restart_path)
        restart_fitness = jnp.where(improved, fitness[k], state.restart_fitness).astype(jnp.float32)
        pheromone = pheromone_update(state.pheromone, paths[k], restart_path, params)
        converged = convergence_factor(pheromone, params.tau_min, params.tau_max) > params.restart_cf
        kept = MMASState(pheromone, restart_path, restart_fitness, state.restarts)
        reset = fresh(state.restarts + 1)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(converged, a, b), reset, kept)

    return Optimizer(init, ask, tell)


@register("mmas", MMASConfig, mmas_params)
def mmas_from_config(cfg) -> Optimizer:
    return make_mmas(tuple(map(tuple, cfg.encoding.place_values.tolist())), cfg.population)
