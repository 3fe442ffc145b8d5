"""The command line under faults: Ctrl-C, a locked or unwritable output folder, a full disk.

Each runs the real command in a subprocess (signals and file systems are involved).
"""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest

from wfjax import files

SHORT = ["--generations", "20"]


def command(*argv, env=None, cached=True):
    """``wfjax *argv`` in a child; ``cached``: loading what the suite compiled (conftest's
    cache, through JAX's environment variables), else compiling every program."""
    env = {**os.environ, "WFJAX_COMPILATION_CACHE": "off", **(env or {})}
    if not cached:
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return subprocess.Popen(
        [sys.executable, "-m", "wfjax", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


UNCONSTRAINED = "[requirements]\nmin_phase_margin = 0.0\nmin_gain_margin = 0.0\nmin_delay_margin = 0.0\n"


def long_tune(tmp_path, out, cached=True):
    """A CLI tune that cannot finish before a signal on a loaded machine (about 100 s), of the
    unconstrained problem (these tests are of the signal handling, not the margins' compile)."""
    config = tmp_path / "unconstrained.toml"
    config.write_text(UNCONSTRAINED)
    argv = ("tune", "--config", str(config), "--out", str(out), "--force", "--generations", "50000")
    return command(*argv, cached=cached)


def wait_for(proc, text, timeout=120):
    """Read stdout until a line holds ``text``."""
    start = time.time()
    while time.time() - start < timeout:
        line = proc.stdout.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"never printed {text!r}")


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["compile", "run"])
def test_ctrl_c_exits_130_with_one_line_and_leaves_the_folder_as_it_was(tmp_path, moment):
    out = tmp_path / "o"
    out.mkdir()
    (out / "result.json").write_text("earlier")  # replaced only by a finished run
    proc = long_tune(tmp_path, out, cached=moment != "compile")  # a signal inside XLA's compile
    wait_for(proc, "compiling first" if moment == "compile" else "[aca] generation")
    if moment == "compile":
        time.sleep(0.5)  # inside the compile
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip() == "wfjax: interrupted (the output folder holds what it held before)"
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]
    assert (out / "result.json").read_text() == "earlier"


@pytest.mark.parametrize("times", [1, 2])
def test_sigterm_in_a_run_is_a_ctrl_c_exit_143_and_the_folder_as_it_was(tmp_path, times):
    # What kill, systemd and Slurm send: the same rollback as Ctrl-C, no stale lock, no
    # results left set aside in .wfjax-previous; a second signal stops at once, rolled back too.
    out = tmp_path / "o"
    out.mkdir()
    (out / "result.json").write_text("earlier")
    proc = long_tune(tmp_path, out)
    wait_for(proc, "[aca] generation")
    for _ in range(times):
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    if times == 1:
        assert err.strip() == "wfjax: interrupted (the output folder holds what it held before)"
    else:
        assert "wfjax: interrupted" in err  # at once, or at the chunk end if the first came first
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]
    assert (out / "result.json").read_text() == "earlier"


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_before_the_output_folder_is_one_line_and_no_folder(tmp_path, monkeypatch, capsys, name):
    # The first moments of a command (devices, the cache, the config): the signal is held
    # until Python is in charge, never dropped inside a callback of XLA's, and the command
    # stops before it touches --out.
    from wfjax import cli

    number = getattr(signal, name)

    def cache_dir():
        os.kill(os.getpid(), number)
        return None

    monkeypatch.setattr(cli, "compilation_cache_dir", cache_dir)
    out = tmp_path / "o"
    assert cli.main(["simulate", "--out", str(out)]) == 128 + number
    err = capsys.readouterr().err.strip()
    assert err == "wfjax: interrupted (the output folder holds what it held before)"
    assert not out.exists()
    assert signal.getsignal(number) is not cli._INTERRUPTS._handle  # the handlers are given back


@pytest.mark.parametrize("signals", [("SIGINT",), ("SIGTERM",), ("SIGTERM", "SIGINT")])
def test_a_signal_before_the_command_loads_is_held_for_it(tmp_path, signals):
    # wfjax.__main__ (the script's entry) holds signals from its first line, while the
    # command's own modules load; the command answers them as its own: one line, nothing
    # written; a second one stops at once.
    out = tmp_path / "o"
    kills = "; ".join(f"os.kill(os.getpid(), signal.{name})" for name in signals)
    code = (
        f"import os, signal, sys; import wfjax.__main__ as entry; {kills}; "
        f"sys.argv = ['wfjax', 'simulate', '--out', {str(out)!r}]; raise SystemExit(entry.main())"
    )
    env = {**os.environ, "WFJAX_COMPILATION_CACHE": "off"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 128 + getattr(signal, signals[-1] if len(signals) > 1 else signals[0])
    if len(signals) == 1:
        assert proc.stderr.strip() == "wfjax: interrupted (the output folder holds what it held before)"
    else:
        assert proc.stderr.strip() == "wfjax: interrupted"
    assert not out.exists()


def test_a_signal_while_the_files_are_written_rolls_them_back(tmp_path, monkeypatch, capsys):
    from wfjax import cli, plotting

    out = tmp_path / "o"
    out.mkdir()
    (out / "path.png").write_text("earlier")
    save, sent = plotting.save, []

    def save_then_signal(ax, path):
        save(ax, path)
        if not sent:  # once, after the first figure is written (a second signal stops at once)
            sent.append(path)
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(plotting, "save", save_then_signal)
    assert cli.main(["simulate", "--out", str(out), "--force"]) == 143
    assert "interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["path.png"]
    assert (out / "path.png").read_text() == "earlier"


def test_a_second_command_on_a_folder_in_use_fails_at_once(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / files.LOCK).write_text(str(os.getpid()))  # a live process holds it
    start = time.time()
    proc = command("tune", "--out", str(out), *SHORT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert err.strip() == f"wfjax: error: {out} is in use by another wfjax command (pid {os.getpid()})"
    assert time.time() - start < 30  # before any compile


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    (out / files.LOCK).write_text(dead.stdout.strip())
    folder = files.OutputFolder(out, False, ["a.txt"])
    with folder:
        (out / "a.txt").write_text("x")
    assert not (out / files.LOCK).exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused_before_any_work(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        proc = command("tune", "--out", str(out), *SHORT)
        _, err = proc.communicate(timeout=120)
    finally:
        out.chmod(0o700)
    assert proc.returncode == 1
    assert err.strip().startswith(f"wfjax: error: cannot write to --out {out}")


def test_out_below_a_regular_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("")
    proc = command("tune", "--out", str(tmp_path / "file" / "o"), *SHORT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert err.strip().startswith(f"wfjax: error: cannot write to --out {tmp_path / 'file' / 'o'}")
    assert "Traceback" not in err


def test_a_failure_while_writing_restores_the_previous_results(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "a.txt").write_text("before")
    with pytest.raises(OSError, match="No space left"):
        with files.OutputFolder(out, True, ["a.txt", "b.txt"]):
            (out / "a.txt").write_text("half")
            (out / "b.txt").write_text("new")
            raise OSError(28, "No space left on device")  # what a full disk raises
    assert (out / "a.txt").read_text() == "before"
    assert not (out / "b.txt").exists()
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]


def test_a_full_disk_is_one_line_with_exit_1(tmp_path, monkeypatch, capsys):
    from wfjax import cli

    def full(path, text):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(files, "write_text", full)
    code = cli.main(["tune", "--out", str(tmp_path / "o"), "--generations", "4"])  # test_cli's program
    err = capsys.readouterr().err
    assert code == 1
    assert (
        err.strip()
        == f"wfjax: error: could not write: {tmp_path / 'o' / 'result.json'}: No space left on device"
    )
    assert not (tmp_path / "o" / "result.json").exists()


def test_a_run_that_cannot_fit_in_memory_is_refused_before_it_runs(monkeypatch):
    import wfjax
    from wfjax import driver

    monkeypatch.setattr(driver, "memory_limits", lambda: [(2**10, "a test's 1 KiB")])
    compiled = []
    real_compile = driver._compiled_chunk
    monkeypatch.setattr(
        driver, "_compiled_chunk", lambda *a, **k: compiled.append(1) or real_compile(*a, **k)
    )
    cfg = wfjax.TuneConfig(population=64, generations=2, chunk=2)
    # refused on the estimate, before anything compiles
    with pytest.raises(ValueError, match=r"needs about 0.00 GiB \(estimated before compiling: 64 candidates"):
        wfjax.tune(cfg)
    assert not compiled
    # past the estimate, XLA's own account of the compiled program is checked before it runs
    monkeypatch.setattr(driver, "CANDIDATE_BYTES", 0)
    monkeypatch.setattr(driver, "STATE_COPIES", 0)
    driver._COMPILED.clear()
    with pytest.raises(
        ValueError,
        match=r"this run needs about .* GiB \(XLA: .* but 0.00 GiB is available \(a test's 1 KiB\): reduce",
    ):
        wfjax.tune(cfg)
    assert compiled
    driver._COMPILED.clear()  # the refused program must not be the cached one for later tests


def test_the_memory_check_counts_the_optimisers_state(monkeypatch):
    import wfjax
    from wfjax import driver

    # 60,000 archive entries x (3 gains + 1 fitness) x 4 bytes, three copies: 2.9 MB on top
    monkeypatch.setattr(driver, "memory_limits", lambda: [(3_000_000, "a test's 3 MB")])
    cfg = wfjax.TuneConfig(optimizer="acor", population=8, generations=2, chunk=2)
    big = dataclasses.replace(cfg, acor=wfjax.ACORConfig(archive_size=60_000))
    with pytest.raises(
        ValueError, match=r"\+ the acor state 3 x 0.00 GiB.*reduce .* or the acor state \(acor.archive_size\)"
    ):
        wfjax.tune(big)
    driver._COMPILED.clear()


def test_a_process_limit_is_a_memory_limit():
    # ulimit -v (RLIMIT_AS), not only the machine's free memory: the tightest one is named.
    code = (
        "import resource; from wfjax import driver; held = driver._status_bytes('VmSize'); "
        "resource.setrlimit(resource.RLIMIT_AS, (held + 2**30, resource.RLIM_INFINITY)); "
        "have, what = min(driver.memory_limits()); print(round(have / 2**30, 1), what)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split(" ", 1)[1].strip() == "the process's address-space limit (ulimit -v)"
    assert 0.9 <= float(out.split()[0]) <= 1.0


def test_long_trajectories_are_decimated_for_plotting():
    import numpy as np

    from wfjax import plotting

    values = np.arange(1_000_003)
    thin = plotting._thin(values)
    assert len(thin) <= plotting.MAX_POINTS + 1 and thin[0] == 0 and thin[-1] == values[-1]
    assert len(plotting._thin(np.arange(500))) == 500  # short ones are drawn whole


@pytest.mark.slow
def test_ctrl_c_stops_a_study_after_a_batch_and_resume_finishes_it(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(
        "seeds = 20\nbatch = 2\n[base]\ngenerations = 4\nchunk = 4\npopulation = 8\n"
        "[base.simulation]\nsteps = 100\n[base." + UNCONSTRAINED.lstrip("[")
    )
    out = tmp_path / "o"
    proc = command("study", str(study), "--out", str(out), "--cores", "1")
    wait_for(proc, "[study] batch 1/10")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip() == "wfjax: interrupted (the study's finished batches stay in its table: --resume)"
    rows = len((out / "results.csv").read_text().splitlines()) - 1
    assert 2 <= rows < 20 and rows % 2 == 0  # whole batches of two: the interrupt waits for the one in flight
    proc = command("study", str(study), "--out", str(out), "--cores", "1", "--resume")
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    colonies = [int(line.split(",")[0]) for line in (out / "results.csv").read_text().splitlines()[1:]]
    assert colonies == list(range(20))


def test_write_errors_name_the_target_not_the_temporary_file(tmp_path):
    # Renaming the temporary file onto a folder fails (as root too): the error names the target.
    target = tmp_path / "w.yaml"
    target.mkdir()
    with pytest.raises(IsADirectoryError) as caught:
        files.write_text(target, "x")
    assert caught.value.filename == str(target) and ".tmp" not in str(caught.value)
    assert [p.name for p in tmp_path.iterdir()] == ["w.yaml"]  # and the temporary file is gone


def test_a_file_that_is_not_utf8_is_one_line_naming_it(tmp_path, capsys):
    from wfjax import cli

    bad = tmp_path / "c.toml"
    bad.write_bytes(b"generations = 3\n# caf\xe9\n")
    assert cli.main(["tune", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"wfjax: error: config file {bad} is not UTF-8 text (invalid continuation byte at byte 21)"
