"""Tuned gains out to a robot: a ROS 2 parameter file, a C header, or plain JSON.

Every format carries the controller as wfjax simulated it, in SI units by default (metres,
seconds, radians: ROS's REP 103), or in wfjax's centimetres with ``units="cm"``: the gains,
the discrete law (``DISCRETE_LAW``, written into every file, with its sign convention), the
sensor's mount (ray angles and origin, the reading of a miss), the latency, the wheel
mapping and limits, the lag model and the initial state. The gains act on a distance error,
so they scale with the length unit: a gain of 0.5 rad/s per cm is 50 rad/s per m.

The JSON form also carries the course, start, steps and objective, so that
``provenance.fitness`` can be re-checked from the file alone (tests/robot_from_export.py
does, with its own NumPy robot). The C header carries the law as a ``static inline``
function. Every string that reaches a file is checked or reduced to a safe alphabet
(``safe_text``): a result file cannot inject lines into generated code.
"""

from __future__ import annotations

import hashlib
import json
import math
import re

FORMATS = ("ros2", "header", "json")
DISCRETE_LAW = """\
Every control_period T (s), at tick k = 0, 1, ...:
  r_k = the shortest range of the rays, cast from sensor_origin (robot frame: x forward,
        y left) at ray_angles (rad from the heading, negative to the right); a ray that
        hits nothing within max_range reads max_range
  e = r_(k - latency_periods) - setpoint        (readings before tick 0 equal r_0)
  I = clamp(I + e T, -integral_limit, integral_limit)
  D = D + T / (derivative_filter + T) * ((e - e_prev) / T - D)
  u = clamp(kp e + ki I + kd D, -output_limit, output_limit)
  e_prev = e        (at tick 0: I = D = 0, e_prev = e)
Sign: u > 0 turns the robot RIGHT, toward the followed wall on its right. The turn-rate
command is omega = -u (rad/s, REP 103: + is counter-clockwise; ROS cmd_vel: linear.x =
speed, angular.z = -u), i.e. the wheel commands, held until the next tick, are
  right = (speed - u wheel_base / 2) / wheel_radius
  left  = (speed + u wheel_base / 2) / wheel_radius
(rad/s, each clamped to +-max_wheel_speed). Plant the gains were tuned on: each wheel's
speed follows its command with a first-order lag of time constant motor_tau (0: at once);
at tick 0 both wheels turn at speed / wheel_radius. The plant's right wheel rolls with radius
wheel_radius (1 + wheel_radius_mismatch / 2), its left wheel with wheel_radius (1 -
wheel_radius_mismatch / 2) (0: both wheel_radius; the law maps with wheel_radius)."""
UNITS = ("m", "cm")
_SAFE = re.compile(r"[^A-Za-z0-9 ._+:=,()/-]")


def safe_text(value, limit: int = 80) -> str:
    """``value`` as text of letters, digits, spaces and ``._+:=,()/-`` only (others become
    ``?``), at most ``limit`` characters: safe inside a C string or comment, a YAML comment
    and a JSON string, whatever a result file held."""
    return _SAFE.sub("?", str(value))[:limit]


def verify(result, rtol: float = 1e-4) -> None:
    """Re-score a result's gains on its own config before they go to a robot: a ValueError
    if it is not a tune result (``minimize``'s gains are for another function) or if its
    stored fitness is not what the gains score (an edited file, or another model)."""
    if not result.summary:
        raise ValueError(
            "result.summary is empty: a minimize result (its gains are for your function); "
            "only tune results export"
        )
    import wfjax

    scored = float(wfjax.evaluate(result.gains, result.config)[0])
    if not math.isclose(scored, result.fitness, rel_tol=rtol, abs_tol=1e-12):
        raise ValueError(
            f"result.fitness={result.fitness!r} is invalid: its gains score {scored!r} on its config "
            "(was the file edited, or written by another model?); nothing exported"
        )


def config_digest(config) -> str:
    """First 16 hex digits of the SHA-256 of the config's canonical JSON: which config it was."""
    text = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def controller(result, units: str = "m") -> dict:
    """The controller and robot constants of a TuneResult, as plain floats in ``units``
    (``m``: SI, ``cm``: wfjax's); ``UNIT_NOTES`` gives each key's unit and meaning."""
    if units not in UNITS:
        raise ValueError(f"units={units!r} is invalid: must be one of {UNITS}")
    from wfjax.sim.config import latency_periods

    cfg = result.config
    per_cm = 0.01 if units == "m" else 1.0  # length unit per cm
    kp, ki, kd = (float(g) / per_cm for g in result.gains)
    c, r, s = cfg.controller, cfg.robot, cfg.sensor
    return {
        "kp": kp,
        "ki": ki,
        "kd": kd,
        "setpoint": c.setpoint * per_cm,
        "control_period": cfg.simulation.dt,
        "output_limit": c.output_limit,
        "integral_limit": c.integral_limit * per_cm,
        "derivative_filter": c.derivative_filter,
        "latency_periods": latency_periods(c.latency, cfg.simulation.dt),
        "speed": r.speed * per_cm,
        "wheel_base": r.wheel_base * per_cm,
        "wheel_radius": r.wheel_radius * per_cm,
        "body_radius": r.body_radius * per_cm,
        "max_wheel_speed": r.max_wheel_speed,
        "motor_tau": r.motor_tau,
        "wheel_radius_mismatch": r.wheel_radius_mismatch,
        "max_range": s.max_range * per_cm,
        "sensor_origin": [v * per_cm for v in s.origin],
        "ray_angles": [float(a) for a in s.angles],
    }


UNIT_NOTES = {
    "kp": "rad/s per {L}",
    "ki": "rad/s per ({L} s)",
    "kd": "rad/s per ({L}/s)",
    "setpoint": "{L}, range to hold (from sensor_origin)",
    "control_period": "s, PID update period (zero-order hold between updates)",
    "output_limit": "rad/s, clamp of u",
    "integral_limit": "{L} s, anti-windup clamp of the error integral",
    "derivative_filter": "s, time constant of the derivative's low-pass (0: raw difference)",
    "latency_periods": "control periods between sensing a range and acting on it",
    "speed": "{L}/s, forward speed",
    "wheel_base": "{L}, distance between the wheels",
    "wheel_radius": "{L}",
    "body_radius": "{L}, footprint radius for collisions (contains the wheels)",
    "max_wheel_speed": "rad/s, wheel speed clamp",
    "motor_tau": "s, first-order lag of each wheel's speed the gains were tuned with",
    "wheel_radius_mismatch": "(right - left radius) / wheel_radius of the wheels the gains were tuned on",
    "max_range": "{L}, range read when a ray sees nothing",
    "sensor_origin": "{L}, [x forward, y left] of the rays' start in the robot frame",
    "ray_angles": "rad from the heading, negative to the right",
}


def _num(value: float) -> str:
    """Shortest text that reads back as the same float64 (an int stays an int)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if not math.isfinite(value):
        raise ValueError(f"cannot export a non-finite number {value!r}")
    return repr(float(value))


def course_fitness(result) -> float:
    """What the result's gains score on the course a file describes: the nominal robot's
    fitness, without the robust aggregate or the requirements' penalty (the tuned objective,
    ``result.fitness``, differs from it where either is on)."""
    return float(result.summary.get("nominal_fitness", result.fitness))


def tuned_objective(result) -> str | None:
    """Why ``result.fitness`` is not ``course_fitness`` (None where they are the same)."""
    cfg = result.config
    if course_fitness(result) == float(result.fitness):
        return None
    if cfg.robust.samples:
        return f"robust {cfg.robust.aggregate} over {cfg.robust.samples} scenarios"
    return "penalised: the gains miss the [requirements] (wfjax.margins)"


def _provenance(result) -> list[str]:
    cfg = result.config
    lines = [
        f"wfjax {safe_text(result.versions.get('wfjax', '?'))} result, config sha256 {config_digest(cfg)}",
        f"optimizer {safe_text(result.optimizer)}, seed {int(result.seed)}, fitness "
        f"{_num(course_fitness(result))} ({cfg.simulation.objective}, {cfg.course.preset} course)",
    ]
    why = tuned_objective(result)
    if why:
        lines.append(f"tuned objective {_num(float(result.fitness))} ({why})")
    return lines


def ros2_parameters(result, node: str = "wall_follower", units: str = "m") -> str:
    """A ROS 2 parameter file: ``node: ros__parameters: {kp, ki, kd, ...}``."""
    if not node or not all(ch.isalnum() or ch in "_/" for ch in node) or node[0].isdigit():
        raise ValueError(f"node={node!r} is invalid: must be a ROS node name (letters, digits, _, /)")
    values = controller(result, units)
    lines = [f"# {line}" for line in _provenance(result)]
    lines += [f"# {line}".rstrip() for line in DISCRETE_LAW.splitlines()]
    lines += [f"# units: {units}, s, rad", f"{node}:", "  ros__parameters:"]
    lines.append(f"    units: {units}")
    for key, value in values.items():
        text = "[" + ", ".join(_num(v) for v in value) + "]" if isinstance(value, list) else _num(value)
        lines.append(f"    {key}: {text}  # {UNIT_NOTES[key].format(L=units)}")
    return "\n".join(lines) + "\n"


_C_STEP = """\
/* The law above, one call per control tick. range: the shortest ray's reading this tick
 * ({L}); writes the wheel commands (rad/s) and returns u (rad/s, > 0 turns right). */
typedef struct {{
    double integral, derivative, previous_error;
    double readings[{P}_LATENCY_PERIODS + 1];
    int next, started;
}} {p}_pid_state;

static inline void {p}_pid_init({p}_pid_state *s) {{ s->started = 0; }}

static inline double {p}_clamp(double v, double limit) {{
    return v > limit ? limit : (v < -limit ? -limit : v);
}}

static inline double {p}_pid_step({p}_pid_state *s, double range, double *right, double *left) {{
    const int n = {P}_LATENCY_PERIODS + 1;
    const double t = {P}_CONTROL_PERIOD;
    double e, u;
    int k;
    if (!s->started) {{
        for (k = 0; k < n; ++k) s->readings[k] = range;
        s->next = 0;
    }}
    s->readings[s->next] = range;
    s->next = (s->next + 1) % n;
    e = s->readings[s->next] - {P}_SETPOINT; /* the reading {P}_LATENCY_PERIODS ticks ago */
    if (!s->started) {{
        s->integral = 0.0;
        s->derivative = 0.0;
        s->previous_error = e;
        s->started = 1;
    }}
    s->integral = {p}_clamp(s->integral + e * t, {P}_INTEGRAL_LIMIT);
    s->derivative += t / ({P}_DERIVATIVE_FILTER + t) * ((e - s->previous_error) / t - s->derivative);
    s->previous_error = e;
    u = {p}_clamp({P}_KP * e + {P}_KI * s->integral + {P}_KD * s->derivative, {P}_OUTPUT_LIMIT);
    *right = {p}_clamp(({P}_SPEED - 0.5 * u * {P}_WHEEL_BASE) / {P}_WHEEL_RADIUS, {P}_MAX_WHEEL_SPEED);
    *left = {p}_clamp(({P}_SPEED + 0.5 * u * {P}_WHEEL_BASE) / {P}_WHEEL_RADIUS, {P}_MAX_WHEEL_SPEED);
    return u;
}}
"""


def c_header(result, units: str = "m", prefix: str = "WFJAX") -> str:
    """A C header: one ``#define PREFIX_NAME value`` per constant (units in comments), the ray
    angles and origin as initialisers, and ``prefix_pid_step``, the law as C99."""
    if not prefix.isidentifier() or not prefix.isupper():
        raise ValueError(f"prefix={prefix!r} is invalid: must be an upper-case C identifier")
    values = controller(result, units)
    guard = f"{prefix}_GAINS_H"
    lines = [
        "/* Wall-following PID controller tuned by wfjax.",
        *(f" * {line}" for line in _provenance(result)),
    ]
    lines += [" *", *(f" * {line}".rstrip() for line in DISCRETE_LAW.splitlines())]
    lines += [" */", f"#ifndef {guard}", f"#define {guard}", ""]
    lines.append(f'#define {prefix}_VERSION "{safe_text(result.versions.get("wfjax", "?"))}"')
    lines.append(f'#define {prefix}_CONFIG_SHA256 "{config_digest(result.config)}"')
    lines.append(f'#define {prefix}_UNITS "{units}"')
    for key, value in values.items():
        note = UNIT_NOTES[key].format(L=units)
        if key == "ray_angles":
            lines.append(f"#define {prefix}_NUM_RAYS {len(value)}")
        if isinstance(value, list):
            body = ", ".join(_num(v) for v in value)
            lines.append(f"#define {prefix}_{key.upper()} {{{body}}} /* {note} */")
        else:
            lines.append(f"#define {prefix}_{key.upper()} {_num(value)} /* {note} */")
    lines += ["", _C_STEP.format(P=prefix, p=prefix.lower(), L=units), f"#endif /* {guard} */"]
    return "\n".join(lines) + "\n"


def course(result, units: str = "m") -> dict:
    """The course, start and scoring of a result, so that its fitness can be re-checked."""
    cfg = result.config
    per_cm = 0.01 if units == "m" else 1.0
    geo = cfg.geometry
    m = cfg.simulation
    return {
        "walls": [[float(v) * per_cm for v in wall.reshape(-1)] for wall in geo.walls],
        "followed": [int(k) for k in geo.followed],
        "closed": bool(geo.closed),
        "start": [float(geo.start[0]) * per_cm, float(geo.start[1]) * per_cm, float(geo.start[2])],
        "steps": m.steps,
        "objective": m.objective,
        "effort_weight": m.effort_weight * per_cm * per_cm,
        "crash_weight": m.crash_weight,
        "stall_weight": m.stall_weight,
        "min_progress": m.min_progress,
        "precision": m.precision,
    }


COURSE_UNIT_NOTES = {
    "walls": "{L}, [x1, y1, x2, y2] per wall segment",
    "followed": "indices of the walls that form the followed wall, in order",
    "closed": "whether the followed wall is a closed loop",
    "start": "[x {L}, y {L}, heading rad] at tick 0",
    "steps": "control ticks scored",
    "objective": "per-tick error cost: mse e^2, rmse (sqrt of the mean), iae |e|, itae t |e|",
    "effort_weight": "{L}^2 per (rad/s)^2: adds effort_weight u^2 per tick",
    "crash_weight": "x the worst per-tick cost, every tick from the body's first touch of a wall",
    "stall_weight": "x the worst per-tick cost x the progress shortfall below min_progress",
    "min_progress": "fraction of speed x duration to travel along the followed wall",
    "precision": "the float type wfjax scored in",
}
# wfjax scores in cm whatever units the file is in
FITNESS_UNITS = {"mse": "cm^2", "rmse": "cm", "iae": "cm", "itae": "cm s"}
FITNESS = (
    "fitness = mean over the ticks of (cost(e_k) + effort_weight u_k^2), with e_k = r_k - setpoint "
    "the error sensed at tick k (not delayed), for a run whose body (a disc of body_radius at the "
    "axle midpoint) never touches a wall and that travels at least min_progress x speed x "
    "steps x control_period along the followed wall; penalties otherwise (wfjax.sim.rollout). "
    "provenance.fitness is in wfjax's cm (provenance.fitness_unit) whatever the file's units; "
    "where the tune scored another objective (a robust aggregate, the requirements' penalty) it "
    "is provenance.tuned_fitness, and provenance.fitness is still this course's"
)


def controller_json(result, units: str = "m") -> str:
    """The controller, its robot and its course as JSON, with the unit of every field."""
    values = controller(result, units)
    scoring = course(result, units)
    why = tuned_objective(result)
    payload = {
        "format": "wfjax.Controller/2",
        "units": {"length": units, "time": "s", "angle": "rad"},
        "provenance": {
            "wfjax": safe_text(result.versions.get("wfjax")),
            "config_sha256": config_digest(result.config),
            "optimizer": safe_text(result.optimizer),
            "seed": int(result.seed),
            "fitness": course_fitness(result),
            "fitness_unit": FITNESS_UNITS[result.config.simulation.objective],
            **({"tuned_fitness": float(result.fitness), "tuned_objective": why} if why else {}),
        },
        "controller": values,
        "course": scoring,
        "field_units": {
            **{f"controller.{k}": UNIT_NOTES[k].format(L=units) for k in values},
            **{f"course.{k}": COURSE_UNIT_NOTES[k].format(L=units) for k in scoring},
        },
        "law": DISCRETE_LAW,
        "fitness": FITNESS,
    }
    return json.dumps(payload, indent=1, allow_nan=False) + "\n"


def export(result, fmt: str, units: str = "m", node: str = "wall_follower") -> str:
    """The text of ``result`` in format ``fmt`` (``ros2``, ``header`` or ``json``)."""
    if fmt == "ros2":
        return ros2_parameters(result, node, units)
    if fmt == "header":
        return c_header(result, units)
    if fmt == "json":
        return controller_json(result, units)
    raise ValueError(f"format={fmt!r} is invalid: must be one of {FORMATS}")
