"""Is a tuned result a property of the robot? Checks that come with every TuneResult.

- ``at_bound``: gains within 0.1% (of the box width) of a bound of the search space; the
  optimum may lie outside it (widen ``encoding``).
- ``clamp_fraction`` and ``heading_rms_deg`` on the straights (steps whose robot centre is more
  than ``STRAIGHT_CLEARANCE`` cm from every wall end point): how often the controller's command
  sits on its +-output_limit clamp, and the RMS of the heading against the nearest followed
  wall. Saturating while turning a corner is fine; wobbling along a wall is not. They are
  summed inside the scoring call (``Summary.straight_steps``, ``clamp_fraction``,
  ``heading_rms``; ``summary_behaviour``), in the configured precision, so a result needs no
  trajectory; ``behaviour`` computes them from a Trajectory in NumPy (the reference).
- ``perturbation``: the median relative change of the fitness over ``PERTURBATION_DRAWS`` draws
  of the gains moved by up to ``PERTURBATION_SIZE`` (relative, uniform), scored in one call;
  ``perturbation_p90`` the 90th percentile of the absolute change. A fitness that moves by much
  more than the gains did belongs to a fragile (chaotic) run, not to the robot.
- ``phase_margin`` (deg), ``crossover`` (rad/s), ``delay_margin`` (ms), ``gain_margin`` and
  ``lower_gain_margin`` (dB), ``closed_loop_stable``: of the linearised straight-wall loop
  (``wfjax.margins``: wheel lag, zero-order hold, derivative filter, latency). A warning below
  ``PHASE_MARGIN_WARNING`` deg or a delay margin below ``DELAY_PERIODS_WARNING`` control
  periods: such gains are lightly damped, and a little unmodelled latency destabilises them.
"""

from __future__ import annotations

import math

import numpy as np

from wfjax.sim.rollout import (
    CLAMP_TOLERANCE,
    STRAIGHT_CLEARANCE,
)  # STRAIGHT_CLEARANCE: cm from every wall end

PERTURBATION_DRAWS = 32
PERTURBATION_SIZE = 1e-3
BOUND_TOLERANCE = 1e-3  # of the bound width
CLAMP_WARNING = 0.01  # of the straight steps
# Heading RMS on the straights (deg) above which a result is said to wobble. Measured over 20,000
# random gain sets on the default problem: those scoring below 8.0 (228 sets, the good ones)
# have 3.7 / 5.3 / 7.2 deg (5th / 50th / 95th percentile); those on the clamp on more than 1%
# of the straight steps (13,503, the wobbling ones) have 10.9 / 16.9 / 95 deg.
HEADING_WARNING_DEG = 10.0
PERTURBATION_WARNING = 0.10
PHASE_MARGIN_WARNING = 30.0  # deg, the usual floor (MATLAB's pidtune designs for 60)
DELAY_PERIODS_WARNING = 2.0  # control periods
NAMES = ("Kp", "Ki", "Kd")


def perturbed_gains(gains: np.ndarray, seed: int = 0) -> np.ndarray:
    """(S, 3) gains -> (S, DRAWS, 3) draws ``g (1 + U(-size, size))`` (float32), fixed seed."""
    gains = np.asarray(gains, np.float64)
    rng = np.random.default_rng(seed)
    factor = 1.0 + rng.uniform(-PERTURBATION_SIZE, PERTURBATION_SIZE, (gains.shape[0], PERTURBATION_DRAWS, 3))
    return (gains[:, None, :] * factor).astype(np.float32)


def straight_mask(traj, cfg) -> np.ndarray:
    """(T,) steps whose robot centre is farther than STRAIGHT_CLEARANCE cm from every wall end."""
    ends = np.asarray(cfg.geometry.walls).reshape(-1, 2)
    position = np.stack([traj.x, traj.y], axis=1)
    nearest = np.linalg.norm(position[:, None, :] - ends[None], axis=-1).min(axis=1)
    return (nearest > STRAIGHT_CLEARANCE) & ~np.asarray(traj.crashed)


def heading_errors(traj, cfg) -> np.ndarray:
    """(T,) heading minus the direction of the nearest followed wall, wrapped to [-pi, pi)."""
    geo = cfg.geometry
    walls = np.asarray(geo.walls)[geo.followed]
    a, b = walls[:, 0], walls[:, 1]
    s = b - a
    p = np.stack([traj.x, traj.y], axis=1)[:, None, :]
    u = np.clip(((p - a) * s).sum(-1) / (s * s).sum(-1), 0.0, 1.0)
    distance = np.linalg.norm(p - (a + u[..., None] * s), axis=-1)
    direction = np.arctan2(s[:, 1], s[:, 0])[np.argmin(distance, axis=1)]
    return (np.asarray(traj.theta) - direction + np.pi) % (2 * np.pi) - np.pi


def behaviour(traj, cfg) -> dict:
    """clamp_fraction and heading_rms_deg of a Trajectory on the straights."""
    straight = straight_mask(traj, cfg)
    if not straight.any():
        return {"clamp_fraction": float("nan"), "heading_rms_deg": float("nan"), "straight_steps": 0}
    limit = cfg.controller.output_limit
    clamped = np.abs(np.asarray(traj.u)) >= limit * (1 - CLAMP_TOLERANCE)
    heading = heading_errors(traj, cfg)[straight]
    return {
        "clamp_fraction": float(clamped[straight].mean()),
        "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(heading**2)))),
        "straight_steps": int(straight.sum()),
    }


def summary_behaviour(summary: dict) -> dict:
    """``behaviour``'s dict from a run's summary (its in-rollout sums)."""
    steps = int(summary["straight_steps"])
    if steps == 0:
        return {"clamp_fraction": float("nan"), "heading_rms_deg": float("nan"), "straight_steps": 0}
    return {
        "clamp_fraction": float(summary["clamp_fraction"]),
        "heading_rms_deg": math.degrees(float(summary["heading_rms"])),
        "straight_steps": steps,
    }


def at_bound(gains, cfg) -> dict:
    """{gain name: "lower" | "upper"} for gains within BOUND_TOLERANCE of a bound."""
    lower, upper = np.asarray(cfg.encoding.lower), np.asarray(cfg.encoding.upper)
    width = upper - lower
    out = {}
    for name, g, lo, hi, w in zip(NAMES, gains, lower, upper, width, strict=True):
        if g >= hi - BOUND_TOLERANCE * w:
            out[name] = "upper"
        elif g <= lo + BOUND_TOLERANCE * w and lo > 0:
            out[name] = "lower"  # a gain of 0 at the lower bound 0 is a choice, not a wall
    return out


def perturbation(fitness: float, draws: np.ndarray) -> dict:
    """Median relative change and the 90th percentile of its size, of (DRAWS,) draws' fitness."""
    change = np.asarray(draws, np.float64) / fitness - 1.0 if fitness > 0 else np.zeros(len(draws))
    return {
        "perturbation": float(np.median(change)),
        "perturbation_p90": float(np.quantile(np.abs(change), 0.9)),
    }


def stability(margins_of_one) -> dict:
    """The diagnostics' margin entries of one gain set's ``wfjax.margins.Margins`` (scalars):
    None where there is no crossing (an infinite margin)."""
    m = {k: float(v) for k, v in margins_of_one._asdict().items()}
    finite = lambda v: v if math.isfinite(v) else None  # noqa: E731
    return {
        "phase_margin": finite(m["phase_margin"]),
        "crossover": finite(m["crossover"]),
        "delay_margin": finite(1e3 * m["delay_margin"]),
        "gain_margin": finite(m["gain_margin"]),
        "lower_gain_margin": finite(m["lower_gain_margin"]),
    }


def unmet_requirements(d: dict, requirements) -> list[str]:
    """The ``[requirements]`` that a result's margin entries (``stability``) miss, as text."""
    r = requirements
    missed = []

    def low(value, need):  # None: no crossing, which no requirement misses
        return value is not None and value < need

    if r.min_phase_margin > 0 and low(d["phase_margin"], r.min_phase_margin):
        missed.append(f"phase margin {d['phase_margin']:.1f} deg < {r.min_phase_margin:g}")
    if r.min_delay_margin > 0 and low(d["delay_margin"], 1e3 * r.min_delay_margin):
        missed.append(f"delay margin {d['delay_margin']:.0f} ms < {1e3 * r.min_delay_margin:g}")
    if r.min_gain_margin > 0:
        if low(d["gain_margin"], r.min_gain_margin):
            missed.append(f"gain margin {d['gain_margin']:+.1f} dB < +{r.min_gain_margin:g}")
        lower = d["lower_gain_margin"]
        if lower is not None and lower > -r.min_gain_margin:
            missed.append(f"lower gain margin {lower:+.1f} dB > -{r.min_gain_margin:g}")
    return missed


def short_of_a_lap(cfg) -> str | None:
    """A warning when a closed course's run drives less than one lap of its followed wall (the
    tuner never sees the rest of the room), with the steps that would drive one; else None."""
    from wfjax.api import lap_length

    lap = lap_length(cfg)
    m, speed = cfg.simulation, cfg.robot.speed
    driven = speed * m.steps * m.dt
    if lap is None or driven >= lap:
        return None
    return (
        f"the run drives {driven:.0f} cm, {driven / lap:.2f} of a lap of the followed wall ({lap:.0f} cm): "
        f"the tuner sees only part of the course; simulation.steps = {math.ceil(lap / (speed * m.dt))} "
        "drives one lap"
    )


FLAT_TOLERANCE = 1e-6  # relative: candidates this close score "the same"


def flat_landscape(history, draws: np.ndarray, fitness: float, summary: dict, cfg) -> str | None:
    """Why the run could not tell gains apart, or None if it could: a run too short for the
    gains to act (whatever the scores: the stability requirements' penalty still tells gains
    apart, the robot does not), or every generation's best equal to its mean (all its
    candidates scored alike) with the result's perturbed draws scoring as it does. The reason
    names the fields to change where it can."""
    m, r = cfg.simulation, cfg.robot
    driven = r.speed * m.steps * m.dt
    if m.steps <= 2:
        cause = f"simulation.steps = {m.steps}: too few ticks for the gains to act"
    elif driven < r.body_radius:
        cause = (
            f"the robot drives {driven:.3g} cm in the whole run (robot.speed x simulation.steps x "
            "simulation.dt): too little for the gains to act"
        )
    else:
        scale = max(abs(float(fitness)), 1e-30)
        spread = np.abs(np.asarray(history.generation_best) - np.asarray(history.mean_fitness))
        if spread.max(initial=0.0) > FLAT_TOLERANCE * scale:
            return None
        if np.abs(np.asarray(draws) - fitness).max(initial=0.0) > FLAT_TOLERANCE * scale:
            return None
        if summary.get("crashed") and summary.get("crash_step", m.steps) <= 2:
            cause = (
                f"every candidate hits a wall at step {summary['crash_step']} (simulation.dt = {m.dt:g} s "
                f"moves the robot {r.speed * m.dt:.3g} cm per tick)"
            )
        else:
            cause = "nothing in the run depends on the gains"
    score = summary.get("nominal_fitness", fitness)  # the robot's, without the requirements' penalty
    return f"every candidate scored {float(score):.6g}: the landscape is flat, nothing was tuned ({cause})"


def diagnose(gains, fitness: float, draws: np.ndarray, run, cfg, margins_of_one=None) -> dict:
    """All checks of one result, with ``warnings``: one line of advice for each that fails.

    Args:
        gains: (3,) the result's gains. fitness: its fitness. draws: (DRAWS,) fitness of its
            perturbed draws. run: its nominal run, as a Summary dict (what ``tune`` passes) or
            a Trajectory (``behaviour`` is then computed from the path). cfg: its TuneConfig.
        margins_of_one: its ``wfjax.margins.Margins`` (scalars; computed here if None).
    """
    from wfjax import margins

    model = margins.loop_model(cfg)
    if margins_of_one is None:
        one = margins.margins_numpy(np.asarray([gains]), model)
        margins_of_one = type(one)(*(v[0] for v in one))
    checks = behaviour(run, cfg) if hasattr(run, "theta") else summary_behaviour(run)
    out = {"at_bound": at_bound(gains, cfg), **checks, **perturbation(fitness, draws)}
    out.update(stability(margins_of_one))
    out["closed_loop_stable"] = margins.closed_loop_stable(gains, model)
    warnings = []
    robot = cfg.robot
    short = short_of_a_lap(cfg)
    if short:
        warnings.append(short)
    if robot.body_radius < robot.wheel_reach:
        warnings.append(
            f"robot.body_radius = {robot.body_radius:g} cm is inside the wheels' reach "
            f"({robot.wheel_reach:.2f} cm): collisions are checked for a disc the wheels stick out of"
        )
    if not out["closed_loop_stable"]:
        warnings.append(
            "the linearised straight-wall loop is unstable (wfjax.margins): do not deploy these gains"
        )
    if cfg.requirements.active:
        missed = unmet_requirements(out, cfg.requirements)
        out["requirements_met"] = not missed
        if missed:
            warnings.append("requirements not met: " + "; ".join(missed))
    pm, dm = out["phase_margin"], out["delay_margin"]
    if pm is not None and pm < PHASE_MARGIN_WARNING:
        warnings.append(
            f"phase margin {pm:.1f} deg (< {PHASE_MARGIN_WARNING:.0f}): lightly damped; "
            "set [requirements] min_phase_margin, and model your robot's latency with controller.latency"
        )
    period_ms = 1e3 * cfg.simulation.dt
    if dm is not None and dm < DELAY_PERIODS_WARNING * period_ms:
        warnings.append(
            f"delay margin {dm:.0f} ms (< {DELAY_PERIODS_WARNING:g} control periods = "
            f"{DELAY_PERIODS_WARNING * period_ms:.0f} ms): a little latency destabilises the loop"
        )
    for name, side in out["at_bound"].items():
        warnings.append(
            f"{name} is on the {side} bound of the search space: the optimum may lie beyond it "
            "(widen encoding, e.g. encoding.preset = 'custom' with a larger leading_exponent)"
        )
    if out["clamp_fraction"] > CLAMP_WARNING:
        warnings.append(
            f"the turn command is on its clamp on {100 * out['clamp_fraction']:.1f}% of the straight steps "
            f"(> {100 * CLAMP_WARNING:.0f}%): the gains wobble along the walls"
        )
    if out["heading_rms_deg"] > HEADING_WARNING_DEG:
        warnings.append(
            f"heading RMS on the straights is {out['heading_rms_deg']:.1f} deg (> {HEADING_WARNING_DEG:.0f})"
        )
    if abs(out["perturbation"]) > PERTURBATION_WARNING:
        warnings.append(
            f"moving the gains by {PERTURBATION_SIZE:g} changes the fitness by "
            f"{100 * out['perturbation']:+.0f}% (median): the result is fragile"
        )
    out["warnings"] = warnings
    return out
