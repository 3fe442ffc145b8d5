"""Gradients through the rollout, projected Adam, and ACA + Adam polishing."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import wfjax

# The unconstrained problem unless a test says otherwise: the gradient of the requirements'
# penalty (through the margins' root finding) compiles for a minute per program;
# test_gradient_of_invalid_gains_is_finite takes it once, with the defaults.
NONE = wfjax.RequirementsConfig.none()
# A smooth region: a straight wall, the robot starts 15 cm too far out and converges to
# 20 cm without any clamp switching or collision.
SMOOTH = wfjax.TuneConfig(
    course=wfjax.CourseConfig(preset="straight", start=(0.0, 35.0, 0.0)),
    simulation=wfjax.SimulationConfig(steps=300, precision="float64"),
    requirements=NONE,
)


@pytest.mark.parametrize("gains", [(0.2, 0.02, 0.3), (0.1, 0.0, 0.2), (0.15, 0.01, 0.25)])
def test_gradient_matches_central_finite_differences(gains):
    g = np.asarray(gains)
    h = 1e-6  # float64: small enough that the curvature in Ki (the integral's) stays below 1e-5
    fd = [
        (wfjax.evaluate(g + h * e, SMOOTH)[0] - wfjax.evaluate(g - h * e, SMOOTH)[0]) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(wfjax.gradient(g, SMOOTH), fd, rtol=1e-5, atol=1e-7)


def test_batch_gradient_equals_single_gradients():
    gains = np.array([[0.2, 0.02, 0.3], [0.1, 0.0, 0.2]])
    fitness, grads = wfjax.value_and_gradient(gains, SMOOTH)
    np.testing.assert_allclose(fitness, wfjax.evaluate(gains, SMOOTH))
    for g, want in zip(gains, grads, strict=True):
        np.testing.assert_allclose(wfjax.gradient(g, SMOOTH), want, rtol=1e-10)
    with pytest.raises(ValueError, match="gradient takes one gain set"):
        wfjax.gradient(gains, SMOOTH)


def test_gradient_of_invalid_gains_is_finite():
    grad = wfjax.gradient(np.array([np.nan, 0.1, 0.1]), wfjax.TuneConfig())
    assert np.all(np.isfinite(grad))


def test_adam_decreases_the_simulator_objective():
    result = wfjax.tune(wfjax.TuneConfig(optimizer="adam", generations=40, requirements=NONE))
    best = result.history.best_fitness
    assert best[-1] < best[0]
    assert result.history.best_gains.shape == (40, 3)


def test_adam_converges_on_a_quadratic_and_respects_bounds():
    target = jnp.array([0.12345, 0.67891, 0.5])
    cfg = wfjax.TuneConfig(
        optimizer="adam", generations=400, adam=wfjax.AdamConfig(learning_rate=0.02, schedule="cosine")
    )
    result = wfjax.minimize(lambda g: jnp.sum((g - target) ** 2, axis=1), cfg)
    np.testing.assert_allclose(result.gains, target, atol=1e-3)
    # a slope that pushes past the bounds ends on them (projected gradient descent)
    up = wfjax.minimize(lambda g: -jnp.sum(g, axis=1), dataclasses.replace(cfg, generations=200))
    np.testing.assert_allclose(up.gains, 0.99999, atol=1e-6)


def test_aca_plus_adam_is_never_worse_than_aca_alone():
    for seed in (0, 1):
        cfg = wfjax.TuneConfig(seed=seed, generations=40, adam=wfjax.AdamConfig(steps=20), requirements=NONE)
        aca = wfjax.tune(cfg)
        both = wfjax.tune(dataclasses.replace(cfg, optimizer="aca+adam"))
        assert both.fitness <= aca.fitness
        assert len(both.history.best_fitness) == 60
        np.testing.assert_array_equal(both.history.best_fitness[:40], aca.history.best_fitness)
        assert np.all(np.diff(both.history.best_fitness) <= 0)


def test_aca_plus_adam_polishes_a_quadratic():
    target = jnp.array([0.12345, 0.67891, 0.5])
    quadratic = lambda g: jnp.sum((g - target) ** 2, axis=1)  # noqa: E731
    cfg = wfjax.TuneConfig(generations=50, adam=wfjax.AdamConfig(steps=300, learning_rate=0.005))
    aca = wfjax.minimize(quadratic, cfg)
    both = wfjax.minimize(quadratic, dataclasses.replace(cfg, optimizer="aca+adam"))
    assert both.fitness < aca.fitness and both.fitness < 1e-6


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("learning_rate", 0.0, "adam.learning_rate=0.0"),
        (
            "schedule",
            "step",
            "adam.schedule='step' is invalid: must be one of ('constant', 'cosine', 'exponential')",
        ),
        ("start", (0.1, 0.2), "adam.start=(0.1, 0.2) is invalid: must be three finite gains"),
        ("steps", 0, "adam.steps=0"),
    ],
)
def test_adam_config_errors(field, value, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        wfjax.AdamConfig(**{field: value})


def test_gradient_with_robust_differentiates_the_aggregate():
    # Regression: value_and_gradient used to differentiate the nominal course even with [robust].
    robust = dataclasses.replace(
        SMOOTH,
        course=wfjax.CourseConfig(preset="straight", start=(0.0, 33.0, 0.0)),
        robust=wfjax.RobustConfig(samples=3, start_jitter=(0.0, 2.0, 0.05), aggregate="mean"),
    )
    g = np.array([0.2, 0.02, 0.3])
    fitness, grad = wfjax.value_and_gradient(g, robust)
    assert fitness[0] == wfjax.evaluate(g, robust)[0]  # the aggregate, not the nominal run
    assert fitness[0] != wfjax.summarize(g, robust).fitness[0]
    h = 1e-5
    fd = [
        (wfjax.evaluate(g + h * e, robust)[0] - wfjax.evaluate(g - h * e, robust)[0]) / (2 * h)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(grad[0], fd, rtol=1e-5, atol=1e-7)
