"""Figures like the paper's: the path along the walls (Fig. 9/10), the error per step
(Fig. 11) and convergence curves (Fig. 7/8).

Imported only by whoever plots (matplotlib is slow to import), never by the simulator.
Every function takes an optional ``ax`` and returns the Axes it drew on.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np

from wfjax.files import atomic_path


def _as_list(items):
    """A single record (a NamedTuple such as Trajectory) or a sequence of them -> list."""
    return [items] if hasattr(items, "_fields") or not isinstance(items, (list, tuple)) else list(items)


def _axes(ax, figsize=(6, 5)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


def plot_course(walls, ax=None, start=None):
    """Draw the walls (num_walls, 2, 2) cm and, if given, the start pose (3,)."""
    ax = _axes(ax)
    for k, wall in enumerate(np.asarray(walls)):
        ax.plot(wall[:, 0], wall[:, 1], color="black", linewidth=2.5, label="wall" if k == 0 else None)
    if start is not None:
        x, y, theta = start
        ax.annotate(
            "",
            xy=(x + 12 * np.cos(theta), y + 12 * np.sin(theta)),
            xytext=(x, y),
            arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 2},
        )
        ax.plot([x], [y], "o", color="tab:green", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    return ax


MAX_POINTS = 20_000  # a drawn line keeps at most this many points (a 1e7-step run stays quick)


def decimated(n: int) -> slice:
    """Every k-th of ``n`` points, k the smallest stride that keeps at most ``MAX_POINTS``
    (the last point kept too: see ``_thin``)."""
    return slice(None, None, max(1, -(-n // MAX_POINTS)))


def _thin(values):
    values = np.asarray(values)
    if len(values) <= MAX_POINTS:
        return values
    return np.concatenate([values[decimated(len(values))], values[-1:]])


def plot_path(trajectories, labels: Sequence[str] | None = None, ax=None, title=None):
    """Path of one or more ``Trajectory`` along the walls (the paper's Fig. 9/10)."""
    trajectories = _as_list(trajectories)
    labels = labels or [None] * len(trajectories)
    ax = plot_course(
        trajectories[0].walls,
        ax,
        start=(trajectories[0].x[0], trajectories[0].y[0], trajectories[0].theta[0]),
    )
    for tr, label in zip(trajectories, labels, strict=True):
        (line,) = ax.plot(_thin(tr.x), _thin(tr.y), linewidth=1.5, label=label)
        if tr.crashed.any():
            k = int(np.argmax(tr.crashed))
            ax.plot(
                [tr.x[k]], [tr.y[k]], "x", color=line.get_color(), markersize=12, mew=3, label="collision"
            )
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "Path along the walls")
    return ax


def plot_error(trajectories, labels: Sequence[str] | None = None, ax=None, title=None):
    """Sensed distance error per step, cm (the paper's Fig. 11)."""
    trajectories = _as_list(trajectories)
    labels = labels or [None] * len(trajectories)
    ax = _axes(ax, (8, 3.5))
    for tr, label in zip(trajectories, labels, strict=True):
        ax.plot(_thin(np.arange(len(tr.error))), _thin(tr.error), linewidth=1.0, label=label)
    ax.axhline(0.0, color="grey", linewidth=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("error (cm)")
    ax.set_title(title or "Wall-distance error per step")
    if any(label for label in labels):
        ax.legend(fontsize=8)
    return ax


def plot_convergence(histories, labels: Sequence[str] | None = None, ax=None, title=None, log=True):
    """Best-so-far (solid) and generation-mean (dotted) fitness per generation (Fig. 7/8).

    Args:
        histories: one or more objects with ``best_fitness`` and ``mean_fitness`` (G,).
    """
    histories = _as_list(histories)
    labels = labels or [None] * len(histories)
    ax = _axes(ax, (7, 4))
    for hist, label in zip(histories, labels, strict=True):
        gen = np.arange(1, len(hist.best_fitness) + 1)
        (line,) = ax.plot(gen, hist.best_fitness, linewidth=2, label=f"{label or ''} best".strip())
        ax.plot(
            gen,
            hist.mean_fitness,
            ":",
            color=line.get_color(),
            linewidth=1,
            label=f"{label or ''} generation mean".strip(),
        )
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("generation")
    ax.set_ylabel("fitness")
    ax.set_title(title or "Convergence")
    ax.legend(fontsize=8)
    return ax


def save(ax_or_fig, path):
    """Save the figure of an Axes (or a Figure) to ``path`` whole (temporary file, then
    rename) and close it."""
    fig = ax_or_fig if hasattr(ax_or_fig, "savefig") else ax_or_fig.figure
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)


def plot_convergence_bands(curves: dict, labels: dict | None = None, ax=None, title=None, log=True):
    """Median (line) and inter-quartile band (shaded) of best-so-far fitness over seeds.

    Args:
        curves: name -> (seeds, generations) best-so-far fitness.
        labels: name -> legend label.
    """
    ax = _axes(ax, (7, 4))
    labels = labels or {}
    for name, values in curves.items():
        values = np.asarray(values, dtype=np.float64)
        gen = np.arange(1, values.shape[1] + 1)
        q25, q50, q75 = np.percentile(values, [25, 50, 75], axis=0)
        (line,) = ax.plot(gen, q50, linewidth=2, label=f"{labels.get(name, name)} median")
        ax.fill_between(
            gen, q25, q75, color=line.get_color(), alpha=0.25, label=f"{labels.get(name, name)} 25-75%"
        )
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("generation")
    ax.set_ylabel("best-so-far fitness")
    ax.set_title(title or f"Convergence over {values.shape[0]} seeds")
    ax.legend(fontsize=8)
    return ax
