"""The one-line descriptions and tables that the command line prints and the notebook shows."""

from __future__ import annotations


def format_gains(gains, cfg) -> str:
    """'Kp=0.87283 Ki=...' with as many decimals as the encoding resolves."""
    parts = []
    for name, gain, exponent in zip(("Kp", "Ki", "Kd"), gains, cfg.encoding.leading_exponent, strict=True):
        decimals = max(0, cfg.encoding.digits - 1 - exponent)
        parts.append(f"{name}={gain:.{decimals}f}")
    return " ".join(parts)


def objective_label(cfg) -> str:
    """'mse + 2 x turn effort', or '..., cvar over 12 scenarios' for robust tuning."""
    m = cfg.simulation
    label = f"{m.objective} + {m.effort_weight:g} x turn effort" if m.effort_weight else m.objective
    if not cfg.robust.samples:
        return label
    return f"{label}, {cfg.robust.aggregate} over {cfg.robust.samples} scenarios"


def describe_run(summary: dict, cfg) -> str:
    """One line: collision, wall loss and progress of a run (the nominal course's, when robust)."""
    from wfjax import lap_length

    lap = lap_length(cfg)
    where = f"{summary['progress'] / lap:.2f} laps" if lap else f"{summary['progress']:.0f} cm along the wall"
    crash = f"collision at step {summary['crash_step']}" if summary["crashed"] else "no collision"
    return f"{crash}, wall lost on {summary['lost_steps']} steps, {where}"


def duration(seconds: float) -> str:
    """A duration for a person: '42 s', '34 min', '2.0 h'."""
    if seconds < 60:
        return f"{seconds:.2g} s" if seconds < 10 else f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def describe_diagnostics(d: dict) -> str:
    """One line: clamp fraction, heading RMS on the straights and the perturbation spread."""
    if not d:
        return "no diagnostics"
    line = (
        f"on the straights: turn command on its clamp {100 * d['clamp_fraction']:.1f}% of steps, "
        f"heading RMS {d['heading_rms_deg']:.1f} deg; gains moved by 1e-3: fitness "
        f"{100 * d['perturbation']:+.1f}% (median), |change| p90 {100 * d['perturbation_p90']:.1f}%"
    )
    if "phase_margin" not in d:  # a result written before the margins were reported
        return line
    return line + "\n" + describe_margins(d)


def describe_margins(d: dict) -> str:
    """One line: the linearised loop's margins (``wfjax.diagnostics``)."""

    def show(value, fmt, unit):
        return "none" if value is None else f"{value:{fmt}} {unit}"

    return (
        f"margins (linearised straight-wall loop): phase {show(d['phase_margin'], '.1f', 'deg')} at "
        f"{show(d['crossover'], '.2f', 'rad/s')}, delay {show(d['delay_margin'], '.0f', 'ms')}, gain "
        f"{show(d['gain_margin'], '+.1f', 'dB')} / {show(d['lower_gain_margin'], '+.1f', 'dB')} "
        "(upper / lower), "
        f"{'stable' if d['closed_loop_stable'] else 'UNSTABLE'}"
    )


def comparison_table(results) -> str:
    """Markdown table of several results side by side."""
    rows = ["| | " + " | ".join(r.optimizer.upper() for r in results) + " |", "|---|" + "---|" * len(results)]

    def row(name, cells):
        rows.append(f"| {name} | " + " | ".join(cells) + " |")

    row("gains", [format_gains(r.gains, r.config) for r in results])
    row(f"fitness ({objective_label(results[0].config)})", [f"{r.fitness:.4f}" for r in results])
    row("true-distance MSE (cm^2)", [f"{r.summary['true_mse']:.3f}" for r in results])
    row("run", [describe_run(r.summary, r.config) for r in results])
    from wfjax.report.metrics import first_within

    row("generation within 1% of final best", [str(first_within(r.history.best_fitness)) for r in results])
    row("ms per generation", [f"{r.timing.ms_per_generation:.2f}" for r in results])
    row("compile (s)", [f"{r.timing.compile_s:.2f}" for r in results])
    return "\n".join(rows)
