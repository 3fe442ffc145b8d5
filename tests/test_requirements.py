"""[requirements]: stability margins enforced by a dominating penalty (wfjax.margins.penalized)."""

import dataclasses

import numpy as np
import pytest

import wfjax
from wfjax import margins, objective

TUNED = (0.37109, 0.09646, 0.28046)  # phase margin 21.04 deg, delay margin 69 ms
DAMPED = (0.2115, 0.1501, 0.2334)  # 30.4 deg, 120 ms
# The default objective's worst fitness, by hand: c_worst = max(100 - 20, 20)^2 = 6400 cm^2,
# (crash_weight 2 + stall_weight 1) x 6400.
WORST = 3 * 6400.0


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("min_phase_margin", 90.0, r"requirements.min_phase_margin=90.0 is invalid"),
        ("min_gain_margin", -1.0, r"requirements.min_gain_margin=-1.0 is invalid"),
        ("min_delay_margin", float("nan"), r"requirements.min_delay_margin=nan is invalid"),
    ],
)
def test_requirements_are_checked_when_built(field, value, message):
    with pytest.raises(ValueError, match=message):
        wfjax.RequirementsConfig(**{field: value})


def test_feasible_gains_keep_their_fitness_and_infeasible_ones_rank_below_every_run():
    cfg = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig(min_phase_margin=25.0, min_delay_margin=0.1))
    gains = np.array([DAMPED, TUNED, (np.nan, 0.1, 0.1)])
    got = wfjax.evaluate(gains, cfg)
    nominal = wfjax.evaluate(gains, wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none()))
    assert got[0] == nominal[0]  # meets both: untouched, to the bit
    m = margins.margins_numpy(gains[1:2], margins.loop_model(cfg))
    miss = (25.0 - m.phase_margin[0]) / 25.0 + (0.1 - m.delay_margin[0]) / 0.1  # hand-worked shortfalls
    assert got[1] == pytest.approx(WORST * (1 + miss), rel=1e-4)
    assert got[1] > WORST >= nominal.max()
    # NaN gains: phase margin -inf (its shortfall capped), delay margin 0 (a shortfall of 1)
    assert got[2] == pytest.approx(WORST * (1 + margins.MAX_VIOLATION + 1), rel=1e-6)


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_the_penalty_on_a_runs_own_fitness_gives_the_bits_of_evaluate(precision):
    # a result's final scoring penalises its summaries' fitness (objective.penalised) instead of
    # running the rollouts again: the bits of evaluate, for feasible and infeasible gains
    cfg = wfjax.TuneConfig(simulation=wfjax.SimulationConfig(precision=precision))
    rng = np.random.default_rng(3)
    gains = np.concatenate([[DAMPED, TUNED, (np.nan, 0.1, 0.1)], rng.uniform(0, 0.4, (9, 3))])
    want = wfjax.evaluate(gains, cfg)
    assert (want <= WORST).sum() >= 2 and (want > WORST).sum() >= 2  # both kinds
    nominal = wfjax.summarize(gains, cfg).fitness
    with objective.precision_scope(cfg):
        obj, args = objective.nominal(cfg, batch=len(gains))
        got = objective.penalised(obj, objective.as_gain_batch(gains, precision), nominal, args)
    np.testing.assert_array_equal(np.asarray(got), want)
    with pytest.raises(ValueError, match="penalised is for a nominal objective with requirements"):
        objective.penalised(obj._replace(requirements=None), gains, nominal, args)


def test_the_robust_aggregate_is_penalised_too():
    robust = wfjax.RobustConfig(samples=2, speed_jitter=0.1)
    req = wfjax.RequirementsConfig(min_phase_margin=25.0)
    got = wfjax.evaluate(np.array([DAMPED, TUNED]), wfjax.TuneConfig(robust=robust, requirements=req))
    off = wfjax.RequirementsConfig.none()
    free = wfjax.evaluate(np.array([DAMPED, TUNED]), wfjax.TuneConfig(robust=robust, requirements=off))
    assert got[0] == free[0] and got[1] > WORST


def test_a_tune_with_requirements_meets_them(tmp_path):
    toml = tmp_path / "req.toml"
    toml.write_text("generations = 80\n[requirements]\nmin_phase_margin = 30.0\nmin_delay_margin = 0.1\n")
    cfg = wfjax.load_config(toml)
    result = wfjax.tune(cfg)
    d = result.diagnostics
    assert d["phase_margin"] >= 30.0 and d["delay_margin"] >= 100.0 and d["closed_loop_stable"]
    assert result.fitness == float(wfjax.evaluate(result.gains, cfg)[0])
    assert result.fitness == result.summary["nominal_fitness"] < WORST
    assert not any("phase margin" in w for w in d["warnings"])
    reloaded = wfjax.TuneResult.from_dict(json_roundtrip(result))
    assert reloaded.config.requirements == cfg.requirements


def json_roundtrip(result):
    import json

    return json.loads(json.dumps(result.to_dict()))


def test_requirements_are_on_by_default_and_off_is_the_nominal_objective():
    assert wfjax.TuneConfig().requirements == wfjax.RequirementsConfig(30.0, 0.0, 0.1)
    off = dataclasses.replace(wfjax.TuneConfig(), requirements=wfjax.RequirementsConfig.none())
    assert not off.requirements.active
    assert wfjax.evaluate(TUNED, off)[0] < WORST < wfjax.evaluate(TUNED, wfjax.TuneConfig())[0]  # misses them
    assert wfjax.evaluate(DAMPED, wfjax.TuneConfig())[0] == wfjax.evaluate(DAMPED, off)[0]


def test_the_default_tune_meets_the_default_requirements():
    # the defaults' promise (docs/deploying.md): 30 deg and 100 ms at a small price
    result = wfjax.tune(wfjax.TuneConfig(generations=100))
    d = result.diagnostics
    assert d["phase_margin"] >= 30.0 and d["delay_margin"] >= 100.0 and d["requirements_met"]
    assert result.fitness == result.summary["nominal_fitness"] < 8.5


def test_a_result_that_misses_its_requirements_says_which():
    from wfjax import diagnostics

    req = wfjax.RequirementsConfig(min_phase_margin=25.0, min_gain_margin=6.5, min_delay_margin=0.1)
    cfg = wfjax.TuneConfig(requirements=req)
    d = diagnostics.diagnose(TUNED, 7.27, np.full(8, 7.27), {"straight_steps": 0}, cfg)
    assert d["requirements_met"] is False
    assert (
        "requirements not met: phase margin 21.0 deg < 25; delay margin 69 ms < 100; "
        "gain margin +6.2 dB < +6.5" in d["warnings"]
    )
    d = diagnostics.diagnose(
        DAMPED,
        7.6,
        np.full(8, 7.6),
        {"straight_steps": 0},
        wfjax.TuneConfig(requirements=wfjax.RequirementsConfig(min_phase_margin=30.0, min_delay_margin=0.1)),
    )
    assert d["requirements_met"] is True and not any("requirements" in w for w in d["warnings"])
