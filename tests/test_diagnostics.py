"""Diagnostics of a result: bounds, behaviour on the straights, perturbation, warnings."""

import dataclasses
import math

import numpy as np
import pytest

import wfjax
from wfjax import diagnostics, objective

CFG = wfjax.TuneConfig()


def fake_trajectory(x, y, theta, u):
    n = len(x)
    return wfjax.Trajectory(
        t=np.arange(n) * 0.05,
        x=np.asarray(x, float),
        y=np.asarray(y, float),
        theta=np.asarray(theta, float),
        ranges=np.zeros((n, 1)),
        error=np.zeros(n),
        turn_rate=np.zeros(n),
        u=np.asarray(u, float),
        wall_distance=np.full(n, 20.0),
        crashed=np.zeros(n, bool),
        progress=np.zeros(n),
        walls=CFG.geometry.walls,
        summary={},
    )


def test_behaviour_by_hand_on_the_bottom_wall():
    # Along the bottom wall of the L room (y = 20, x from 50 to 150): the straight steps are
    # those more than 40 cm from every wall end (x in (40, 160), all of them here).
    x = np.linspace(50.0, 150.0, 10)
    heading = np.radians([0, 10, -10, 0, 0, 0, 0, 0, 0, 0])  # RMS sqrt(200 / 10) deg
    command = [4.0, -4.0, 1.0, 0, 0, 0, 0, 0, 0, 0]  # two of ten on the 4 rad/s clamp
    b = diagnostics.behaviour(fake_trajectory(x, np.full(10, 20.0), heading, command), CFG)
    assert b["straight_steps"] == 10
    assert b["clamp_fraction"] == pytest.approx(0.2)
    assert b["heading_rms_deg"] == pytest.approx(math.sqrt(20.0))
    # Near a corner (x = 190, 10 cm from the vertex (200, 0)): not a straight step.
    near = fake_trajectory([190.0], [20.0], [0.0], [4.0])
    assert diagnostics.straight_mask(near, CFG).tolist() == [False]


def test_heading_error_is_against_the_nearest_followed_wall_and_wrapped():
    # On the right wall of the room (x = 180, going up): heading pi/2 is parallel, error 0.
    tr = fake_trajectory([180.0, 180.0], [50.0, 50.0], [math.pi / 2, math.pi / 2 + 2 * math.pi], [0, 0])
    np.testing.assert_allclose(diagnostics.heading_errors(tr, CFG), 0.0, atol=1e-12)


def test_at_bound_flags_gains_on_the_box_but_not_a_zero_gain():
    assert diagnostics.at_bound((0.99999, 0.0, 0.5), CFG) == {"Kp": "upper"}
    assert diagnostics.at_bound((0.998, 0.3, 0.5), CFG) == {}
    wide = dataclasses.replace(CFG, encoding=wfjax.EncodingConfig(preset="eq11"))  # 0..9.9999
    assert diagnostics.at_bound((9.995, 1.0, 1.0), wide) == {"Kp": "upper"}


def test_perturbed_gains_are_within_the_relative_size_and_fixed():
    gains = np.array([[0.5, 0.2, 0.0]])
    draws = diagnostics.perturbed_gains(gains)
    assert draws.shape == (1, diagnostics.PERTURBATION_DRAWS, 3)
    assert np.all(np.abs(draws[..., :2] / gains[:, :2] - 1) <= diagnostics.PERTURBATION_SIZE + 1e-7)
    assert np.all(draws[..., 2] == 0.0)  # a zero gain stays zero
    np.testing.assert_array_equal(draws, diagnostics.perturbed_gains(gains))
    p = diagnostics.perturbation(2.0, np.array([2.0, 2.2, 1.8, 2.4]))
    # changes 0, +0.1, -0.1, +0.2: median 0.05; |changes| 0, 0.1, 0.1, 0.2: 90th percentile 0.17
    assert p["perturbation"] == pytest.approx(0.05) and p["perturbation_p90"] == pytest.approx(0.17)


@pytest.mark.parametrize("preset", ["l_room", "corridor"])
def test_in_rollout_behaviour_matches_the_numpy_reference_on_trajectories(preset):
    # Summary.straight_steps / clamp_fraction / heading_rms are summed inside the scoring
    # call; diagnostics.behaviour computes them in float64 NumPy from the recorded path.
    cfg = dataclasses.replace(CFG, course=wfjax.CourseConfig(preset=preset))
    gains = np.array(
        [[0.9, 0.08, 0.7], [0.3, 0.0, 0.3], [0.05, 0.0, 0.0], [0.99, 0.9, 0.01], [0.5, 0.5, 0.9]]
    )
    summary = wfjax.summarize(gains, cfg)
    for k, g in enumerate(gains):
        want = diagnostics.behaviour(wfjax.simulate(g, cfg), cfg)
        got = diagnostics.summary_behaviour({f: np.asarray(v)[k] for f, v in summary._asdict().items()})
        assert got["straight_steps"] == want["straight_steps"], g
        if want["straight_steps"] == 0:
            assert math.isnan(got["clamp_fraction"]) and math.isnan(got["heading_rms_deg"])
            continue
        assert got["clamp_fraction"] == pytest.approx(want["clamp_fraction"], abs=1e-6), g
        assert got["heading_rms_deg"] == pytest.approx(want["heading_rms_deg"], rel=1e-4, abs=1e-4), g


def test_tune_result_carries_diagnostics_that_match_a_separate_computation(tmp_path, monkeypatch):
    def no_trajectory(*args, **kwargs):
        raise AssertionError("tune compiled the trajectory program")

    with monkeypatch.context() as patch:  # a result needs no trajectory (one compile fewer)
        patch.setattr(objective, "trace", no_trajectory)
        result = wfjax.tune(dataclasses.replace(CFG, generations=20))
    d = result.diagnostics
    want = diagnostics.behaviour(wfjax.simulate(result.gains, CFG), CFG)
    assert d["straight_steps"] == want["straight_steps"]
    assert d["clamp_fraction"] == pytest.approx(want["clamp_fraction"], abs=1e-6)
    assert d["heading_rms_deg"] == pytest.approx(want["heading_rms_deg"], rel=1e-4, abs=1e-4)
    draws = diagnostics.perturbed_gains(np.array([result.gains], np.float32))[0]
    want = diagnostics.perturbation(result.fitness, wfjax.evaluate(draws, CFG))
    assert d["perturbation"] == pytest.approx(want["perturbation"], rel=1e-6, abs=1e-9)
    assert isinstance(d["warnings"], list)
    result.to_json(tmp_path / "r.json")
    assert wfjax.TuneResult.from_json(tmp_path / "r.json").diagnostics == d


def test_warnings_say_what_failed():
    summary = {"straight_steps": 4, "clamp_fraction": 1.0, "heading_rms": math.radians(20.0)}
    d = diagnostics.diagnose((0.99999, 0.1, 0.1), 1.0, np.full(32, 1.5), summary, CFG)
    tr = fake_trajectory(
        np.linspace(50.0, 150.0, 4), np.full(4, 20.0), np.radians([20, -20, 20, -20]), [4] * 4
    )  # the same run as a path: the same checks
    from_path = diagnostics.diagnose((0.99999, 0.1, 0.1), 1.0, np.full(32, 1.5), tr, CFG)
    assert from_path["warnings"] == d["warnings"]
    text = " | ".join(d["warnings"])
    assert "Kp is on the upper bound" in text and "widen encoding" in text
    assert "on its clamp on 100.0% of the straight steps" in text
    assert "heading RMS on the straights is 20.0 deg" in text
    assert "changes the fitness by +50% (median)" in text


def test_a_run_shorter_than_a_lap_is_named_in_the_warnings():
    # The L room's followed wall is 800 cm; 400 steps at 20 cm/s x 0.05 s drive half of it.
    short = wfjax.TuneConfig(generations=3, simulation=wfjax.SimulationConfig(steps=400))
    result = wfjax.tune(short)
    expected = (
        "the run drives 400 cm, 0.50 of a lap of the followed wall (800 cm): the tuner sees only part "
        "of the course; simulation.steps = 800 drives one lap"
    )
    assert expected in result.diagnostics["warnings"]
    assert diagnostics.short_of_a_lap(wfjax.TuneConfig()) is None  # the default drives a lap
    open_course = wfjax.TuneConfig(course=wfjax.CourseConfig(preset="straight"))
    assert diagnostics.short_of_a_lap(open_course) is None  # no lap to drive
