"""The GA baseline: elitism, operators, convergence, bounds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax.optimizers import ga


def make(population=10, **kwargs):
    """(Optimizer, params) of the GA with ``kwargs`` for its section."""
    cfg = wfjax.TuneConfig(optimizer="ga", population=population, ga=wfjax.GAConfig(**kwargs))
    return wfjax.optimizers.make(cfg), wfjax.optimizers.params(cfg)


def test_elitism_keeps_the_best_unchanged():
    opt, params = make(population=10, elitism=2, mutation_rate=1.0)  # every non-elite gene mutates
    state = opt.init(jax.random.key(0), params)
    fitness = jnp.arange(10.0)[::-1]  # member 9 is best, then 8
    state = opt.tell(jax.random.key(0), state, state.genomes, fitness, params)
    _, children = opt.ask(jax.random.key(1), state, params)
    np.testing.assert_array_equal(np.asarray(children[0]), np.asarray(state.genomes[9]))
    np.testing.assert_array_equal(np.asarray(children[1]), np.asarray(state.genomes[8]))


def test_generation_best_never_worsens_with_elitism():
    quadratic = lambda g: jnp.sum((g - jnp.array([0.2, 0.4, 0.6])) ** 2, axis=1)  # noqa: E731
    cfg = wfjax.TuneConfig(optimizer="ga", generations=60, ga=wfjax.GAConfig(elitism=1))
    result = wfjax.minimize(quadratic, cfg)
    assert np.all(np.diff(result.history.generation_best) <= 0)


def test_tournament_of_the_whole_population_picks_the_best():
    fitness = jnp.array([3.0, 1.0, 2.0, 5.0])
    # with size 64 draws from 4 members, the best (index 1) is drawn with near certainty
    winners = np.asarray(ga.tournament(jax.random.key(0), fitness, 100, 64))
    assert np.all(winners == 1)
    # size 1 is uniform selection
    uniform = np.asarray(ga.tournament(jax.random.key(0), fitness, 4000, 1))
    np.testing.assert_allclose(np.bincount(uniform, minlength=4) / 4000, 0.25, atol=0.03)


def test_uniform_crossover_conserves_genes():
    mothers = jnp.zeros((500, 15), jnp.int32)
    fathers = jnp.ones((500, 15), jnp.int32)
    a, b = ga.uniform_crossover(jax.random.key(0), mothers, fathers, 0.8)
    np.testing.assert_array_equal(np.asarray(a + b), 1)  # each gene went to exactly one child
    crossed = np.asarray(a).any(axis=1)
    assert crossed.mean() == pytest.approx(0.8, abs=0.06)
    assert np.asarray(a)[crossed].mean() == pytest.approx(0.5, abs=0.03)
    none = ga.uniform_crossover(jax.random.key(0), mothers, fathers, 0.0)[0]
    np.testing.assert_array_equal(np.asarray(none), 0)


@pytest.mark.parametrize("encoding", ["digits", "real"])
def test_ga_converges_on_a_quadratic_within_bounds(encoding):
    target = jnp.array([0.12345, 0.67891, 0.5])
    quadratic = lambda g: jnp.sum((g - target) ** 2, axis=1)  # noqa: E731
    cfg = wfjax.TuneConfig(optimizer="ga", ga=wfjax.GAConfig(encoding=encoding))
    result = wfjax.minimize(quadratic, cfg)
    np.testing.assert_allclose(result.gains, target, atol=2e-3)
    gains = result.history.best_gains
    assert np.all(gains >= 0.0) and np.all(gains <= 0.99999 + 1e-6)


def test_real_mutation_respects_bounds():
    opt, params = make(population=64, encoding="real", mutation_rate=1.0, mutation_scale=10.0)
    state = opt.init(jax.random.key(0), params)
    state = opt.tell(jax.random.key(0), state, state.genomes, jnp.zeros(64), params)
    gains, _ = opt.ask(jax.random.key(1), state, params)
    assert float(gains.min()) >= 0.0 and float(gains.max()) <= 0.99999 + 1e-6
