"""The API's contracts on what it is given: functions, gains, seeds, configurations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax

CFG = wfjax.TuneConfig(population=8, generations=3, chunk=3)


@pytest.mark.parametrize(
    ("fn", "message"),
    [
        (lambda g: g, r"fn returned \(8, 3\) float32 for gains of shape \(8, 3\): must return shape \(8,\)"),
        (lambda g: g[:, :1], r"fn returned \(8, 1\) float32"),
        (lambda g: jnp.sum(g), r"fn returned \(\) float32"),
        (lambda g: jnp.zeros(9), r"fn returned \(9,\) float32"),
        (lambda g: None, r"fn returned None"),
        (lambda g: g[:, 0] > 0.5, r"fn returned \(8,\) bool"),
        (lambda g: g[:, 0] * 1j, r"fn returned \(8,\) complex64"),
        (lambda g: g @ jnp.ones((4, 4)), r"fn could not be traced on gains of shape \(8, 3\) float32"),
        ("not a function", r"fn='not a function' is invalid: must be a function"),
    ],
)
def test_minimize_checks_the_function_once_by_tracing(fn, message):
    with pytest.raises(ValueError, match=message):
        wfjax.minimize(fn, CFG)


def test_a_function_that_is_never_finite_is_an_error():
    with pytest.raises(ValueError, match=r"fn returned no finite value in 3 generations \(seeds \[0\]\)"):
        wfjax.minimize(lambda g: jnp.full(g.shape[0], jnp.nan), CFG)
    # finite somewhere is enough
    result = wfjax.minimize(lambda g: jnp.where(g[:, 0] < 0.5, g[:, 0], jnp.nan), CFG)
    assert np.isfinite(result.fitness)


@pytest.mark.parametrize(
    ("gains", "message"),
    [
        (np.array([True, False, True]), r"gains of dtype bool are invalid: must be real numbers"),
        (np.array([0.3, 0.0, 0.3]) * 1j, r"gains of dtype complex128 are invalid"),
        (np.array(["a", "b", "c"]), r"gains of dtype <U1 are invalid"),
        (np.zeros((2, 4)), r"gains has shape \(2, 4\): must be \(N, 3\) or \(3,\)"),
    ],
)
def test_gains_must_be_real_triples(gains, message):
    with pytest.raises(ValueError, match=message):
        wfjax.evaluate(gains, CFG)


def test_integer_gains_are_real_numbers():
    np.testing.assert_array_equal(wfjax.evaluate(np.array([0, 0, 0]), CFG), wfjax.evaluate(np.zeros(3), CFG))


def test_bfloat16_gains_are_real_numbers():
    exact = [0.25, 0.0, 0.375]  # exact in bfloat16 and float32
    bfloat16 = wfjax.evaluate(jnp.asarray(exact, jnp.bfloat16), CFG)
    np.testing.assert_array_equal(bfloat16, wfjax.evaluate(exact, CFG))


@pytest.mark.parametrize("transform", ["jit", "jit of host gains", "vmap", "grad"])
def test_an_entry_point_inside_a_transformation_is_refused_and_spoils_nothing(transform):
    # a configuration no earlier call built: its params would be cached from inside the trace
    cfg = dataclasses.replace(CFG, sensor=dataclasses.replace(CFG.sensor, noise_seed=4242 + len(transform)))
    host = np.array([[0.3, 0.0, 0.3]], np.float32)
    score = lambda g: jnp.sum(jnp.asarray(wfjax.evaluate(g, cfg)))  # noqa: E731
    run = {
        "jit": lambda: jax.jit(score)(host),
        "jit of host gains": lambda: jax.jit(lambda: score(host))(),
        "vmap": lambda: jax.vmap(score)(host[None]),
        "grad": lambda: jax.grad(score)(host),
    }[transform]
    with pytest.raises(RuntimeError, match=r"wfjax.evaluate was called inside a JAX transformation"):
        run()
    with pytest.raises(RuntimeError, match=r"wfjax.simulate was called inside a JAX transformation"):
        jax.jit(lambda g: wfjax.simulate(g, cfg).x)(host[0])
    # outside, the same configuration scores as ever (nothing was cached from the trace)
    fresh = dataclasses.replace(cfg, sensor=dataclasses.replace(cfg.sensor, noise_seed=cfg.sensor.noise_seed))
    np.testing.assert_array_equal(wfjax.evaluate(host, cfg), wfjax.evaluate(host, fresh))
    assert np.isfinite(wfjax.evaluate(host, cfg)).all()


@pytest.mark.parametrize("seed", [1.7, "3", True, None])
def test_seeds_must_be_integers(seed):
    with pytest.raises(ValueError, match=r"seed=.* is invalid: must be an integer in \[0, 2\*\*32\)"):
        wfjax.tune_seeds(CFG, [seed])


@pytest.mark.parametrize("call", [wfjax.evaluate, wfjax.summarize, wfjax.value_and_gradient])
def test_a_config_must_be_a_tune_config(call):
    with pytest.raises(ValueError, match=r"cfg=None is invalid: must be a TuneConfig"):
        call(np.zeros(3), None)
    with pytest.raises(ValueError, match=r"cfg=\{\} is invalid: must be a TuneConfig"):
        wfjax.minimize(lambda g: jnp.sum(g, axis=1), {})
    for tune in (wfjax.tune, lambda c: wfjax.tune_seeds(c, [0])):
        with pytest.raises(ValueError, match=r"cfg='aca' is invalid: must be a TuneConfig"):
            tune("aca")


def test_calls_alternating_between_configs_and_batches_score_each_as_alone():
    """``evaluate`` reuses the last call's objective only for the very same TuneConfig object,
    batch size and path, and never with a key of the caller's."""
    gains = np.random.default_rng(3).uniform(0.8, 1.2, (40, 3)) * np.asarray([0.2, 0.01, 0.3])
    noisy = wfjax.TuneConfig(sensor=wfjax.SensorConfig(noise_std=0.5))
    corridor = wfjax.TuneConfig(course=wfjax.CourseConfig(preset="corridor"))
    alone = {id(c): wfjax.evaluate(gains, c) for c in (noisy, corridor)}
    keyed = wfjax.evaluate(gains, noisy, key=jax.random.key(5))
    summary = wfjax.summarize(gains, noisy).fitness
    assert keyed.tobytes() != alone[id(noisy)].tobytes()  # the noise draw is the key's
    for _ in range(2):
        for cfg in (corridor, noisy):
            assert wfjax.evaluate(gains, cfg).tobytes() == alone[id(cfg)].tobytes()
        assert wfjax.evaluate(gains, noisy, key=jax.random.key(5)).tobytes() == keyed.tobytes()
        assert wfjax.evaluate(gains[:7], noisy).tobytes() == alone[id(noisy)][:7].tobytes()
        assert wfjax.summarize(gains, noisy).fitness.tobytes() == summary.tobytes()
        assert wfjax.evaluate(gains, noisy).tobytes() == alone[id(noisy)].tobytes()
