"""Studies: expansion and validation, the table against colonies run alone, resume, two
processes under jax.distributed, the report."""

import csv
import json
import os
import re
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

import wfjax
from wfjax import cli, study
from wfjax.report import study as report

BASE = {"generations": 6, "chunk": 6, "population": 8, "simulation": {"steps": 300}}
SMALL = {"seeds": [4, 9, 11], "batch": 4, "base": BASE, "axes": {"aca.beta": [1.0, 5.0]}}
STUDY_TOML = """seeds = [4, 9, 11]
batch = 4
[base]
generations = 6
chunk = 6
population = 8
[base.simulation]
steps = 300
[axes]
"aca.beta" = [1.0, 5.0]
"""
TIMING = set(study.TIMING)


def rows(path) -> list[dict]:
    """The table's rows without the timing columns (which differ between runs)."""
    with open(path) as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "whole"
    return study.run_study(study.study_from_dict(SMALL), out, progress=None)


def test_grid_order_groups_and_columns():
    s = study.study_from_dict(
        {
            "seeds": 2,
            "batch": 3,
            "base": BASE,
            "axes": {"course.preset": ["l_room", "rectangle"], "aca.beta": [1.0, 2.0]},
        }
    )
    assert len(s) == 8 and s.seeds == (0, 1)
    assert s.columns[:4] == ["colony", "course.preset", "aca.beta", "seed"]
    assert "final_fitness" in s.columns
    assert [s.values(c) for c in (0, 2, 4, 7)] == [
        ("l_room", 1.0),
        ("l_room", 2.0),
        ("rectangle", 1.0),
        ("rectangle", 2.0),
    ]
    assert s.config(3).aca.beta == 2.0 and s.config(3).seed == 1 and s.config(5).course.preset == "rectangle"
    # aca.beta is a traced number: one program per course, cut into batches of 3 (the last padded)
    assert [(b.members, b.size) for b in s.batches()] == [([0, 1, 2], 3), ([3], 3), ([4, 5, 6], 3), ([7], 3)]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"seeds": 2, "axis": {}}, "unknown study key 'axis'; did you mean 'axes'?"),
        ({"axes": {"aca.betta": [1.0]}}, "unknown field 'aca.betta'; did you mean 'aca.beta'?"),
        ({"axes": {"acca.beta": [1.0]}}, "unknown section in 'acca.beta'; did you mean 'aca.beta'?"),
        ({"axes": {"seed": [1, 2]}}, "'seed' is not an axis"),
        ({"axes": {"populaton": [8]}}, "unknown field 'populaton'; did you mean 'population'?"),
        ({"axes": {"aca.beta": []}}, "axes.'aca.beta'=[] is invalid: must be a non-empty list"),
        ({"axes": {"aca.beta": [1.0, 1.0]}}, "must be distinct values"),
        ({"seeds": 0}, "seeds=0 is invalid"),
        ({"seeds": [1, 1]}, "seeds=[1, 1] is invalid: must be distinct seeds"),
        ({"seeds": [-1]}, "seeds[0]=-1 is invalid"),
        ({"batch": 0}, "batch=0 is invalid"),
        ({"base": 3}, "base=3 is invalid"),
        (
            {"axes": {"course.preset": ["l_room"], "aca.beta": [1.0, -2.0]}},
            "the combination course.preset='l_room', aca.beta=-2.0 is invalid: aca.beta=-2.0 is invalid",
        ),
        ({"base": {"generatons": 3}}, "unknown key 'generatons'; did you mean 'generations'?"),
        (  # refused from the axes' lengths, before a million configs are built (about an hour)
            {"axes": {f"aca.{k}": [0.5 + j for j in range(100)] for k in ("alpha", "beta", "q")}},
            "axes give 1,000,000 combinations (100 x 100 x 100): at most 10,000 in one study",
        ),
    ],
)
def test_a_bad_study_is_refused_before_anything_runs(data, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        study.study_from_dict(data)


def test_the_table_holds_each_colony_as_if_it_ran_alone(uninterrupted):
    table = rows(uninterrupted)
    assert [int(r["colony"]) for r in table] == list(range(6))
    assert [r["seed"] for r in table] == ["4", "9", "11"] * 2
    assert [r["aca.beta"] for r in table] == ["1.0"] * 3 + ["5.0"] * 3
    # colony 5 ran in the padded second batch, colony 1 in the first: each equals its run alone
    for colony in (1, 5):
        alone = wfjax.tune(study.study_from_dict(SMALL).config(colony))
        row = table[colony]
        assert float(row["final_fitness"]) == alone.fitness
        assert (float(row["kp"]), float(row["ki"]), float(row["kd"])) == alone.gains
        assert int(row["crashed"]) == int(alone.summary["crashed"])
    stored = json.loads((uninterrupted.parent / study.STUDY).read_text())
    assert stored["axes"] == {"aca.beta": [1.0, 5.0]} and stored["versions"]["wfjax"] == wfjax.__version__


def test_interrupted_and_resumed_gives_the_same_table(uninterrupted, tmp_path):
    s = study.study_from_dict(SMALL)
    out = tmp_path / "resumed"
    study.run_study(s, out, progress=None, stop_after=1)  # as if stopped after the first batch
    assert len(rows(out / study.TABLE)) == 4
    with open(out / study.TABLE, "a") as f:
        f.write("4,5.0,4,7.1")  # a torn line: the process died while writing
    with pytest.raises(wfjax.files.OutputError, match=r"already holds a study .*run_study: resume=True"):
        study.run_study(s, out, progress=None)  # neither --resume nor --force
    lines = []
    study.run_study(s, out, resume=True, progress=lines.append)
    assert rows(out / study.TABLE) == rows(uninterrupted)
    assert lines == [
        "[study] batch 2/2: 6/6 colonies, " + lines[0].split("colonies, ")[1]
    ]  # only the rest ran
    other = study.study_from_dict({**SMALL, "seeds": [4, 9]})
    with pytest.raises(ValueError, match=r"holds another study than this one.*run_study: another out"):
        study.run_study(other, out, resume=True, progress=None)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_two_processes_under_jax_distributed_give_the_same_table(uninterrupted, tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(STUDY_TOML)
    out = tmp_path / "two"
    port = free_port()
    env = {**os.environ, "WFJAX_COMPILATION_CACHE": os.environ.get("WFJAX_TEST_XLA_CACHE", "off")}
    command = [sys.executable, "-m", "wfjax", "study", str(path), "--out", str(out), "--cores", "1"]

    def launch(port):
        procs = [
            subprocess.Popen(
                [
                    *command,
                    "--coordinator",
                    f"localhost:{port}",
                    "--num-processes",
                    "2",
                    "--process-id",
                    str(i),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            )
            for i in range(2)
        ]
        return procs, [p.communicate(timeout=300) for p in procs]

    procs, outputs = launch(port)
    for proc, (_, stderr) in zip(procs, outputs, strict=True):
        assert proc.returncode == 0, stderr[-2000:]
    assert "on 2 processes" in outputs[0][0] and "[study] batch 2/2" in outputs[0][0]
    assert "study" not in outputs[1][0]  # process 0 alone reports
    assert rows(out / study.TABLE) == rows(uninterrupted)  # row for row
    with open(out / study.TABLE) as f:
        batches = [r["batch"] for r in csv.DictReader(f)]
    assert batches == ["0"] * 4 + ["1"] * 2
    # again, without --resume: process 0 refuses, and process 1 stops with it instead of waiting
    procs, outputs = launch(free_port())
    assert [p.returncode for p in procs] == [2, 2]
    assert "already holds a study (results.csv); use --resume or --force" in outputs[0][1]
    assert "process 0 could not start the study" in outputs[1][1]


def test_report_medians_and_figures(uninterrupted, capsys):
    folder = uninterrupted.parent
    code = cli.main(["study", "--report", str(folder)])
    assert code == 0, capsys.readouterr().err
    text = (folder / "report.md").read_text()
    table = rows(uninterrupted)
    for beta in ("1.0", "5.0"):
        fitness = [float(r["final_fitness"]) for r in table if r["aca.beta"] == beta]
        assert f"| {beta} | 3 | {np.median(fitness):.5g} |" in text
    assert (folder / "axis-aca_beta.png").stat().st_size > 0
    summary = report.axis_summary(study.read_table(folder), json.loads((folder / study.STUDY).read_text()))
    assert summary["aca.beta"]["1.0"]["n"] == 3


def test_study_command_errors(tmp_path, capsys):
    code = cli.main(["study"])
    assert code == 2 and "needs a study file" in capsys.readouterr().err
    code = cli.main(["study", "--report", str(tmp_path / "none")])
    assert code == 2 and "study file (study.json) not found" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text('[axes]\n"aca.beta" = [1.0, -1.0]\n')
    code = cli.main(["study", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "the combination aca.beta=-1.0 is invalid" in err and "\n" not in err.strip()
    assert not (tmp_path / "o").exists()  # refused before anything was made
    code = cli.main(["study", str(tmp_path / "bad.toml"), "--coordinator", "localhost:1"])
    assert code == 2 and "go together" in capsys.readouterr().err
    code = cli.main(["study", str(tmp_path / "bad.toml"), "--report", str(tmp_path)])
    assert code == 2 and "takes no study file" in capsys.readouterr().err
    code = cli.main(["study", str(tmp_path / "bad.toml"), "--cores", "0"])
    assert code == 2 and "--cores 0 is invalid: must be >= 1" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / study.STUDY).write_text(json.dumps(study.study_from_dict(SMALL).to_dict()))
    (tmp_path / "empty" / study.TABLE).write_text(",".join(study.study_from_dict(SMALL).columns) + "\n")
    code = cli.main(["study", "--report", str(tmp_path / "empty")])
    assert code == 2 and "has no rows yet: run the study first" in capsys.readouterr().err


def test_resume_refuses_a_table_of_other_columns(tmp_path):
    s = study.study_from_dict(SMALL)
    out = tmp_path / "o"
    out.mkdir()
    (out / study.TABLE).write_text("colony,seed,fitness\n")
    with pytest.raises(ValueError, match="not this study's table"):
        study.run_study(s, out, resume=True, progress=None)


@pytest.mark.parametrize(
    ("garble", "message"),
    [
        (lambda text: text + "oops,1,2\n", r"line 8: 3 fields where the header has \d+"),
        (
            lambda text: text.replace(",1.0,", ",9.0,", 1),
            r"line 2: aca.beta='9.0' is not one of the axis's values",
        ),
        (lambda text: text + text.splitlines()[1] + "\n", r"line 8: colony='0' is not a new colony of 0..5"),
    ],
)
def test_a_report_refuses_a_table_with_garbage_rows(uninterrupted, tmp_path, capsys, garble, message):
    folder = tmp_path / "copy"
    shutil.copytree(uninterrupted.parent, folder)
    table = folder / study.TABLE
    table.write_text(garble(table.read_text()))
    assert cli.main(["study", "--report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wfjax: error: ") and re.search(message, err), err
    assert (
        not (folder / "report.md").exists() or (folder / "report.md").stat().st_mtime <= table.stat().st_mtime
    )


def test_a_report_breaks_an_optimiser_axis_down_per_problem(tmp_path, capsys):
    # aca.beta over two courses whose fitness scales differ: its pooled medians mix them, so
    # the report gives each course's median per beta too, computed here from the table.
    spec = {"seeds": [1, 2], "batch": 8, "base": BASE}
    spec["axes"] = {"course.preset": ["l_room", "corridor"], "aca.beta": [1.0, 5.0]}
    out = study.run_study(study.study_from_dict(spec), tmp_path / "s", progress=None).parent
    assert cli.main(["study", "--report", str(out)]) == 0, capsys.readouterr().err
    text = (out / "report.md").read_text()
    assert "course.preset change the problem and its fitness scale" in text
    assert "| value | course.preset=l_room | course.preset=corridor |" in text
    table = rows(out / study.TABLE)
    for beta in ("1.0", "5.0"):
        cells = [
            np.median(
                [
                    float(r["final_fitness"])
                    for r in table
                    if r["aca.beta"] == beta and r["course.preset"] == c
                ]
            )
            for c in ("l_room", "corridor")
        ]
        assert f"| {beta} | {cells[0]:.5g} | {cells[1]:.5g} |" in text


def test_start_processes_names_its_arguments_in_python():
    # the command line's --cores / --coordinator ... go through the same function, spelled as flags
    with pytest.raises(ValueError, match="coordinator, num_processes and process_id go together"):
        study.start_processes(coordinator="localhost:1")
    with pytest.raises(ValueError, match="cores 0 is invalid: must be >= 1"):
        study.start_processes(cores=0)
    with pytest.raises(ValueError, match="process_id 2 num_processes 2 is invalid"):
        study.start_processes(coordinator="localhost:1", num_processes=2, process_id=2)
    assert study.start_processes() is False  # nothing asked: not distributed, nothing changed
