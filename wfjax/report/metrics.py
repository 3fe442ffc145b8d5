"""Metrics of a run for the reproduction: when the best stabilises, how corners are taken."""

from __future__ import annotations

import numpy as np


def first_within(best_so_far, tolerance=0.01) -> int:
    """1-based generation at which best-so-far first comes within ``tolerance`` (relative)
    of its final value."""
    best = np.asarray(best_so_far, dtype=np.float64)
    close = np.abs(best - best[-1]) <= tolerance * abs(best[-1])
    return int(np.argmax(close)) + 1


def corner_metrics(traj, cfg, radius: float | None = None) -> dict:
    """How a run (a ``wfjax.Trajectory`` of ``cfg``) handles the corners of the followed wall.

    A corner visit is a stretch of steps with the robot centre within ``radius`` cm
    (default: twice the setpoint) of a vertex of the followed wall.

    Returns:
        corner_peak_error: median over visits of the peak |error| in the visit, cm.
        settling_distance: median over visits of the distance driven after leaving the
            corner until |error| stays below 1 cm for 1 s (capped at the next visit), cm.
        omega_variation: sum over the run of |omega(t+1) - omega(t)|, rad/s.
    """
    geo = cfg.geometry
    radius = 2.0 * cfg.controller.setpoint if radius is None else radius
    followed = geo.walls[geo.followed]
    vertices = followed[:, 1] if geo.closed else followed[:-1, 1]
    position = np.stack([traj.x, traj.y], axis=1)
    near = (np.linalg.norm(position[:, None, :] - vertices[None], axis=-1) < radius).any(axis=1)
    near &= ~traj.crashed
    step_length = np.hypot(np.diff(traj.x, prepend=traj.x[0]), np.diff(traj.y, prepend=traj.y[0]))
    starts = np.flatnonzero(near & ~np.concatenate([[False], near[:-1]]))
    ends = np.flatnonzero(near & ~np.concatenate([near[1:], [False]]))
    hold = max(1, int(round(1.0 / cfg.simulation.dt)))
    calm = np.abs(traj.error) < 1.0
    peaks, settling = [], []
    for k, (start, end) in enumerate(zip(starts, ends, strict=True)):
        peaks.append(float(np.max(np.abs(traj.error[start : end + 1]))))
        stop = starts[k + 1] if k + 1 < len(starts) else len(traj.error)
        settled = stop
        for t in range(end + 1, stop - hold + 1):
            if calm[t : t + hold].all():
                settled = t
                break
        settling.append(float(step_length[end + 1 : settled + 1].sum()))
    return {
        "corner_peak_error": float(np.median(peaks)) if peaks else float("nan"),
        "settling_distance": float(np.median(settling)) if settling else float("nan"),
        "omega_variation": float(np.sum(np.abs(np.diff(traj.turn_rate)))),
        "corner_visits": len(peaks),
    }
