"""The report of a study (``wfjax study --report DIR``): per axis, the median and quartiles of
the final fitness and of the generations to stabilise, box plots per axis value, and a heat map
of the median final fitness over the first two axes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wfjax import files, study

QUANTILES = (25, 50, 75)
# Axes in these sections change the problem (the course, the robot, the objective...): its
# fitness scale changes with them (the corridor's fitness is a third of the L room's), so an
# optimiser axis's medians are also given per combination of them.
PROBLEM_SECTIONS = ("course", "robot", "sensor", "controller", "simulation", "robust", "requirements")


def problem_axes(stored: dict) -> list[str]:
    """The study's axes that change the problem rather than the optimiser."""
    return [name for name in stored["axes"] if name.split(".")[0] in PROBLEM_SECTIONS]


def per_problem(table: dict, stored: dict, name: str) -> tuple[list[str], dict]:
    """(problem labels, {value of axis ``name``: [median final fitness per problem, or None]}):
    axis ``name``'s medians within each combination of the problem axes."""
    import itertools

    problems = problem_axes(stored)
    fitness = _values(table["final_fitness"], "final_fitness")
    combos = list(itertools.product(*(_levels(stored, p) for p in problems)))
    labels = [", ".join(f"{p}={v}" for p, v in zip(problems, combo, strict=True)) for combo in combos]
    column = np.asarray(table[name])
    out = {}
    for level in _levels(stored, name):
        medians = []
        for combo in combos:
            pick = column == level
            for p, v in zip(problems, combo, strict=True):
                pick &= np.asarray(table[p]) == v
            medians.append(float(np.median(fitness[pick])) if pick.any() else None)
        out[level] = medians
    return labels, out


def _values(column, name: str = "", path: Path | None = None) -> np.ndarray:
    """A numeric column; a cell that is not a number is a ValueError naming its line."""
    out = np.empty(len(column))
    for k, v in enumerate(column):
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"{path} line {k + 2}: {name}={v!r} is not a number") from None
    return out


def _check_rows(table: dict, stored: dict, path: Path) -> None:
    """The columns a report reads are there, colonies are distinct whole numbers below the
    study's count, and each axis cell is one of the axis's values: else a ValueError naming
    the line (a report must not summarise a table it cannot trust)."""
    needed = ["colony", *stored["axes"], "final_fitness", "generations_to_stabilise"]
    missing = [c for c in needed if c not in table]
    if missing:
        raise ValueError(f"{path}: no column {', '.join(missing)}: not this study's table")
    total = int(np.prod([len(v) for v in stored["axes"].values()])) * len(stored["seeds"])
    seen = set()
    for k, colony in enumerate(table["colony"]):
        if not colony.isdigit() or int(colony) >= total or colony in seen:
            raise ValueError(f"{path} line {k + 2}: colony={colony!r} is not a new colony of 0..{total - 1}")
        seen.add(colony)
    for name in stored["axes"]:
        levels = set(_levels(stored, name))
        for k, cell in enumerate(table[name]):
            if cell not in levels:
                raise ValueError(f"{path} line {k + 2}: {name}={cell!r} is not one of the axis's values")


def _levels(stored: dict, name: str) -> list[str]:
    """An axis's values as they appear in the table (strings), in the study's order."""
    return [study.cell_text(v) for v in stored["axes"][name]]


def axis_summary(table: dict, stored: dict) -> dict:
    """{axis: {value: {"n", "final_fitness": (q25, q50, q75), "generations_to_stabilise": ...}}}
    over every colony with that value (all seeds and all other axes' values)."""
    fitness = _values(table["final_fitness"], "final_fitness")
    generations = _values(table["generations_to_stabilise"], "generations_to_stabilise")
    out = {}
    for name in stored["axes"]:
        column = np.asarray(table[name])
        out[name] = {}
        for level in _levels(stored, name):
            pick = column == level
            out[name][level] = {
                "n": int(pick.sum()),
                "final_fitness": tuple(np.percentile(fitness[pick], QUANTILES)) if pick.any() else None,
                "generations_to_stabilise": tuple(np.percentile(generations[pick], QUANTILES))
                if pick.any()
                else None,
            }
    return out


def write_report(folder) -> Path:
    """Write ``report.md`` and its figures into a study folder; returns the report's path.

    Raises:
        FileNotFoundError: the folder holds no study (``results.csv``, ``study.json``).
        ValueError: the table has no rows yet.
    """
    import matplotlib.pyplot as plt

    from wfjax import plotting

    folder = Path(folder)
    stored = json.loads(files.read_text(folder / study.STUDY, "study file (study.json)"))
    files.read_text(folder / study.TABLE, "study table")  # a clear error when it is missing
    table = study.read_table(folder, strict=True)
    _check_rows(table, stored, folder / study.TABLE)
    for name in ("final_fitness", "generations_to_stabilise"):
        _values(table[name], name, folder / study.TABLE)
    rows = len(table.get("colony", []))
    if not rows:
        raise ValueError(f"{folder / study.TABLE} has no rows yet: run the study first")
    total = int(np.prod([len(v) for v in stored["axes"].values()])) * len(stored["seeds"])
    summary = axis_summary(table, stored)
    fitness, generations = _values(table["final_fitness"]), _values(table["generations_to_stabilise"])
    lines = [
        "# Study report",
        "",
        f"{rows} of {total} colonies done ({len(stored['seeds'])} seeds per combination; "
        f"{stored['base'].get('optimizer', 'aca')}, {stored['base'].get('generations')} generations).",
        f"All colonies: final fitness median {np.median(fitness):.5g} "
        f"(quartiles {np.percentile(fitness, 25):.5g}-{np.percentile(fitness, 75):.5g}), "
        f"generations to stabilise (within 1% of the final best) median {np.median(generations):.0f}.",
        "",
    ]
    problems = problem_axes(stored)
    if problems:
        lines += [
            f"Each axis's table pools the other axes. {', '.join(problems)} change the problem and its "
            "fitness scale, so every other axis is also broken down per problem below its table.",
            "",
        ]
    figures = []
    for name, levels in summary.items():
        lines += [
            f"## {name}",
            "",
            "| value | colonies | final fitness median | quartiles | generations to stabilise "
            "median | quartiles |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for level, s in levels.items():
            if s["final_fitness"] is None:
                lines.append(f"| {level} | 0 | | | | |")
                continue
            f25, f50, f75 = s["final_fitness"]
            g25, g50, g75 = s["generations_to_stabilise"]
            lines.append(
                f"| {level} | {s['n']} | {f50:.5g} | {f25:.5g}-{f75:.5g} | {g50:.0f} | {g25:.0f}-{g75:.0f} |"
            )
        if problems and name not in problems:
            labels, medians = per_problem(table, stored, name)
            lines += [
                "",
                f"Median final fitness per problem ({', '.join(problems)}):",
                "",
                "| value | " + " | ".join(labels) + " |",
                "|---|" + "---:|" * len(labels),
            ]
            for level, row in medians.items():
                cells = " | ".join("" if m is None else f"{m:.5g}" for m in row)
                lines.append(f"| {level} | {cells} |")
        column = np.asarray(table[name])
        fig, (ax_f, ax_g) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
        present = [lv for lv in levels if levels[lv]["n"]]
        plotting.plot_boxes(
            {lv: fitness[column == lv] for lv in present},
            ax_f,
            "Final fitness",
            name,
            "final fitness",
            log=True,
        )
        plotting.plot_boxes(
            {lv: generations[column == lv] for lv in present},
            ax_g,
            "Generations to stabilise",
            name,
            "generation within 1% of final best",
        )
        figure = f"axis-{name.replace('.', '_')}.png"
        plotting.save(fig, folder / figure)
        figures.append(figure)
        lines += ["", f"![{name}]({figure})", ""]
    names = list(stored["axes"])
    if len(names) >= 2:
        a, b = names[:2]
        rows_l, cols_l = _levels(stored, a), _levels(stored, b)
        col_a, col_b = np.asarray(table[a]), np.asarray(table[b])
        matrix = np.full((len(rows_l), len(cols_l)), np.nan)
        for i, ra in enumerate(rows_l):
            for j, cb in enumerate(cols_l):
                pick = (col_a == ra) & (col_b == cb)
                if pick.any():
                    matrix[i, j] = np.median(fitness[pick])
        ax = plotting.plot_heatmap(matrix, rows_l, cols_l, title="Median final fitness", xlabel=b, ylabel=a)
        plotting.save(ax, folder / "heatmap.png")
        figures.append("heatmap.png")
        lines += [f"## {a} x {b}", "", "Median final fitness over the seeds (and any other axes).", ""]
        lines += ["![heat map](heatmap.png)", ""]
    report = folder / "report.md"
    files.write_text(report, "\n".join(lines))
    return report
