"""Studies: a grid of configurations times seeds, run unattended, resumable, on one or many
processes.

(One module of about 550 lines: the study file's grammar, its expansion into batches, the
table with its resume, and the distributed run are one concept whose parts share the table's
columns; the report on a finished table is ``wfjax.report.study``.)

A study file (TOML) holds a base configuration, axes (dotted field names and their values)
and seeds; every combination of axis values runs for every seed, one colony each::

    seeds = 30                 # or a list of seeds
    batch = 32                 # colonies per compiled call (optional)
    [base]                     # a config file's contents (or: base = "tune.toml")
    generations = 300
    [axes]
    "aca.beta" = [1.0, 2.0, 5.0, 10.0]
    "course.preset" = ["l_room", "corridor"]

Colonies are numbered in the grid's order (axes in the file's order, the last varying
fastest, seeds innermost), grouped by compiled program (``wfjax.plan.Plan.key``: colonies
that differ only in seed and optimiser numbers share one), and cut into batches of ``batch``
colonies of one group, each one ``tune_many`` call (the last of a group padded with copies,
whose results are dropped). A colony's result depends on its own seed and settings only, so the
batching, the process count and the device count never change the table.

The table (``results.csv`` in the output folder) gets one row per colony, appended and flushed
batch by batch in batch order; ``study.json`` beside it holds the study and the versions. With
``resume`` a run keeps the complete batches already in the table (a torn last line or an
unfinished batch is cut off) and runs the rest, giving the same table as an uninterrupted run
(timing columns aside).

Under ``jax.distributed`` (``processes`` > 1) every process expands the same study; batch b of
each round of P goes to process b mod P, which runs it on its own devices; the results come
back to process 0 by one ``process_allgather`` per round (bit-cast, so float64 values travel
exactly), which alone writes the table. Batches are not sharded over processes: a colony's
generations need no traffic at all, and a per-generation all-gather over the network would cost
more than the generation.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import io
import itertools
import json
import math
import os
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wfjax import config as _config
from wfjax import files, xla
from wfjax.checks import fail, integer

TABLE = "results.csv"
STUDY = "study.json"
KEYS = ("seeds", "batch", "base", "axes")
# Per-colony results, after the axis columns and ``seed`` (all numbers; see ``_payload``)
RESULTS = (
    "final_fitness",
    "generations_to_stabilise",
    "kp",
    "ki",
    "kd",
    "crashed",
    "progress_cm",
    "clamp_fraction",
    "heading_rms_deg",
    "perturbation",
)
INTEGERS = ("generations_to_stabilise", "crashed", "batch")  # columns written as integers
TIMING = ("batch", "compile_s", "run_s")  # per batch; they differ between runs
# What a process computes for each colony of its batch, in this order: a float64 row, so that
# the processes of a distributed study can gather their batches exactly (``_gather``).
PAYLOAD = (*RESULTS, "compile_s", "run_s")
MAX_SEEDS = 1_000_000
# Every combination is built and checked as a TuneConfig before anything runs (about 3 ms
# each on a 2-core box): 10,000 take half a minute; a million would sit silent for most of an hour.
MAX_COMBINATIONS = 10_000


class Batch(NamedTuple):
    """Colonies run in one ``tune_many`` call: their indices, and the call's size (padded)."""

    members: list
    size: int


@dataclasses.dataclass(frozen=True)
class Study:
    """An expanded, validated study.

    Attributes:
        base: the TuneConfig every colony starts from.
        axes: ((dotted field name, (value, ...)), ...) in the file's order.
        seeds: the seeds every combination runs.
        batch: colonies per compiled call (at most).
        combinations: (C,) TuneConfigs, one per combination of axis values, seed 0.
        grid: (C,) the axis values of each combination.
    """

    base: object
    axes: tuple
    seeds: tuple
    batch: int
    combinations: tuple
    grid: tuple

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.axes]

    @property
    def columns(self) -> list[str]:
        """The table's columns: ``colony``, the axes (dotted names), ``seed``, results, timing."""
        return ["colony", *self.names, "seed", *RESULTS, *TIMING]

    def __len__(self) -> int:
        return len(self.combinations) * len(self.seeds)

    def values(self, colony: int) -> tuple:
        """The axis values of a colony."""
        return self.grid[colony // len(self.seeds)]

    def config(self, colony: int):
        """The TuneConfig of a colony (its combination with its seed)."""
        combo, s = divmod(colony, len(self.seeds))
        return dataclasses.replace(self.combinations[combo], seed=self.seeds[s])

    def batches(self) -> list[Batch]:
        """The batches: colonies grouped by compiled program (in order of first appearance),
        cut into runs of at most ``batch``; every batch of a group is run at the group's size
        (the last one padded), so a group compiles once."""
        from wfjax.plan import plan

        groups: dict = {}
        for combo, cfg in enumerate(self.combinations):
            first = combo * len(self.seeds)
            groups.setdefault(plan(cfg).key, []).extend(range(first, first + len(self.seeds)))
        out = []
        for members in groups.values():
            size = min(self.batch, len(members))
            out += [Batch(members[i : i + size], size) for i in range(0, len(members), size)]
        return out

    def to_dict(self) -> dict:
        """Plain form, stored beside the table (and compared on ``resume``)."""
        return {
            "format": "wfjax.Study/1",
            "base": self.base.to_dict(),
            "axes": {name: list(values) for name, values in self.axes},
            "seeds": list(self.seeds),
            "batch": self.batch,
        }


def _field(name: str):
    """Check a dotted field name (``section.field`` or a top-level field); did-you-mean."""
    if not isinstance(name, str) or not name:
        fail("axes", name, "dotted field names such as 'aca.beta'")
    top = {f.name: f for f in dataclasses.fields(_config.TuneConfig)}
    section, _, field = name.partition(".")
    if not field:
        if name in _config.SECTIONS or name not in top:
            known = [n for n in top if n not in _config.SECTIONS and n != "seed"]
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"axes: unknown field '{name}'{hint} (top-level fields: {', '.join(known)})")
        if name == "seed":
            raise ValueError("axes: 'seed' is not an axis: the study's seeds run for every combination")
        return
    if section not in _config.SECTIONS:
        close = difflib.get_close_matches(section, list(_config.SECTIONS), n=1)
        hint = f"; did you mean '{close[0]}.{field}'?" if close else ""
        raise ValueError(f"axes: unknown section in '{name}'{hint}")
    fields = [f.name for f in dataclasses.fields(_config.SECTIONS[section])]
    if field not in fields:
        close = difflib.get_close_matches(field, fields, n=1)
        hint = f"; did you mean '{section}.{close[0]}'?" if close else ""
        raise ValueError(f"axes: unknown field '{name}'{hint} (known: {', '.join(fields)})")


def _with(data: dict, name: str, value) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    section, _, field = name.partition(".")
    if field:
        out.setdefault(section, {})[field] = value
    else:
        out[name] = value
    return out


def study_from_dict(data: dict, folder: str | Path = ".") -> Study:
    """A Study from a study file's contents (``folder``: where relative paths in it point),
    validated whole: every combination is built as a TuneConfig before anything runs."""
    if not isinstance(data, dict):
        fail("study", data, "a table")
    for key in data:
        if key not in KEYS:
            close = difflib.get_close_matches(key, KEYS, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ValueError(f"unknown study key '{key}'{hint} (known: {', '.join(KEYS)})")
    seeds = data.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        integer("seeds", seeds, 1, MAX_SEEDS)
        seeds = tuple(range(seeds))
    elif isinstance(seeds, list) and seeds:
        for k, s in enumerate(seeds):
            integer(f"seeds[{k}]", s, 0, 2**32 - 1)
        if len(set(seeds)) != len(seeds):
            fail("seeds", seeds, "distinct seeds")
        seeds = tuple(seeds)
    else:
        fail("seeds", seeds, "a number of seeds (>= 1) or a non-empty list of seeds")
    batch = integer("batch", data.get("batch", 32), 1, 100_000)
    folder = Path(folder)
    base = data.get("base", {})
    if isinstance(base, str):
        base_cfg = _config.load_config(folder / base)
        base = base_cfg.to_dict()
    elif isinstance(base, dict):
        base_cfg = _config.TuneConfig.from_dict(_config.resolve_paths(base, folder))
    else:
        fail("base", base, "a table of config fields or the path of a config file")
    axes = data.get("axes", {})
    if not isinstance(axes, dict):
        fail("axes", axes, "a table of dotted field names and lists of values")
    parsed = []
    for name, values in axes.items():
        _field(name)
        if not isinstance(values, list) or not values:
            fail(f"axes.{name!r}", values, "a non-empty list of values")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            fail(f"axes.{name!r}", values, "distinct values")
        parsed.append((name, tuple(values)))
    sizes = [len(values) for _, values in parsed]
    count = math.prod(sizes)
    if count > MAX_COMBINATIONS:
        shape = " x ".join(str(n) for n in sizes)
        raise ValueError(
            f"axes give {count:,} combinations ({shape}): at most {MAX_COMBINATIONS:,} in one study "
            "(each is built and checked before anything runs); split the study or drop an axis"
        )
    combinations, grid = [], []
    for combo in itertools.product(*(values for _, values in parsed)):
        grid.append(combo)
        cfg_data = dict(base)
        for (name, _), value in zip(parsed, combo, strict=True):
            cfg_data = _with(cfg_data, name, value)
        try:
            # files named in the study (a course.map, in the base or on an axis) are found beside it
            cfg_data = _config.resolve_paths({**cfg_data, "seed": 0}, folder)
            combinations.append(_config.TuneConfig.from_dict(cfg_data))
        except ValueError as err:
            where = ", ".join(f"{n}={v!r}" for (n, _), v in zip(parsed, combo, strict=True))
            raise ValueError(f"axes: the combination {where or '(base)'} is invalid: {err}") from None
    return Study(base_cfg, tuple(parsed), seeds, batch, tuple(combinations), tuple(grid))


def load_study(path) -> Study:
    """Read and validate a study file (TOML)."""
    text = files.read_text(path, "study file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: TOML syntax error: {err}") from None
    return study_from_dict(data, Path(path).resolve().parent)


# ----------------------------------------------------------------------------- the table
def cell_text(value) -> str:
    """A value as the table writes it (floats in full, lists as JSON)."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    return str(value)


def _rows(study: Study, colonies, payload: np.ndarray, batch: int) -> str:
    """CSV text of the rows of batch ``batch`` (``payload``: (n, len(PAYLOAD)))."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    for colony, numbers in zip(colonies, payload, strict=True):
        row = {**dict(zip(PAYLOAD, numbers, strict=True)), "batch": batch}
        cells = [int(row[k]) if k in INTEGERS else float(row[k]) for k in (*RESULTS, *TIMING)]
        seed = study.seeds[colony % len(study.seeds)]
        writer.writerow([colony, *map(cell_text, study.values(colony)), seed, *map(cell_text, cells)])
    return buffer.getvalue()


def read_table(folder, strict: bool = False) -> dict:
    """The table of a study folder as {column: list of str values} (complete rows only).

    ``strict``: a row with another number of fields than the header (other than a torn last
    line, written when a run stopped) is a ValueError naming its line, not a row left out."""
    header, rows = _read_rows(Path(folder) / TABLE, strict)
    return {name: [row[k] for row in rows] for k, name in enumerate(header)}


def _read_rows(path: Path, strict: bool = False) -> tuple[list[str], list[list[str]]]:
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a torn last line: written when the run stopped
    lines = list(csv.reader(io.StringIO(text)))
    if not lines:
        return [], []
    header, rows = lines[0], lines[1:]
    if strict:
        for number, row in enumerate(rows, start=2):
            if len(row) != len(header):
                raise ValueError(
                    f"{path} line {number}: {len(row)} fields where the header has {len(header)}: "
                    "not a row of this study's table"
                )
    return header, [row for row in rows if len(row) == len(header)]


def _done_batches(study: Study, batches, path: Path) -> int:
    """How many leading batches the table holds whole; the table is cut back to them."""
    if not path.exists():
        return 0
    header, rows = _read_rows(path)
    if header != study.columns:
        raise ValueError(f"{path} has columns {header}: not this study's table ({study.columns})")
    done, count = 0, 0
    for members, _ in batches:
        if count + len(members) > len(rows):
            break
        if [int(r[0]) for r in rows[count : count + len(members)]] != members:
            break
        count += len(members)
        done += 1
    keep = _csv_text([header, *rows[:count]])
    if keep != path.read_text():
        files.write_text(path, keep)
    return done


def _csv_text(rows) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def _append(path: Path, text: str) -> None:
    with open(path, "a") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


# ----------------------------------------------------------------------------- running
def _payload(results, width: int) -> np.ndarray:
    """(width, len(PAYLOAD)) float64 numbers of a batch's results (rows past them: NaN)."""
    from wfjax.report.metrics import first_within

    out = np.full((width, len(PAYLOAD)), np.nan)
    for k, r in enumerate(results):
        d = r.diagnostics
        row = {
            "final_fitness": r.fitness,
            "generations_to_stabilise": first_within(r.history.best_fitness),
            **dict(zip(("kp", "ki", "kd"), r.gains, strict=True)),
            "crashed": float(bool(r.summary["crashed"])),
            "progress_cm": r.summary["progress"],
            **{name: d.get(name, np.nan) for name in ("clamp_fraction", "heading_rms_deg", "perturbation")},
            "compile_s": r.timing.compile_s,
            "run_s": r.timing.run_s,
        }
        out[k] = [row[name] for name in PAYLOAD]
    return out


def _run_batch(study: Study, batch: Batch) -> np.ndarray:
    import wfjax

    configs = [study.config(c) for c in batch.members]
    configs += [configs[-1]] * (batch.size - len(configs))  # padding: results dropped
    return _payload(wfjax.tune_many(configs)[: len(batch.members)], study.batch)


def _gather(payload: np.ndarray, processes: int) -> np.ndarray:
    """(P, ...) the payloads of every process, exactly (float64 bit-cast to int32 pairs)."""
    if processes == 1:
        return payload[None]
    from jax.experimental import multihost_utils

    bits = np.ascontiguousarray(payload).view(np.int32)
    gathered = np.asarray(multihost_utils.process_allgather(bits))
    return gathered.view(np.float64).reshape(processes, *payload.shape)


def _broadcast(value: int, processes: int) -> int:
    if processes == 1:
        return value
    from jax.experimental import multihost_utils

    return int(multihost_utils.broadcast_one_to_all(np.int32(value)))


def start_processes(
    cores: int | None = None,
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    spelled: Callable[[str], str] = str,
) -> bool:
    """Before JAX starts: expose ``cores`` CPU cores as devices, and with all three of
    ``coordinator`` (process 0's HOST:PORT), ``num_processes`` and ``process_id`` join a
    ``jax.distributed`` study (CPU collectives over gloo): every process then calls
    ``run_study`` with the same study, process 0 writes, and ``jax.distributed.shutdown()``
    ends it. ``spelled``: how a message names an argument (the command line's flags).

    Returns:
        Whether the study is distributed.

    Raises:
        ValueError: a count below 1, a process id outside [0, num_processes), or only some
            of the three distributed arguments.
    """
    from wfjax import devices

    if cores is not None:
        if cores < 1:
            raise ValueError(f"{spelled('cores')} {cores} is invalid: must be >= 1")
        devices.request_cpu_cores(cores)
    names = ("coordinator", "num_processes", "process_id")
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if not any(given):
        return False
    if not all(given):
        raise ValueError(f"{', '.join(map(spelled, names[:2]))} and {spelled(names[2])} go together")
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(
            f"{spelled('process_id')} {process_id} {spelled('num_processes')} {num_processes} is invalid: "
            "must be 0 <= process id < number of processes"
        )
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)
    return True


@xla.entry
def run_study(
    study: Study,
    out,
    resume: bool = False,
    force: bool = False,
    progress: Callable[[str], None] | None = print,
    stop_after: int | None = None,
    check: Callable[[], None] | None = None,
) -> Path:
    """Run a study into folder ``out``; returns the table's path.

    Args:
        study: a Study (``load_study``).
        out: the output folder: ``results.csv`` and ``study.json``.
        resume: keep the complete batches already in the table and run the rest (the stored
            study must be this one).
        force: start over, replacing a table already there.
        progress: called with one line per round of batches (process 0 only); None: silent.
        stop_after: run at most this many more batches, then return (as if interrupted).
        check: called between batches (the command line's deferred Ctrl-C).

    Under ``jax.distributed`` every process calls this with the same study; process 0 writes.
    """
    import contextlib

    import jax

    processes, me = jax.process_count(), jax.process_index()
    out = Path(out)
    batches = study.batches()
    table = out / TABLE
    done = 0
    with contextlib.ExitStack() as stack:
        if me == 0:
            try:
                stack.enter_context(files.OutputFolder(out, force=True, names=[]))  # made, writable, locked
                done = _prepare(study, batches, out, resume, force)
            except BaseException:
                _broadcast(-1, processes)  # the other processes stop too, instead of waiting
                raise
        done = _broadcast(done, processes)
        if done < 0:
            raise ValueError("process 0 could not start the study (its error says why)")
        todo = list(range(done, len(batches)))[:stop_after]
        start, finished = time.perf_counter(), 0
        total = sum(len(batches[b].members) for b in todo)
        for first in range(0, len(todo), processes):
            group = todo[first : first + processes]
            mine = group[me] if me < len(group) else None
            payload = np.full((study.batch, len(PAYLOAD)), np.nan)
            if mine is not None:
                payload = _run_batch(study, batches[mine])
            gathered = _gather(payload, processes)
            if me == 0:
                _append(
                    table,
                    "".join(
                        _rows(study, batches[b].members, gathered[p, : len(batches[b].members)], b)
                        for p, b in enumerate(group)
                    ),
                )
            finished += sum(len(batches[b].members) for b in group)
            if progress and me == 0:
                rate = finished / max(time.perf_counter() - start, 1e-9)
                so_far = sum(len(b.members) for b in batches[: group[-1] + 1])
                progress(
                    f"[study] batch {group[-1] + 1}/{len(batches)}: {so_far}/{len(study)} colonies, "
                    f"{rate:.2f} colonies/s, {(total - finished) / rate:.0f} s left"
                )
            if check is not None:
                check()
    return table


def _prepare(study: Study, batches, out: Path, resume: bool, force: bool) -> int:
    """Process 0, before the run: check what the folder holds, write ``study.json``, start or
    cut back the table; returns the number of batches already done."""
    from wfjax.results import versions

    table, stored = out / TABLE, out / STUDY
    if table.exists() and not (force or resume):
        raise files.OutputError(
            f"{out} already holds a study ({TABLE}); use --resume or --force "
            "(run_study: resume=True or force=True)",
            2,
        )
    if resume and not force and stored.exists():
        previous = json.loads(stored.read_text())
        previous.pop("versions", None)
        if previous != json.loads(json.dumps(study.to_dict())):
            raise ValueError(
                f"{stored} holds another study than this one; use another --out, or --force (run_study: "
                "another out, or force=True)"
            )
    if force or not resume:
        table.unlink(missing_ok=True)
    files.write_text(stored, json.dumps({**study.to_dict(), "versions": versions()}, indent=1))
    done = _done_batches(study, batches, table)
    if not table.exists():
        files.write_text(table, _csv_text([study.columns]))
    return done
