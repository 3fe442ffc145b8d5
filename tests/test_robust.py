"""Robust tuning: scenarios, padding, aggregation by hand, tune on the aggregate."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax import robust as _robust

# the robot alone, without the default [requirements]' penalty (tests/test_requirements.py tests it)
UNCONSTRAINED = wfjax.RequirementsConfig.none()

ROBUST = wfjax.RobustConfig(
    samples=6, courses=("l_room", "rectangle", "corridor"), start_jitter=(5.0, 5.0, 0.2), speed_jitter=0.2
)
SIM64 = wfjax.SimulationConfig(precision="float64", steps=400)
CALM = np.array([[0.3, 0.0, 0.3], [0.2, 0.0, 0.3]])  # gains that do not chatter


def test_aggregate_by_hand():
    values = jnp.array([[1.0, 10.0], [4.0, 0.0], [2.0, 5.0], [8.0, 1.0]])  # 4 scenarios x 2
    np.testing.assert_allclose(_robust.aggregate(values, "mean", 0.2), [3.75, 4.0])
    np.testing.assert_allclose(_robust.aggregate(values, "worst", 0.2), [8.0, 10.0])
    # cvar 0.5: mean of the worst ceil(0.5 * 4) = 2 values: (8 + 4) / 2, (10 + 5) / 2
    np.testing.assert_allclose(_robust.aggregate(values, "cvar", 0.5), [6.0, 7.5])
    np.testing.assert_allclose(_robust.aggregate(values, "cvar", 0.1), [8.0, 10.0])


@pytest.mark.parametrize("how", ["mean", "worst", "cvar"])
def test_robust_fitness_equals_each_scenario_scored_alone(how):
    # One call over 6 padded, stacked scenarios equals scoring each scenario's own config.
    cfg = wfjax.TuneConfig(
        robust=dataclasses.replace(ROBUST, aggregate=how, cvar_alpha=0.34),
        simulation=SIM64,
        requirements=UNCONSTRAINED,
    )
    per = np.array([wfjax.evaluate(CALM, s) for s in _robust.scenarios(cfg)])
    want = {"mean": per.mean(0), "worst": per.max(0), "cvar": np.sort(per, 0)[::-1][:3].mean(0)}[how]
    np.testing.assert_allclose(wfjax.evaluate(CALM, cfg), want, rtol=1e-7)


def test_robust_float32_scenario_is_bit_identical_to_scoring_it_alone():
    # Scenarios are scored one after another with the nominal program, so in float32 too the
    # worst scenario is exactly a nominal evaluate of that scenario's config (vmapped over
    # scenarios, the lanes rounded differently and chattering gains moved by up to 8%).
    cfg = wfjax.TuneConfig(robust=dataclasses.replace(ROBUST, aggregate="worst"), requirements=UNCONSTRAINED)
    gains = np.random.default_rng(1).uniform(0, 1, (40, 3)).astype(np.float32)
    per = np.array([wfjax.evaluate(gains, s) for s in _robust.scenarios(cfg)])
    np.testing.assert_array_equal(wfjax.evaluate(gains, cfg), per.max(0))


def test_scenarios_are_drawn_from_the_robust_seed():
    cfg = wfjax.TuneConfig(robust=ROBUST)
    a, b = _robust.scenarios(cfg), _robust.scenarios(cfg)
    assert [s.course for s in a] == [s.course for s in b]
    assert [s.course.preset for s in a] == ["l_room", "rectangle", "corridor"] * 2
    other = _robust.scenarios(dataclasses.replace(cfg, robust=dataclasses.replace(ROBUST, seed=1)))
    assert [s.course.start for s in other] != [s.course.start for s in a]
    for s in a:
        nominal = dataclasses.replace(s, course=wfjax.CourseConfig(preset=s.course.preset)).geometry.start
        assert np.all(np.abs(np.asarray(s.course.start) - nominal) <= [5.0, 5.0, 0.2])
        assert 0.8 * 20.0 <= s.robot.speed <= 1.2 * 20.0


def test_tune_on_the_robust_aggregate():
    cfg = wfjax.TuneConfig(robust=dataclasses.replace(ROBUST, samples=4), generations=10)
    result = wfjax.tune(cfg)
    assert result.fitness == float(wfjax.evaluate(result.gains, cfg)[0])
    nominal = dataclasses.replace(cfg, robust=wfjax.RobustConfig())
    assert result.summary["nominal_fitness"] == float(wfjax.evaluate(result.gains, nominal)[0])


def test_impossible_jitter_is_reported():
    cfg = wfjax.TuneConfig(robust=wfjax.RobustConfig(samples=2, start_jitter=(500.0, 500.0, 0.0)))
    with pytest.raises(
        ValueError, match=r"robust.start_jitter=\(500.0, 500.0, 0.0\) is invalid: no valid start"
    ):
        _robust.scenarios(cfg)


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("samples", -1, "robust.samples=-1"),
        ("courses", ("l_room", "maze"), r"robust.courses\[1\]='maze' is invalid"),
        ("start_jitter", (1.0, -1.0, 0.0), "robust.start_jitter"),
        ("speed_jitter", 1.0, "robust.speed_jitter=1.0"),
        ("aggregate", "median", "robust.aggregate='median' is invalid"),
        ("cvar_alpha", 0.0, "robust.cvar_alpha=0.0"),
        ("seed", -2, "robust.seed=-2"),
    ],
)
def test_robust_config_errors(field, value, message):
    with pytest.raises(ValueError, match=message):
        wfjax.RobustConfig(**{field: value})


def test_latency_jitter_must_be_whole_control_periods():
    cfg = wfjax.TuneConfig(robust=wfjax.RobustConfig(samples=2, latency_jitter=0.07))
    with pytest.raises(ValueError, match=r"robust.latency_jitter=0.07 is invalid: .*whole control periods"):
        _robust.scenarios(cfg)


def test_the_robot_preset_varies_the_robot_within_its_bounds():
    cfg = wfjax.TuneConfig(robust=wfjax.RobustConfig(preset="robot"))
    assert cfg.robust.samples == 16 and cfg.robust.motor_tau_jitter == 0.3  # filled by the preset
    scenarios = _robust.scenarios(cfg)
    tau = np.array([s.robot.motor_tau for s in scenarios])
    base = np.array([s.robot.wheel_base for s in scenarios])
    origin = np.array([s.sensor.origin for s in scenarios])
    assert np.all(np.abs(tau / 0.05 - 1) <= 0.3) and np.std(tau) > 0
    assert np.all(np.abs(base / 10.0 - 1) <= 0.05) and np.std(base) > 0
    assert np.all(np.abs(origin) <= 1.0) and np.std(origin) > 0
    mismatch = np.array([s.robot.wheel_radius_mismatch for s in scenarios])
    assert np.all(np.abs(mismatch) <= 0.01) and (mismatch > 0).any() and (mismatch < 0).any()
    # a field set by hand wins over the preset's
    mine = wfjax.RobustConfig(preset="robot", samples=4, wheel_base_jitter=0.01)
    assert mine.samples == 4 and mine.wheel_base_jitter == 0.01 and mine.speed_jitter == 0.1
    # the robot's stream is its own: the start and speed draws are those without it
    plain = dataclasses.replace(ROBUST, samples=3)
    robot = dataclasses.replace(plain, motor_tau_jitter=0.2, origin_jitter=(1.0, 0.5))
    with_robot = _robust.scenarios(wfjax.TuneConfig(robust=robot))
    without = _robust.scenarios(wfjax.TuneConfig(robust=plain))
    assert [s.course.start for s in with_robot] == [s.course.start for s in without]
    assert [s.robot.speed for s in with_robot] == [s.robot.speed for s in without]
    # and the wheels' stream is apart from both
    wheels = _robust.scenarios(wfjax.TuneConfig(robust=dataclasses.replace(robot, wheel_radius_jitter=0.02)))
    assert [s.robot.motor_tau for s in wheels] == [s.robot.motor_tau for s in with_robot]
    assert [s.sensor.origin for s in wheels] == [s.sensor.origin for s in with_robot]


def test_a_varied_robot_scores_as_each_scenario_alone():
    # (the preset's latency and wheel mismatch too: scenarios of 0 and 1 periods share the
    # longest buffer, each acting on its own slot)
    robust = wfjax.RobustConfig(preset="robot", samples=4, aggregate="worst", seed=2)
    cfg = wfjax.TuneConfig(robust=robust, simulation=SIM64, requirements=UNCONSTRAINED)
    scenarios = _robust.scenarios(cfg)
    assert len({s.controller.latency for s in scenarios}) == 2
    assert len({s.robot.wheel_radius_mismatch for s in scenarios}) == 4
    per = np.array([wfjax.evaluate(CALM, s) for s in scenarios])
    np.testing.assert_allclose(wfjax.evaluate(CALM, cfg), per.max(0), rtol=1e-9)
    assert np.ptp(per[:, 0]) > 0  # the robots differ


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("preset", "rover", r"robust.preset='rover' is invalid"),
        ("motor_tau_jitter", 1.0, r"robust.motor_tau_jitter=1.0 is invalid"),
        ("origin_jitter", (1.0,), r"robust.origin_jitter=\(1.0,\) is invalid"),
    ],
)
def test_robot_jitter_errors(field, value, message):
    with pytest.raises(ValueError, match=message):
        wfjax.RobustConfig(**{field: value})
