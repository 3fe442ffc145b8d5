"""The evosax adapter: strategies on a quadratic, the reflection into the box, its errors."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

import wfjax
from wfjax.optimizers import evosax_strategy

pytest.importorskip("evosax")

TARGET = jnp.array([0.71, 0.23, 0.58])  # off-centre in the unit box


def quadratic(g):
    return jnp.sum((g - TARGET) ** 2, axis=1)


def config(strategy, **kwargs):
    return wfjax.TuneConfig(
        optimizer="evosax",
        population=16,
        generations=120,
        chunk=40,
        evosax=wfjax.EvosaxConfig(strategy, **kwargs),
    )


@pytest.mark.parametrize("strategy", evosax_strategy.TESTED)
def test_strategies_solve_an_off_centre_quadratic(strategy):
    result = wfjax.minimize(quadratic, config(strategy))
    assert result.fitness < 1e-4, (strategy, result.gains)
    np.testing.assert_allclose(result.gains, np.asarray(TARGET), atol=2e-2)


def test_optimum_on_a_face_of_the_box_is_reached():
    # the reflection keeps samples inside: an optimum beyond the face is found on the face
    target = jnp.array([1.2, 0.5, -0.3])
    result = wfjax.minimize(lambda g: jnp.sum((g - target) ** 2, axis=1), config("CMA_ES"))
    upper = wfjax.TuneConfig().encoding.upper
    np.testing.assert_allclose(result.gains, [upper[0], 0.5, 0.0], atol=2e-2)


def test_seeds_in_one_program_match_each_seed_alone_to_rounding():
    # Not bit for bit (measured, and said in the README): CMA-ES's eigendecomposition and
    # matrix products batched over colonies round differently from one colony's, by about
    # 1e-7 in the gains after 20 generations; the runs stay together to that rounding.
    cfg = dataclasses.replace(config("CMA_ES"), generations=20, chunk=10)
    many = wfjax.minimize_seeds(quadratic, cfg, [4, 9])
    for result in many:
        alone = wfjax.minimize(quadratic, dataclasses.replace(cfg, seed=result.seed))
        np.testing.assert_allclose(result.gains, alone.gains, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(
            result.history.best_fitness, alone.history.best_fitness, rtol=1e-3, atol=1e-9
        )


@example(-1.401298464324817e-45)  # a negative denormal: jnp.mod returned it unchanged
@given(st.floats(-50.0, 50.0, allow_nan=False))
def test_reflection_maps_the_line_into_the_unit_interval(z):
    x = float(evosax_strategy.reflect(jnp.float32(z)))
    assert 0.0 <= x <= 1.0
    if 0.0 <= z <= 1.0:
        assert x == pytest.approx(z, abs=1e-6)
    # mirrored at every integer: tri(z) = tri(-z) = tri(z + 2)
    assert float(evosax_strategy.reflect(jnp.float32(-z))) == pytest.approx(x, abs=2e-5)
    assert float(evosax_strategy.reflect(jnp.float32(z + 2.0))) == pytest.approx(x, abs=2e-5)


def test_infinite_fitness_becomes_the_worst_finite_plus_one():
    out = np.asarray(evosax_strategy.finite_fitness(jnp.array([1.0, jnp.inf, 3.0, jnp.nan])))
    np.testing.assert_array_equal(out, [1.0, 4.0, 3.0, 4.0])
    assert np.all(np.isfinite(evosax_strategy.finite_fitness(jnp.full(4, jnp.inf))))


def test_strategy_params_pass_through_and_errors_name_the_field():
    cfg = config("CMA_ES", params={"std_min": 1e-3})
    assert cfg.evosax.params == (("std_min", 1e-3),)
    params = wfjax.optimizers.params(cfg)
    assert float(params.strategy.std_min) == pytest.approx(1e-3)
    assert float(params.strategy.std_init) == pytest.approx(0.3)
    with pytest.raises(
        ValueError, match=r"evosax.strategy='NoSuchES' is invalid: must be a distribution-based"
    ):
        config("NoSuchES")
    with pytest.raises(ValueError, match=r"evosax.params.no_such=1.0 is invalid: must be a param of CMA_ES"):
        config("CMA_ES", params={"no_such": 1.0})
    with pytest.raises(ValueError, match=r"evosax.std_init=0.0 is invalid"):
        wfjax.EvosaxConfig(std_init=0.0)


def test_a_toml_table_sets_the_strategy_params(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text('optimizer = "evosax"\n[evosax]\nstrategy = "SNES"\nparams = {lr_std_init = 0.05}\n')
    cfg = wfjax.load_config(path)
    assert cfg.evosax.strategy == "SNES" and cfg.evosax.params == (("lr_std_init", 0.05),)
