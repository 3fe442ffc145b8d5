"""The paper's ACA: eq. (12) sampling, one generation of eqs. (13)-(17) by hand, log space."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax.optimizers import aca


def test_sampling_frequencies_match_eq12():
    rng = np.random.default_rng(0)
    tau = rng.uniform(0.2, 3.0, (15, 10)).astype(np.float32)
    eta = rng.uniform(0.5, 2.0, (15, 10)).astype(np.float32)
    alpha, beta, ants = 1.0, 5.0, 40_000
    # eq. (12) worked directly in NumPy, float64
    weight = tau.astype(np.float64) ** alpha * eta.astype(np.float64) ** beta
    want = weight / weight.sum(axis=1, keepdims=True)
    log_p = aca.transition_log_probabilities(jnp.asarray(tau), jnp.asarray(eta), alpha, beta)
    paths = np.asarray(aca.roulette(jax.random.key(1), log_p, ants))
    chex.assert_shape(paths, (ants, 15))
    freq = np.stack([np.bincount(paths[:, i], minlength=10) / ants for i in range(15)])
    sigma = np.sqrt(want * (1 - want) / ants)
    assert np.all(np.abs(freq - want) <= 5 * sigma + 1e-4)
    # chi-square over all 15 layers x 9 degrees of freedom: mean 135, sd ~16.4
    chi2 = np.sum((freq - want) ** 2 * ants / want)
    assert chi2 < 135 + 5 * 16.4


def test_roulette_picks_the_first_node_whose_cumulative_probability_exceeds_r():
    p = np.array([[0.1, 0.2, 0.3, 0.4] + [0.0] * 6])
    log_p = jnp.log(jnp.asarray(p, jnp.float32))
    key = jax.random.key(7)
    r = np.asarray(jax.random.uniform(key, (64, 1, 1)))[:, 0, 0]
    chosen = np.asarray(aca.roulette(key, log_p, 64))[:, 0]
    cumulative = np.cumsum(p[0])
    want = [int(np.argmax(cumulative > value)) for value in r]
    np.testing.assert_array_equal(chosen, want)


def test_one_generation_of_eqs_13_to_17_by_hand():
    # One digit per gain: 3 layers. Two ants; ant 1 is better, so best = (3, 0, 9).
    cfg = wfjax.TuneConfig(
        population=2,
        encoding=wfjax.EncodingConfig(digits=1),
        aca=wfjax.ACAConfig(evaporation=0.1, q=0.5),
        ga=wfjax.GAConfig(elitism=1, tournament_size=2),
    )
    opt, params = wfjax.optimizers.make(cfg), wfjax.optimizers.params(cfg)
    state = opt.init(jax.random.key(0), params)
    paths = jnp.array([[3, 5, 7], [3, 0, 9]], jnp.int32)
    state = opt.tell(jax.random.key(0), state, paths, jnp.array([2.0, 1.0]), params)
    np.testing.assert_array_equal(np.asarray(state.best_path), [3, 0, 9])
    assert float(state.best_fitness) == 1.0
    # eta = 1 + (10 - |j - best_i|) / 10
    eta = np.asarray(state.visibility)
    assert eta[0, 3] == pytest.approx(2.0) and eta[0, 0] == pytest.approx(1.7)
    assert eta[1, 0] == pytest.approx(2.0) and eta[1, 9] == pytest.approx(1.1)
    assert eta[2, 9] == pytest.approx(2.0) and eta[2, 0] == pytest.approx(1.1)
    # tau = 0.9 * 1 + sum over visiting ants of 0.5 / (|j - best_i| + 1)
    want = np.full((3, 10), 0.9)
    want[0, 3] += 0.5 + 0.5  # both ants on the best digit
    want[1, 5] += 0.5 / 6  # ant 0, five away from best 0
    want[1, 0] += 0.5
    want[2, 7] += 0.5 / 3  # ant 0, two away from best 9
    want[2, 9] += 0.5
    np.testing.assert_allclose(np.asarray(state.pheromone), want, rtol=1e-6)
    # Decoding eq. (11) with the reported preset (first digit at 10^-1): 0.3, 0.0, 0.9
    gains, _ = opt.ask(jax.random.key(1), state, params)
    chex.assert_shape(gains, (2, 3))


def test_decode_eq11_both_presets():
    digits = jnp.array([[4, 2, 5, 4, 6, 3, 5, 1, 3, 7, 6, 4, 3, 5, 4]], jnp.int32)  # Fig. 5
    eq11 = wfjax.EncodingConfig(preset="eq11")
    reported = wfjax.EncodingConfig()
    g = np.asarray(wfjax.optimizers.encoding.decode_digits(digits, eq11.place_values))[0]
    np.testing.assert_allclose(g, [4.2546, 3.5137, 6.4354], rtol=1e-6)
    g = np.asarray(wfjax.optimizers.encoding.decode_digits(digits, reported.place_values))[0]
    np.testing.assert_allclose(g, [0.42546, 0.35137, 0.64354], rtol=1e-6)


def test_log_space_probabilities_survive_huge_visibility():
    eta = np.ones((15, 10), np.float32)
    eta[:, 4] = 1e30  # eta^beta = 1e3000: overflows float32 (and float64) if done naively
    log_p = aca.transition_log_probabilities(jnp.ones((15, 10)), jnp.asarray(eta), 1.0, 100.0)
    p = np.exp(np.asarray(log_p))
    assert np.all(np.isfinite(np.asarray(log_p)) | (np.asarray(log_p) == -np.inf))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(p[:, 4], 1.0)
    paths = np.asarray(aca.roulette(jax.random.key(0), log_p, 100))
    assert np.all(paths == 4)


def test_long_runs_with_extreme_hyperparameters_stay_finite():
    cfg = wfjax.TuneConfig(
        generations=2000, chunk=1000, aca=wfjax.ACAConfig(alpha=100.0, beta=100.0, evaporation=0.0)
    )
    quadratic = lambda g: jnp.sum((g - 0.3) ** 2, axis=1)  # noqa: E731
    result = wfjax.minimize(quadratic, cfg)
    assert np.all(np.isfinite(result.history.best_fitness))
    assert np.isfinite(result.fitness)


@pytest.mark.parametrize("seed", range(5))
def test_minimize_quadratic_with_optimum_on_the_grid(seed):
    # The paper's ACA stagnates early (visibility grows without bound), so it gets close to,
    # not always onto, the optimum: within 0.05 of each gain in 100 generations.
    target = jnp.array([0.12345, 0.67891, 0.5])
    quadratic = lambda g: jnp.sum((g - target) ** 2, axis=1)  # noqa: E731
    result = wfjax.minimize(quadratic, wfjax.TuneConfig(seed=seed, generations=100))
    assert np.max(np.abs(np.array(result.gains) - np.asarray(target))) < 0.05
    assert result.fitness == pytest.approx(float(quadratic(jnp.asarray([result.gains]))[0]))
    assert np.all(np.diff(result.history.best_fitness) <= 0)
