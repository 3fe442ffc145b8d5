"""The command line: happy paths, every error path with its message, no overwrite."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import wfjax
from wfjax import cli
from wfjax.report import text


def run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_tune_writes_result_and_figures_and_refuses_to_overwrite(tmp_path, capsys):
    out_dir = tmp_path / "out"
    code, out, err = run(capsys, "tune", "--generations", "4", "--out", str(out_dir), "--seed", "2")
    assert code == 0, err
    assert "[aca] generation 4/4" in out and "Kp=" in out and "ms per generation" in out
    assert "compiling first" in out and "of run (estimated)" in out  # a time estimate up front
    assert "on the straights: turn command on its clamp" in out  # the diagnostics line
    for name in cli.RESULT_FILES:
        assert (out_dir / name).stat().st_size > 0
    result = wfjax.TuneResult.from_json(out_dir / "result.json")
    assert result.seed == 2 and result.config.generations == 4
    assert not list(out_dir.glob(".*.tmp"))  # temporary files were renamed away
    assert (out_dir / "result.json").stat().st_mode & 0o044  # readable by others, not 0600
    before = (out_dir / "result.json").read_text()
    code, out, err = run(capsys, "tune", "--generations", "4", "--out", str(out_dir))
    assert code == 2
    assert err.strip().count("\n") == 0
    assert "already holds results (result.json" in err and "--force" in err
    assert (out_dir / "result.json").read_text() == before
    code, out, err = run(
        capsys, "tune", "--generations", "4", "--out", str(out_dir), "--force", "--seed", "3"
    )
    assert code == 0
    assert json.loads((out_dir / "result.json").read_text())["config"]["seed"] == 3


def test_compare_writes_both_and_a_table(tmp_path, capsys):
    out_dir = tmp_path / "cmp"
    # 4 generations: the ACA's program is test_tune_writes_result_and_figures...'s
    code, out, err = run(capsys, "compare", "--generations", "4", "--out", str(out_dir))
    assert code == 0, err
    for name in cli.COMPARE_FILES:
        assert (out_dir / name).exists()
    table = (out_dir / "summary.md").read_text()
    assert "| | ACA | GA |" in table and "ms per generation" in table
    assert wfjax.TuneResult.from_json(out_dir / "ga.json").optimizer == "ga"


def test_simulate(tmp_path, capsys):
    code, out, err = run(capsys, "simulate", "--gains", "0.3", "0", "0.3", "--out", str(tmp_path))
    assert code == 0 and "no collision" in out and (tmp_path / "path.png").exists()
    assert "(mse + 2 x turn effort)" in out  # the fitness includes the effort term: say so


def test_simulate_a_result_file_on_its_own_config(tmp_path, capsys):
    # A result of a corridor run: simulate RESULT.json drives the corridor with its gains
    # (not the L room with the default gains) and reports the result's own fitness.
    cfg = wfjax.TuneConfig(generations=4, course=wfjax.CourseConfig(preset="corridor"))
    result = wfjax.tune(cfg)
    path = tmp_path / "result.json"
    result.to_json(path)
    code, out, err = run(capsys, "simulate", str(path), "--out", str(tmp_path / "s"))
    assert code == 0, err
    assert out.startswith("corridor, Kp=") and f"fitness {result.fitness:.4f}" in out
    code, _, err = run(
        capsys, "simulate", str(path), "--gains", "0.3", "0", "0.3", "--out", str(tmp_path / "t")
    )
    assert code == 2 and "takes its gains and config from the result" in err


@pytest.mark.parametrize(
    "toml,message",
    [
        ("[aca]\nbeat = 5", "unknown key 'aca.beat'; did you mean 'aca.beta'?"),
        ("generations = 0", "generations=0 is invalid: must be an integer >= 1"),
        ("[robot]\nspeed = -3", "robot.speed=-3 is invalid"),
        ("x = [1,", "TOML syntax error"),
        ("[aca]\nq = 1e308", "aca.q=1e+308 is invalid"),  # a double, not a float32
        ("[acor]\nxi = 1e-320", "acor.xi=1e-320 is invalid"),
    ],
)
def test_config_errors_exit_2_with_one_line(tmp_path, capsys, toml, message):
    path = tmp_path / "c.toml"
    path.write_text(toml)
    code, out, err = run(capsys, "tune", "--config", str(path), "--out", str(tmp_path / "o"))
    assert code == 2
    assert message in err and err.startswith("wfjax: error: ")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "argv,message",
    [
        (["tune", "--config", "missing.toml"], "config file not found: missing.toml"),
        (
            ["tune", "--optimizer", "pso"],
            "optimizer='pso' is invalid: must be one of ('aca', 'acor', 'adam', 'evosax', 'ga', 'mmas') "
            "or a chain such as 'aca+adam'",
        ),
        (["tune", "--seed", "abc"], "argument --seed: invalid int value: 'abc'"),
        (["tune", "--generations", "-5"], "generations=-5 is invalid"),
        (["tune", "--bogus"], "unrecognized arguments: --bogus"),
        (["fly"], "invalid choice: 'fly'"),
        (
            ["simulate", "--gains", "nan", "0", "0"],
            "argument --gains: 'nan' is invalid: must be a finite number",
        ),
        ([], "the following arguments are required: command"),
        (["tune", "--out", ""], "--out '' is invalid: must name a file or folder (. for this one)"),
        (["export", "r.json", "--out", " "], "--out ' ' is invalid"),
    ],
)
def test_argument_errors_exit_2_with_one_line(tmp_path, capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_out_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    code, out, err = run(capsys, "tune", "--out", str(target))
    assert code == 2 and "exists and is not a folder" in err


def test_python_dash_m_entry_point(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "wfjax", "tune", "--optimizer", "nope"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        "wfjax: error: optimizer='nope' is invalid: must be one of "
        "('aca', 'acor', 'adam', 'evosax', 'ga', 'mmas') or a chain such as 'aca+adam'"
    )


def test_tune_with_robust_and_acor_from_a_config_file(tmp_path, capsys):
    path = tmp_path / "robust.toml"
    path.write_text(
        'optimizer = "acor"\ngenerations = 3\n[robust]\nsamples = 2\ncourses = ["rectangle"]\n'
        'aggregate = "worst"\n'
    )
    code, out, err = run(capsys, "tune", "--config", str(path), "--out", str(tmp_path / "o"))
    assert code == 0, err
    assert "ACOR on l_room" in out and "(mse + 2 x turn effort, worst over 2 scenarios)" in out
    result = wfjax.TuneResult.from_json(tmp_path / "o" / "result.json")
    assert result.config.robust.samples == 2 and "nominal_fitness" in result.summary


def test_compilation_cache_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("WFJAX_COMPILATION_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == str(tmp_path / "wfjax" / "xla")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == str(tmp_path / ".cache" / "wfjax" / "xla")
    for off in ("", "off", "OFF"):
        monkeypatch.setenv("WFJAX_COMPILATION_CACHE", off)
        assert cli.compilation_cache_dir() is None
    monkeypatch.setenv("WFJAX_COMPILATION_CACHE", str(tmp_path / "mine"))
    assert cli.compilation_cache_dir() == str(tmp_path / "mine")


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ('optimizer = "mmas"\n', "optimizer='mmas' in .* is not used: reproduce compares the paper's ACA"),
        ("generations = 40\n", r"generations=40 in .* is not used: reproduce runs --generations \(300\)"),
        (
            "[requirements]\nmin_phase_margin = 45.0\n",
            r"\[requirements\] in .* is not used: reproduce runs the paper's problem, without stability",
        ),
    ],
)
def test_reproduce_rejects_config_fields_it_does_not_use(tmp_path, capsys, toml, message):
    path = tmp_path / "cfg.toml"
    path.write_text(toml)
    code, out, err = run(capsys, "reproduce", "--config", str(path), "--out", str(tmp_path / "o"))
    assert code == 2
    assert re.search(message, err), err
    assert not (tmp_path / "o" / "reproduction.md").exists()


def test_simulate_has_its_own_default_folder():
    parser = cli.build_parser()
    assert parser.parse_args(["simulate"]).out == "wfjax-simulate"
    assert parser.parse_args(["tune"]).out == "wfjax-out"


def test_progress_lines_show_the_rate_and_time_left(capsys, monkeypatch):
    clock = iter([10.0, 10.5, 11.0])
    monkeypatch.setattr(cli.time, "perf_counter", lambda: next(clock))
    report = cli._progress("mmas")
    for done in (50, 100, 150):
        report(done, 300, 7.1, 7.2)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "[mmas] generation  50/300  best 7.1000  mean 7.2"
    assert lines[1].endswith("10.00 ms/gen, 2.0 s left")  # 0.5 s for 50 generations, 200 to go
    assert lines[2].endswith("10.00 ms/gen, 1.5 s left")


def test_an_unwritable_compilation_cache_is_a_warning_not_a_traceback(tmp_path, capsys, monkeypatch):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("WFJAX_COMPILATION_CACHE", str(tmp_path / "file" / "cache"))
    code, _, err = run(capsys, "simulate", "--gains", "nan", "0", "0")
    assert code == 2  # the command goes on (here to its own argument error)
    assert err.splitlines()[0].startswith(
        f"wfjax: warning: no compilation cache ({tmp_path / 'file' / 'cache'}"
    )
    assert "Traceback" not in err


def test_simulate_animate_writes_a_gif_of_the_run(tmp_path, capsys):
    from PIL import Image

    from wfjax import plotting

    (tmp_path / "short.toml").write_text("[simulation]\nsteps = 100\n")
    argv = ["simulate", "--config", tmp_path / "short.toml", "--out", tmp_path / "o", "--animate"]
    code, out, err = run(capsys, *map(str, argv))
    assert code == 0, err
    assert "run.gif" in out
    frames = plotting.animation_frames(100, 0.05, 10.0, 200)
    assert len(frames) == 51  # 5 s of simulated time at 10 frames per second
    with Image.open(tmp_path / "o" / "run.gif") as gif:
        assert gif.n_frames == len(frames) and gif.size == (720, 324)  # 10 x 4.5 in at 72 dpi
        assert gif.info["duration"] == 100  # ms per frame: real time


@pytest.mark.parametrize(
    ("steps", "dt", "fps", "cap"), [(800, 0.05, 10.0, 200), (7, 0.05, 10.0, 200), (10, 2.0, 1.0, 5)]
)
def test_animation_frames_are_evenly_spaced_and_capped(steps, dt, fps, cap):
    from wfjax import plotting

    frames = plotting.animation_frames(steps, dt, fps, cap)
    assert frames[0] == 0 and frames[-1] == steps - 1 and np.all(np.diff(frames) > 0)
    assert len(frames) == min(cap, steps, int(steps * dt * fps) + 1)
    with pytest.raises(ValueError, match="fps=0 is invalid"):
        plotting.animate(None, "x.gif", fps=0)


def test_run_time_estimate_by_hand():
    import dataclasses

    from wfjax import devices, driver

    cfg = wfjax.TuneConfig(generations=10, requirements=wfjax.RequirementsConfig.none())
    pairs = len(cfg.sensor.angles) * len(cfg.geometry.walls)  # 7 rays x 6 walls
    per_step = (driver.STEP_NS + driver.PAIR_NS * pairs) * 1e-9
    spread = devices.batch_devices(50)
    want = 10 * (50 * 800 * per_step / spread + driver.GENERATION_S)
    assert driver.estimated_run_seconds(cfg) == pytest.approx(want)
    robust = dataclasses.replace(cfg, robust=wfjax.RobustConfig(samples=4096))  # the slow case
    assert driver.estimated_run_seconds(robust) == pytest.approx(
        10 * (4096 * 50 * 800 * per_step / spread + driver.GENERATION_S)
    )
    margins = dataclasses.replace(cfg, requirements=wfjax.RequirementsConfig(min_phase_margin=30.0))
    assert driver.estimated_run_seconds(margins) == pytest.approx(want + 10 * 50 * driver.MARGINS_S)
    assert (
        text.duration(42.0) == "42 s" and text.duration(2044.0) == "34 min" and text.duration(7200) == "2.0 h"
    )


@pytest.mark.parametrize(
    "toml,cause",
    [
        ("generations = 6\n[simulation]\nsteps = 1", "simulation.steps = 1: too few ticks"),
        ("generations = 6\n[simulation]\ndt = 1e-7", "the robot drives 0.0016 cm in the whole run"),
    ],
)
def test_a_flat_landscape_is_an_error_not_a_tuned_result(tmp_path, capsys, toml, cause):
    # Every candidate scores the same: the first ant's gains would be printed as "tuned".
    path = tmp_path / "c.toml"
    path.write_text(toml)
    code, out, err = run(capsys, "tune", "--config", str(path), "--out", str(tmp_path / "o"))
    assert code == 2, err
    assert err.startswith("wfjax: error: every candidate scored ") and "the landscape is flat" in err
    assert cause in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "result.json").exists()
    # the API returns the result and says so in its diagnostics; a real run is not flagged
    flat = wfjax.tune(wfjax.load_config(path))
    assert flat.diagnostics["flat_landscape"] and "landscape is flat" in flat.diagnostics["warnings"][0]
    real = wfjax.tune(wfjax.TuneConfig(generations=4))  # the program of the command line's tune above
    assert not real.diagnostics["flat_landscape"]
