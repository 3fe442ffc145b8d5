"""The reproduction: statistics against hand computations, corner metrics, the report."""

import math

import numpy as np
import pytest

import wfjax
from wfjax.report import metrics as report_metrics
from wfjax.report import reproduce as _reproduce
from wfjax.report import stats


def test_rankdata_ties_get_average_ranks():
    np.testing.assert_array_equal(stats.rankdata([10, 20, 20, 5]), [2, 3.5, 3.5, 1])


def test_mann_whitney_by_hand():
    # a = (1, 2, 3), b = (4, 5, 6): every a below every b. U_a = 0, mean 4.5,
    # variance 3 * 3 * 7 / 12 = 5.25, z = (4.5 - 0.5) / sqrt(5.25) = 1.7457, p = 0.0809.
    result = stats.mann_whitney_u([1, 2, 3], [4, 5, 6])
    assert result.u == 0.0
    assert result.p == pytest.approx(math.erfc(4.0 / math.sqrt(5.25) / math.sqrt(2)), rel=1e-12)
    assert result.p == pytest.approx(0.0809, abs=1e-4)
    assert result.effect == 1.0
    # identical samples: no evidence of a difference
    same = stats.mann_whitney_u([1, 2, 3], [1, 2, 3])
    assert same.p == 1.0 and same.effect == 0.5
    # ties: a = (1, 2), b = (2, 3): pairs a > b: none, ties: one (2, 2) -> U = 0.5
    assert stats.mann_whitney_u([1, 2], [2, 3]).u == 0.5
    with pytest.raises(ValueError, match="two non-empty samples"):
        stats.mann_whitney_u([], [1])


def test_mann_whitney_detects_a_shift():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, 40), rng.normal(1.5, 1, 40)
    result = stats.mann_whitney_u(a, b)
    assert result.p < 1e-6 and result.effect > 0.8
    assert stats.mann_whitney_u(a, rng.normal(0, 1, 40)).p > 0.01


def test_first_within():
    assert report_metrics.first_within([10.0, 5.0, 2.01, 2.0, 2.0]) == 3
    assert report_metrics.first_within([3.0, 3.0]) == 1


def test_corner_metrics_on_a_known_run():
    cfg = wfjax.TuneConfig()
    traj = wfjax.simulate((0.3, 0.0, 0.3), cfg)
    metrics = report_metrics.corner_metrics(traj, cfg)
    assert metrics["corner_visits"] >= 6  # six corners in a lap of the L-shaped room
    near = np.abs(traj.error) > 0
    assert 0 < metrics["corner_peak_error"] <= np.abs(traj.error[near]).max()
    assert metrics["omega_variation"] == pytest.approx(np.abs(np.diff(traj.turn_rate)).sum())
    straight = wfjax.TuneConfig(course=wfjax.CourseConfig(preset="straight"))
    assert (
        report_metrics.corner_metrics(wfjax.simulate((0.3, 0.0, 0.3), straight), straight)["corner_visits"]
        == 0
    )


@pytest.mark.slow
def test_reproduce_writes_a_report_and_an_interrupted_one_resumes_to_it(tmp_path, capsys, monkeypatch):
    # One uninterrupted run (its report checked), then one stopped after two stages and resumed.
    import json

    from wfjax import api, cli

    args = ["reproduce", "--seeds", "2", "--generations", "4"]
    code = cli.main([*args, "--out", str(tmp_path / "a")])
    out, err = capsys.readouterr()
    assert code == 0, err
    report = (tmp_path / "a" / "reproduction.md").read_text()
    assert f"Made by `wfjax reproduce --seeds 2 --generations 4 --out {tmp_path / 'a'}`" in report
    for claim in ("final fitness", "stabilises", "corners", "time per generation"):
        assert claim in report
    assert "## The same claims under the Euler model" in report
    for name in _reproduce.REPORT_FILES:
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert "holds" in out or "fails" in out
    code = cli.main(["reproduce", "--seeds", "1", "--out", str(tmp_path / "x")])
    assert code == 2 and "--seeds 1 is invalid" in capsys.readouterr().err
    real = api.tune_seeds

    def stops_at_the_third_stage(cfg, *a, **k):
        if cfg.optimizer == "acor":  # the third stage, after the ACA's and the GA's
            raise KeyboardInterrupt  # as a Ctrl-C reaching Python between stages would
        return real(cfg, *a, **k)

    monkeypatch.setattr(api, "tune_seeds", stops_at_the_third_stage)
    out = tmp_path / "b"
    assert cli.main([*args, "--out", str(out)]) == 130
    assert "finished stages are kept for --resume" in capsys.readouterr().err
    assert not (out / "reproduction.md").exists()
    assert sorted(p.name for p in (out / cli.PARTIAL).iterdir()) == ["aca.json", "ga.json"]
    monkeypatch.setattr(api, "tune_seeds", real)
    assert cli.main([*args, "--out", str(out), "--resume"]) == 0
    assert not (out / cli.PARTIAL).exists()  # cleared once the report is written
    first, resumed = (json.loads((p / "reproduction.json").read_text()) for p in (tmp_path / "a", out))
    for name in ("aca", "ga", "acor"):
        assert resumed[name]["rows"] == first[name]["rows"], name
        assert resumed[name]["best_fitness"] == first[name]["best_fitness"], name
    assert resumed["euler_model"] == first["euler_model"]
    assert [c["claim"] for c in resumed["claims"]] == [c["claim"] for c in first["claims"]]
    for a, b in zip(first["claims"], resumed["claims"], strict=True):
        if "time" not in a["claim"]:  # timings are measured anew for the stage that reran
            assert a == b, a["claim"]
