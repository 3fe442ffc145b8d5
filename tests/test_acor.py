"""ACOR: weights and spreads by hand, convergence on a quadratic and a Rosenbrock valley."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax.optimizers import acor


def test_rank_weights_by_hand():
    # k = 3, q = 0.5: w_l = exp(-(l-1)^2 / (2 * 1.5^2)) = 1, exp(-1/4.5), exp(-4/4.5)
    raw = np.exp(-np.array([0.0, 1.0, 4.0]) / 4.5)
    np.testing.assert_allclose(np.asarray(acor.rank_weights(3, 0.5)), raw / raw.sum(), rtol=1e-6)
    # the paper's q = 1e-4 with k = 50 puts all the weight on the best solution, without NaN
    w = np.asarray(acor.rank_weights(50, 1e-4))
    assert w[0] == pytest.approx(1.0) and np.all(np.isfinite(w))


def test_spreads_by_hand():
    archive = jnp.array([[0.0, 1.0, 0.5], [1.0, 1.0, 0.5], [3.0, 1.0, 0.5]])
    # solution 0: |0-1| + |0-3| = 4 -> xi * 4 / 2; solution 1: 1 + 2 = 3; solution 2: 3 + 2 = 5
    got = np.asarray(acor.spreads(archive, 0.85))
    np.testing.assert_allclose(got[:, 0], 0.85 * np.array([4.0, 3.0, 5.0]) / 2)
    np.testing.assert_allclose(got[:, 1:], 0.0)


def test_tell_keeps_the_k_best_sorted():
    cfg = wfjax.TuneConfig(optimizer="acor", population=4, acor=wfjax.ACORConfig(archive_size=3))
    opt, params = wfjax.optimizers.make(cfg), wfjax.optimizers.params(cfg)
    state = opt.init(jax.random.key(0), params)
    gains = jnp.array([[0.1] * 3, [0.2] * 3, [0.3] * 3, [0.4] * 3])
    state = opt.tell(jax.random.key(0), state, gains, jnp.array([4.0, 1.0, 3.0, 2.0]), params)
    np.testing.assert_allclose(np.asarray(state.fitness), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(state.archive[:, 0]), [0.2, 0.4, 0.3])
    new, _ = opt.ask(jax.random.key(1), state, params)
    assert float(new.min()) >= 0.0 and float(new.max()) <= 0.99999 + 1e-6


@pytest.mark.parametrize("guide", ["ant", "dimension"])
def test_acor_converges_on_a_quadratic(guide):
    target = jnp.array([0.12345, 0.67891, 0.5])
    cfg = wfjax.TuneConfig(optimizer="acor", generations=150, acor=wfjax.ACORConfig(guide=guide))
    result = wfjax.minimize(lambda g: jnp.sum((g - target) ** 2, axis=1), cfg)
    np.testing.assert_allclose(result.gains, target, atol=1e-3)


def test_acor_converges_on_a_rosenbrock_valley():
    # minimum at (0.5, 0.25, 0.3): a curved, badly scaled valley in (Kp, Ki)
    def rosenbrock(g):
        return (0.5 - g[:, 0]) ** 2 + 20.0 * (g[:, 1] - g[:, 0] ** 2) ** 2 + (g[:, 2] - 0.3) ** 2

    cfg = wfjax.TuneConfig(optimizer="acor", generations=300)
    result = wfjax.minimize(rosenbrock, cfg)
    np.testing.assert_allclose(result.gains, [0.5, 0.25, 0.3], atol=2e-2)
    assert result.fitness < 1e-4
