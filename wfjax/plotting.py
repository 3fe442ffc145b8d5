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


def course_map(cfg):
    """The OccupancyMap of a config's course (``course.map``), or None."""
    if cfg is None or cfg.course.map is None:
        return None
    from wfjax.sim import occupancy

    return occupancy.map_course(cfg.course.map, cfg.course.start, cfg.course.map_tolerance)[0]


def plot_map(occupancy, ax=None):
    """Draw an OccupancyMap's cells in its metric frame (cm): occupied black, unknown grey,
    free white."""
    from matplotlib.transforms import Affine2D

    ax = _axes(ax)
    shade = np.where(occupancy.occupied, 0.0, np.where(occupancy.free, 1.0, 0.75))
    h, w = occupancy.shape
    x0, y0, yaw = occupancy.origin
    ax.imshow(
        shade,
        cmap="gray",
        vmin=0.0,
        vmax=1.0,
        origin="upper",
        interpolation="nearest",
        extent=(0.0, w * occupancy.resolution, 0.0, h * occupancy.resolution),
        transform=Affine2D().rotate(yaw).translate(x0, y0) + ax.transData,
        alpha=0.6,
        zorder=0,
    )
    # an image drawn through its own transform does not count for autoscaling: add its corners
    edges_r, edges_c = np.array([-0.5, -0.5, h - 0.5, h - 0.5]), np.array([-0.5, w - 0.5, -0.5, w - 0.5])
    corners = occupancy.to_metric(edges_r, edges_c)  # the image's four corners, cm
    ax.update_datalim(corners)
    ax.autoscale_view()
    return ax


def plot_course(walls, ax=None, start=None, occupancy=None):
    """Draw the walls (num_walls, 2, 2) cm and, if given, the start pose (3,) and the
    occupancy map they were made from (under them)."""
    ax = _axes(ax)
    if occupancy is not None:
        plot_map(occupancy, ax)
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


def plot_path(trajectories, labels: Sequence[str] | None = None, ax=None, title=None, occupancy=None):
    """Path of one or more ``Trajectory`` along the walls (the paper's Fig. 9/10), over the
    ``occupancy`` map if given (``course_map(cfg)``)."""
    trajectories = _as_list(trajectories)
    labels = labels or [None] * len(trajectories)
    ax = plot_course(
        trajectories[0].walls,
        ax,
        start=(trajectories[0].x[0], trajectories[0].y[0], trajectories[0].theta[0]),
        occupancy=occupancy,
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


def plot_validation(trajectory, run, cfg=None):
    """wfjax's ``Trajectory`` (cm) beside a MuJoCo run (``wfjax.validate.Run``, m) from the same
    start: the two paths over the course (left) and the distance between them per tick (right)."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    plot_path(trajectory, ["wfjax"], ax=left, occupancy=None if cfg is None else course_map(cfg))
    left.plot(_thin(run.x * 100), _thin(run.y * 100), "--", linewidth=1.2, label="MuJoCo")
    if run.crashed:
        left.plot([run.x[-1] * 100], [run.y[-1] * 100], "kx", markersize=12, mew=3, label="MuJoCo collision")
    left.legend(loc="best", fontsize=8)
    left.set_title("Path: wfjax and MuJoCo")
    n = min(len(run.x), len(trajectory.x))
    gap = np.hypot(run.x[:n] * 100 - trajectory.x[:n], run.y[:n] * 100 - trajectory.y[:n])
    right.plot(_thin(np.asarray(run.t[:n])), _thin(gap), linewidth=1.0)
    right.set_xlabel("time (s)")
    right.set_ylabel("distance between the paths (cm)")
    right.set_title("Path difference")
    right.grid(alpha=0.3)
    fig.tight_layout()
    return fig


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


def animation_frames(steps: int, dt: float, fps: float, max_frames: int) -> np.ndarray:
    """Step indices of an animation's frames: one every 1/``fps`` s of simulated time (real
    time), or ``max_frames`` evenly spaced over the run when that would be more (played
    faster); the first and last step always included."""
    count = min(max_frames, max(2, int(steps * dt * fps) + 1), steps)
    return np.unique(np.linspace(0, steps - 1, max(1, count)).round().astype(int))


def animate(trajectory, path, cfg=None, fps: float = 10.0, max_frames: int = 200, dpi: int = 72):
    """Write a GIF of one ``Trajectory``: the robot (body, heading, the ray fan with its hits)
    driving the course, its path so far, and the error trace beside it.

    The figure's still parts (axes, walls, map, the faint whole error trace) are drawn once;
    each frame redraws only the moving artists onto that background (Agg blitting) and Pillow
    writes the GIF: matplotlib's animation writers re-render the whole figure, about three
    times per frame, which made a 200-frame GIF take 30-45 s instead of a few.

    Args:
        trajectory: a Trajectory (``wfjax.simulate``).
        path: the GIF file; written whole (temporary file, then rename).
        cfg: the TuneConfig it was simulated with (ray angles, body radius, sensor range, the
            map drawn under the course); default ``TuneConfig()``.
        fps: frames per second of the GIF; one frame per 1/fps s of simulated time, unless
            that is more than ``max_frames`` (then the run plays faster).
        dpi: the GIF is 10 x 4.5 inches at this resolution.

    Returns:
        The step index of each frame, (F,).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle
    from PIL import Image

    from wfjax.config import TuneConfig

    cfg = cfg or TuneConfig()
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and 0 < fps <= 100):
        raise ValueError(f"fps={fps!r} is invalid: must be a number in (0, 100]")
    if isinstance(max_frames, bool) or not (isinstance(max_frames, int) and max_frames >= 2):
        raise ValueError(f"max_frames={max_frames!r} is invalid: must be an integer >= 2")
    tr = trajectory
    frames = animation_frames(len(tr.x), cfg.simulation.dt, fps, max_frames)
    angles = np.asarray(cfg.sensor.angles)
    max_range, radius = cfg.sensor.max_range, cfg.robot.body_radius
    fig = Figure(figsize=(10, 4.5), dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax, ax_err = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.2, 1]})
    plot_course(tr.walls, ax, occupancy=course_map(cfg))
    ax.plot(tr.x, tr.y, alpha=0)  # the limits cover the whole run
    t = tr.t
    ax_err.plot(t, tr.error, color="lightgrey", linewidth=1.0)
    ax_err.axhline(0.0, color="grey", linewidth=0.8)
    ax_err.set(xlabel="time (s)", ylabel="error (cm)", title="Wall-distance error")
    ax.set_title("t = 0.00 s - collision")  # the longest title, so the layout leaves room
    canvas.draw()
    fig.set_layout_engine("none")
    ax.set_title("")

    def moving(artist):
        artist.set_animated(True)
        return artist

    trail = moving(ax.plot([], [], color="tab:blue", linewidth=1.2)[0])
    body = moving(ax.add_patch(Circle((tr.x[0], tr.y[0]), radius, fill=False, color="tab:red", lw=1.5)))
    heading = moving(ax.plot([], [], color="tab:red", linewidth=2)[0])
    rays = [moving(ax.plot([], [], linewidth=0.8)[0]) for _ in angles]
    hits = moving(ax.plot([], [], ".", color="tab:orange", markersize=5)[0])
    err_line = moving(ax_err.plot([], [], color="tab:blue", linewidth=1.2)[0])
    now = moving(ax_err.axvline(t[0], color="tab:red", linewidth=1))
    clock = moving(ax.text(0.5, 1.01, "", transform=ax.transAxes, ha="center", va="bottom"))
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    images = []
    for k in frames:
        x, y, th = tr.x[k], tr.y[k], tr.theta[k]
        keep = decimated(k + 1)
        trail.set_data(tr.x[: k + 1][keep], tr.y[: k + 1][keep])
        body.center = (x, y)
        heading.set_data([x, x + 1.5 * radius * np.cos(th)], [y, y + 1.5 * radius * np.sin(th)])
        ends = []
        for line, a, rng in zip(rays, angles, tr.ranges[k], strict=True):
            seen = rng < max_range
            ex, ey = x + rng * np.cos(th + a), y + rng * np.sin(th + a)
            line.set_data([x, ex], [y, ey])
            line.set_color("tab:orange" if seen else "lightgrey")
            if seen:
                ends.append((ex, ey))
        hits.set_data(*(np.asarray(ends).T if ends else ([], [])))
        err_line.set_data(t[: k + 1][keep], tr.error[: k + 1][keep])
        now.set_xdata([t[k], t[k]])
        clock.set_text(f"t = {t[k]:.2f} s" + (" - collision" if tr.crashed[k] else ""))
        canvas.restore_region(background)
        for artist in (trail, *rays, hits, body, heading, clock):
            ax.draw_artist(artist)
        ax_err.draw_artist(err_line)
        ax_err.draw_artist(now)
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy()))
    with atomic_path(path) as tmp:
        images[0].save(
            tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
        )
    return frames


def plot_boxes(groups: dict, ax=None, title=None, xlabel=None, ylabel=None, log=False):
    """Box plot (median, quartiles, 1.5 IQR whiskers, outliers) of each group's values.

    Args:
        groups: label -> (n,) values, drawn left to right in the dict's order.
    """
    ax = _axes(ax, (max(4.0, 1.0 + 0.8 * len(groups)), 4))
    ax.boxplot(
        [np.asarray(v, dtype=np.float64) for v in groups.values()], tick_labels=[str(k) for k in groups]
    )
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel or "")
    ax.set_ylabel(ylabel or "")
    ax.set_title(title or "")
    return ax


def plot_heatmap(matrix, row_labels, col_labels, ax=None, title=None, xlabel=None, ylabel=None, fmt=".3g"):
    """A (rows, cols) matrix as colours with its values written in the cells (lower: darker)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    ax = _axes(ax, (1.5 + 1.1 * matrix.shape[1], 1.2 + 0.7 * matrix.shape[0]))
    image = ax.imshow(matrix, cmap="viridis", aspect="auto")
    ax.figure.colorbar(image, ax=ax)
    ax.set_xticks(range(len(col_labels)), [str(c) for c in col_labels])
    ax.set_yticks(range(len(row_labels)), [str(r) for r in row_labels])
    middle = np.nanmean(matrix) if np.isfinite(matrix).any() else 0.0
    for (i, j), value in np.ndenumerate(matrix):
        ax.text(
            j, i, format(value, fmt), ha="center", va="center", color="white" if value < middle else "black"
        )
    ax.set_xlabel(xlabel or "")
    ax.set_ylabel(ylabel or "")
    ax.set_title(title or "")
    return ax
