"""MAX-MIN ant system: its rules worked by hand in NumPy, its restart, its config errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax.optimizers import mmas


def _cfg(**section):
    return wfjax.TuneConfig(
        optimizer="mmas",
        population=2,
        encoding=wfjax.EncodingConfig(digits=1),
        mmas=wfjax.MMASConfig(**section),
    )


def test_convergence_factor_by_hand():
    lo, hi = 0.001, 0.999
    assert float(mmas.convergence_factor(jnp.full((3, 10), 0.5), lo, hi)) == pytest.approx(0.0, abs=1e-6)
    on_bounds = np.full((3, 10), lo)
    on_bounds[:, 4] = hi
    assert float(mmas.convergence_factor(jnp.asarray(on_bounds), lo, hi)) == pytest.approx(1.0, abs=1e-6)
    tau = np.random.default_rng(0).uniform(lo, hi, (15, 10))
    spread = np.maximum(hi - tau, tau - lo) / (hi - lo)
    want = 2.0 * (spread.mean() - 0.5)
    assert float(mmas.convergence_factor(jnp.asarray(tau, jnp.float32), lo, hi)) == pytest.approx(
        want, rel=1e-5
    )


@pytest.mark.parametrize(
    ("cf", "weights"),
    [(0.0, (1.0, 0.0)), (0.39, (1.0, 0.0)), (0.5, (2 / 3, 1 / 3)), (0.7, (1 / 3, 2 / 3)), (0.9, (0.0, 1.0))],
)
def test_deposit_weights_follow_blum_and_dorigo(cf, weights):
    got = mmas.deposit_weights(jnp.float32(cf))
    assert (float(got[0]), float(got[1])) == pytest.approx(weights)


def test_one_tell_by_hand():
    cfg = _cfg(evaporation=0.2)
    opt, params = wfjax.optimizers.make(cfg), wfjax.optimizers.params(cfg)
    state = opt.init(jax.random.key(0), params)
    np.testing.assert_array_equal(np.asarray(state.pheromone), 0.5)
    paths = jnp.array([[3, 5, 7], [3, 0, 9]], jnp.int32)
    state = opt.tell(jax.random.key(0), state, paths, jnp.array([2.0, 1.0]), params)
    # cf = 0 at the start: the iteration-best (3, 0, 9) deposits alone
    want = np.full((3, 10), 0.5)
    for layer, node in enumerate((3, 0, 9)):
        target = np.zeros(10)
        target[node] = 1.0
        want[layer] = 0.5 + 0.2 * (target - 0.5)
    np.testing.assert_allclose(np.asarray(state.pheromone), want, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(state.restart_path), [3, 0, 9])
    assert float(state.restart_fitness) == 1.0 and int(state.restarts) == 0
    # a worse generation keeps the restart-best
    state = opt.tell(jax.random.key(0), state, paths, jnp.array([5.0, 4.0]), params)
    assert float(state.restart_fitness) == 1.0


def test_trails_stay_within_their_bounds_and_a_converged_colony_restarts():
    cfg = _cfg(evaporation=0.9, tau_min=0.01, tau_max=0.99, restart_cf=0.95)
    opt, params = wfjax.optimizers.make(cfg), wfjax.optimizers.params(cfg)
    state = opt.init(jax.random.key(0), params)
    paths = jnp.array([[1, 2, 3], [1, 2, 3]], jnp.int32)
    seen_restart = False
    for generation in range(6):
        before = state
        state = opt.tell(jax.random.key(0), state, paths, jnp.array([1.0, 1.0]) - 0.01 * generation, params)
        tau = np.asarray(state.pheromone)
        assert tau.min() >= 0.01 - 1e-7 and tau.max() <= 0.99 + 1e-7
        if int(state.restarts) > int(before.restarts):
            seen_restart = True
            np.testing.assert_array_equal(tau, 0.5)  # reinitialised
            assert float(state.restart_fitness) == np.inf  # and the restart-best forgotten
    assert seen_restart  # rho = 0.9 on one path reaches cf > 0.95 within a few generations


def test_visibility_is_bounded():
    eta = np.asarray(mmas.bounded_visibility(jnp.array([0, 9, 4])))
    assert eta.min() == pytest.approx(1.1) and eta.max() == pytest.approx(2.0)
    np.testing.assert_allclose(eta[2], 1.0 + (10 - np.abs(np.arange(10) - 4)) / 10)


def test_mmas_keeps_searching_where_the_paper_aca_stagnates():
    # A shifted sphere in the digit box: the paper's ACA re-samples one path after ~10
    # generations; MMAS keeps drawing new paths (bounded trails) and restarts.
    target = jnp.array([0.4321, 0.1234, 0.7777])

    def sphere(g):
        return jnp.sum((g - target) ** 2, axis=1)

    base = wfjax.TuneConfig(generations=150, chunk=50)
    runs = {
        name: wfjax.minimize_seeds(sphere, dataclasses.replace(base, optimizer=name), range(4))
        for name in ("aca", "mmas")
    }
    last = {name: np.median([r.history.mean_fitness[-20:].mean() for r in rs]) for name, rs in runs.items()}
    best = {name: np.median([r.fitness for r in rs]) for name, rs in runs.items()}
    assert best["mmas"] <= best["aca"]
    assert last["mmas"] > 0  # still sampling away from its best
    assert best["mmas"] < 1e-4


def test_mmas_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"mmas.tau_min=0.5 is invalid: must be below mmas.tau_max=0.4"):
        wfjax.MMASConfig(tau_min=0.5, tau_max=0.4)
    with pytest.raises(ValueError, match=r"mmas.evaporation=0.0 is invalid"):
        wfjax.MMASConfig(evaporation=0.0)
    with pytest.raises(ValueError, match=r"mmas.tau_max=1.0 is invalid"):
        wfjax.MMASConfig(tau_max=1.0)
