"""tune / minimize: determinism, chunking, result round trip, the acceptance run."""

import dataclasses
import functools
import json

import chex
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import wfjax
from wfjax import driver

# the default chunk of 50: a run of any length of the default structure is one program, which
# the default runs here and in other files share
SHORT = wfjax.TuneConfig(generations=20)


def test_same_seed_bit_identical_other_seed_differs():
    a, b = wfjax.tune(SHORT), wfjax.tune(SHORT)
    assert a.gains == b.gains
    chex.assert_trees_all_equal(a.history, b.history)
    c = wfjax.tune(dataclasses.replace(SHORT, seed=1))
    assert c.gains != a.gains


@pytest.mark.parametrize("optimizer", ["aca", "ga"])
def test_chunking_does_not_change_results(optimizer):
    cfg = dataclasses.replace(SHORT, optimizer=optimizer, generations=23)
    whole = wfjax.tune(cfg)  # one chunk of the default 50: the program of SHORT's runs
    pieces = wfjax.tune(dataclasses.replace(cfg, chunk=7))  # 7 + 7 + 7 + 2: one program, other trips
    assert whole.gains == pieces.gains
    chex.assert_trees_all_equal(whole.history, pieces.history)
    # a run of another length, the same structure: the same program (its trip count an argument)
    shorter = wfjax.tune(dataclasses.replace(cfg, chunk=7, generations=9))  # 7 + 2
    assert shorter.timing.compile_s == 0.0
    chex.assert_trees_all_equal(shorter.history, type(whole.history)(*(a[:9] for a in whole.history)))


@given(generations=st.integers(1, 2000), chunk=st.integers(1, 300))
def test_a_run_is_called_in_chunks_of_chunk_and_the_rest(generations, chunk):
    lengths = driver.chunk_lengths(generations, chunk)
    assert sum(lengths) == generations and lengths[:-1] == [chunk] * (len(lengths) - 1)
    assert 1 <= lengths[-1] <= chunk
    assert driver.chunk_lengths(61, 50) == [50, 11] and driver.chunk_lengths(60, 30) == [30, 30]


def test_result_fitness_is_evaluate_of_gains_and_history_is_consistent():
    result = wfjax.tune(SHORT)
    assert result.fitness == float(wfjax.evaluate(result.gains, SHORT)[0])
    h = result.history
    chex.assert_shape([h.best_fitness, h.mean_fitness, h.generation_best], (20,))
    chex.assert_shape(h.best_gains, (20, 3))
    assert np.all(np.diff(h.best_fitness) <= 0)
    assert np.all(h.best_fitness <= h.generation_best)
    assert h.best_fitness[-1] == pytest.approx(result.fitness, rel=1e-5)
    assert result.timing.ms_per_generation > 0 and result.timing.run_s > 0


@pytest.mark.parametrize("optimizer", ["aca", "acor"])
def test_tune_in_float64_keeps_the_optimiser_in_float32_and_scores_like_evaluate(optimizer):
    # Under x64 an optimiser's update (the ACA's visibility, ACOR's archive) was promoted to
    # float64 and the generation scan refused the carry; the state now keeps its dtypes.
    sim = dataclasses.replace(SHORT.simulation, precision="float64")
    cfg = dataclasses.replace(SHORT, optimizer=optimizer, generations=6, chunk=3, simulation=sim)
    result = wfjax.tune(cfg)
    assert result.fitness == float(wfjax.evaluate(result.gains, cfg)[0])
    assert result.history.best_gains.dtype == np.float32
    assert np.all(np.diff(result.history.best_fitness) <= 0)


def test_the_unrolled_cast_gives_the_run_of_the_reduction(monkeypatch):
    # tune's optimiser calls are compiled with the ray cast unrolled (objective.nominal's
    # unrolled_cast), as they are not for a gradient optimiser: forced off, the same run must
    # give the same result, history included.
    got = wfjax.tune(SHORT)
    from wfjax import plan

    monkeypatch.setattr(wfjax.api, "plan", lambda cfg: plan.plan(cfg)._replace(unrolled_cast=False))
    want = wfjax.tune(SHORT)
    assert (got.gains, got.fitness) == (want.gains, want.fitness)
    np.testing.assert_array_equal(got.history.best_fitness, want.history.best_fitness)
    np.testing.assert_array_equal(got.history.mean_fitness, want.history.mean_fitness)


def test_second_tune_does_not_recompile():
    wfjax.tune(SHORT)
    again = wfjax.tune(dataclasses.replace(SHORT, seed=5))
    assert again.timing.compile_s == 0.0


def test_json_round_trip(tmp_path):
    result = wfjax.tune(dataclasses.replace(SHORT, optimizer="ga"))
    path = tmp_path / "result.json"
    result.to_json(path)
    back = wfjax.TuneResult.from_json(path)
    assert back.gains == result.gains and back.fitness == result.fitness
    assert back.config == result.config and back.seed == result.seed and back.optimizer == "ga"
    chex.assert_trees_all_close(back.history, result.history)
    assert back.versions["jax"] == result.versions["jax"]
    assert back.summary == result.summary
    # the reloaded config reproduces the run
    assert wfjax.tune(back.config).gains == result.gains


def test_from_json_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="result file not found"):
        wfjax.TuneResult.from_json(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        wfjax.TuneResult.from_json(bad)
    bad.write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a wfjax result"):
        wfjax.TuneResult.from_json(bad)


def test_progress_is_reported_per_chunk():
    calls = []
    cfg = dataclasses.replace(SHORT, generations=110)
    wfjax.tune(cfg, progress=lambda done, total, best, mean: calls.append((done, total)))
    assert calls == [(50, 110), (100, 110), (110, 110)]


def test_an_interrupt_while_the_next_chunk_runs_leaves_later_runs_exact():
    # The driver dispatches chunk k+1 before it reads chunk k's record back and calls
    # progress: an interrupt raised there must wait for the running chunk (whose devices may
    # be meeting in the spinning gather) and leave the next run as a fresh process's.
    cfg = dataclasses.replace(SHORT, generations=150)
    calls = []

    def interrupt(done, total, best, mean):
        calls.append(done)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        wfjax.tune(cfg, progress=interrupt)
    assert calls == [50]
    again, fresh = wfjax.tune(cfg), wfjax.tune(cfg)
    assert again.gains == fresh.gains
    chex.assert_trees_all_equal(again.history, fresh.history)


def test_default_tune_finishes_a_lap_without_collision_for_seeds_0_to_4():
    # The paper's settings (50 ants, 300 generations); tune_seeds(cfg, [s])[0] == tune(seed=s)
    # (test_devices.py), so the five runs go in one compiled program.
    cfg = wfjax.TuneConfig()
    lap = wfjax.lap_length(cfg)
    hand_picked = float(wfjax.evaluate((0.3, 0.0, 0.3), cfg)[0])
    results = wfjax.tune_seeds(cfg, range(5))
    # 800 steps drive 800 cm; the lap along the wall needs longer (outer corners add drive, no wall)
    longer = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, steps=1000))
    laps = wfjax.summarize(np.array([r.gains for r in results]), longer)
    for k, result in enumerate(results):
        assert not result.summary["crashed"] and result.summary["lost_steps"] == 0, result.seed
        assert result.summary["progress"] >= 0.85 * lap, result.seed
        assert not laps.crashed[k] and laps.progress[k] >= lap, result.seed
    # The median beats the hand-picked gain set; the paper's ACA can stagnate above it on a
    # seed (seed 3 does: its visibility never evaporates).
    assert np.median([r.fitness for r in results]) < hand_picked


@functools.cache
def _small_result():
    import jax.numpy as jnp

    cfg = wfjax.TuneConfig(population=8, generations=4, chunk=4)
    return wfjax.minimize(lambda g: jnp.sum(g * g, axis=1), cfg)


def _small_result_dict():
    return _small_result().to_dict()


@pytest.mark.parametrize(
    ("tamper", "message"),
    [
        (lambda d: [d], r"not a wfjax result: a JSON list, not an object"),
        (lambda d: {k: v for k, v in d.items() if k != "gains"}, r"result has no 'gains'"),
        (
            lambda d: {**d, "gains": d["gains"][:2]},
            r"result.gains has shape \(2,\): must be real numbers of shape \(3,\)",
        ),
        (lambda d: {**d, "gains": [float("nan"), 0, 0]}, r"result.gains holds NaN"),
        (lambda d: {**d, "fitness": float("inf")}, r"result.fitness holds inf"),
        (lambda d: {**d, "fitness": "low"}, r"result.fitness='low' is invalid"),
        (
            lambda d: {**d, "history": {**d["history"], "best_fitness": d["history"]["best_fitness"][:3]}},
            r"result.history.best_fitness has shape \(3,\): must be real numbers of shape \(4,\)",
        ),
        (lambda d: {**d, "history": {"best_fitness": []}}, r"result.history has keys \['best_fitness'\]"),
        (lambda d: {**d, "timing": [1, 2, 3]}, r"result.timing is a list: must be an object"),
        (lambda d: {**d, "config": {**d["config"], "population": 0}}, r"population=0 is invalid"),
        # tampered: numbers as strings, gains out of the box, gains or fitness edited alone
        (lambda d: {**d, "gains": [str(g) for g in d["gains"]]}, r"result.gains=\['.*'\] is invalid"),
        (lambda d: {**d, "gains": [5.0, 0.0, 0.0]}, r"result.gains=\(5.0, 0.0, 0.0\) is invalid: must lie"),
        (
            lambda d: {**d, "gains": [d["gains"][0] * 1.5, *d["gains"][1:]]},
            r"must be the run's best, result.history.best_gains\[-1\] = .* \(was the file edited\?\)",
        ),
        (
            lambda d: {**d, "fitness": d["fitness"] * 0.5},
            r"result.fitness=.* must be the run's best, result.history.best_fitness\[-1\]",
        ),
    ],
)
def test_from_json_validates_the_whole_document(tmp_path, tamper, message):
    path = tmp_path / "r.json"
    path.write_text(json.dumps(tamper(_small_result_dict())))
    with pytest.raises(ValueError, match=message):
        wfjax.TuneResult.from_json(path)


def test_a_result_of_another_version_loads_with_a_warning(tmp_path):
    data = _small_result_dict()
    data["versions"] = {**data["versions"], "jax": "0.4.1"}
    path = tmp_path / "r.json"
    path.write_text(json.dumps(data))
    with pytest.warns(UserWarning, match=r"written by jax 0.4.1 \(this is "):
        back = wfjax.TuneResult.from_json(path)
    assert back.gains == tuple(data["gains"])


def test_the_command_line_prints_a_warning_as_one_line(monkeypatch, capsys):
    import logging
    import warnings

    from wfjax import cli

    def warn():
        warnings.warn("wfjax: something\n  to know", UserWarning, stacklevel=1)
        warnings.warn("a numpy matter", RuntimeWarning, stacklevel=1)
        logging.getLogger("matplotlib.font_manager").warning("Matplotlib is building the font cache")

    monkeypatch.setattr(cli, "compilation_cache_dir", lambda: warn())
    assert cli.main(["tune", "--help"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["wfjax: warning: something to know", "wfjax: warning: RuntimeWarning: a numpy matter"]
    assert warnings.showwarning is not cli._one_line_warning  # given back
    assert logging.getLogger("matplotlib").level == logging.NOTSET  # and matplotlib's level
