"""Tuned gains out to a robot: a ROS 2 parameter file, a C header, or plain JSON.

Every format carries the controller as wfjax simulated it (the same discrete law, below) in
SI units by default (metres, seconds, radians: ROS's REP 103), or in wfjax's centimetres with
``units="cm"``. The gains act on a distance error, so they scale with the length unit: a gain
of 0.5 rad/s per cm is 50 rad/s per m.

The controller's discrete law is ``DISCRETE_LAW`` (written into every file).
"""

from __future__ import annotations

import hashlib
import json
import math

FORMATS = ("ros2", "header", "json")
DISCRETE_LAW = """\
Every control_period T (s), with e = sensed distance - setpoint:
  I = clamp(I + e T, -integral_limit, integral_limit)
  D = D + T / (derivative_filter + T) * ((e - e_prev) / T - D)
  u = clamp(kp e + ki I + kd D, -output_limit, output_limit)   (turn rate, rad/s, + is left)
  e_prev = e        (at start: I = D = 0, e_prev = the first error)
held until the next update; wheel commands (speed +- u wheel_base / 2) / wheel_radius
(right, left) rad/s, clamped to +-max_wheel_speed. The sensed distance is the shortest
range of the rays at ray_angles (rad from the heading, negative to the right): the robot
follows the wall on its right."""
UNITS = ("m", "cm")


def config_digest(config) -> str:
    """First 16 hex digits of the SHA-256 of the config's canonical JSON: which config it was."""
    text = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def controller(result, units: str = "m") -> dict:
    """The controller and robot constants of a TuneResult, as plain floats in ``units``
    (``m``: SI, ``cm``: wfjax's). Keys: kp, ki, kd (rad/s per length unit, per length unit s,
    per length unit/s), setpoint, integral_limit (length unit s), output_limit (rad/s),
    control_period, derivative_filter (s), speed (length unit/s), wheel_base, wheel_radius,
    body_radius, max_range (length unit), max_wheel_speed (rad/s), motor_tau (s), ray_angles
    (rad)."""
    if units not in UNITS:
        raise ValueError(f"units={units!r} is invalid: must be one of {UNITS}")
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
        "speed": r.speed * per_cm,
        "wheel_base": r.wheel_base * per_cm,
        "wheel_radius": r.wheel_radius * per_cm,
        "body_radius": r.body_radius * per_cm,
        "max_wheel_speed": r.max_wheel_speed,
        "motor_tau": r.motor_tau,
        "max_range": s.max_range * per_cm,
        "ray_angles": [float(a) for a in s.angles],
    }


_UNIT_NOTES = {
    "kp": "rad/s per {L}",
    "ki": "rad/s per ({L} s)",
    "kd": "rad/s per ({L}/s)",
    "setpoint": "{L}, wall distance to hold",
    "control_period": "s, PID update period (zero-order hold between updates)",
    "output_limit": "rad/s, turn-rate clamp",
    "integral_limit": "{L} s, anti-windup clamp of the error integral",
    "derivative_filter": "s, time constant of the derivative's low-pass (0: raw difference)",
    "speed": "{L}/s, forward speed",
    "wheel_base": "{L}, distance between the wheels",
    "wheel_radius": "{L}",
    "body_radius": "{L}, for collisions",
    "max_wheel_speed": "rad/s, wheel speed clamp",
    "motor_tau": "s, wheel speed lag the gains were tuned with",
    "max_range": "{L}, range reported when a ray sees nothing",
    "ray_angles": "rad from the heading, negative to the right",
}


def _num(value: float) -> str:
    """Shortest text that reads back as the same float64."""
    if not math.isfinite(value):
        raise ValueError(f"cannot export a non-finite number {value!r}")
    return repr(float(value))


def _provenance(result) -> list[str]:
    return [
        f"wfjax {result.versions.get('wfjax', '?')} result, config sha256 {config_digest(result.config)}",
        f"optimizer {result.optimizer}, seed {result.seed}, fitness {result.fitness!r} "
        f"({result.config.simulation.objective}, {result.config.course.preset} course)",
    ]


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
        lines.append(f"    {key}: {text}  # {_UNIT_NOTES[key].format(L=units)}")
    return "\n".join(lines) + "\n"


def c_header(result, units: str = "m", prefix: str = "WFJAX") -> str:
    """A C header: one ``#define PREFIX_NAME value`` per constant (doubles, units in comments),
    the ray angles as ``PREFIX_RAY_ANGLES`` initialiser and ``PREFIX_NUM_RAYS``."""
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
    lines.append(f'#define {prefix}_VERSION "{result.versions.get("wfjax", "?")}"')
    lines.append(f'#define {prefix}_CONFIG_SHA256 "{config_digest(result.config)}"')
    lines.append(f'#define {prefix}_UNITS "{units}"')
    for key, value in values.items():
        note = _UNIT_NOTES[key].format(L=units)
        if isinstance(value, list):
            lines.append(f"#define {prefix}_NUM_RAYS {len(value)}")
            body = ", ".join(_num(v) for v in value)
            lines.append(f"#define {prefix}_RAY_ANGLES {{{body}}} /* {note} */")
        else:
            lines.append(f"#define {prefix}_{key.upper()} {_num(value)} /* {note} */")
    lines += ["", f"#endif /* {guard} */"]
    return "\n".join(lines) + "\n"


def controller_json(result, units: str = "m") -> str:
    """The controller alone as JSON: the constants, their units and where they came from."""
    payload = {
        "format": "wfjax.Controller/1",
        "units": {"length": units, "time": "s", "angle": "rad"},
        "provenance": {
            "wfjax": result.versions.get("wfjax"),
            "config_sha256": config_digest(result.config),
            "optimizer": result.optimizer,
            "seed": result.seed,
            "fitness": result.fitness,
        },
        "controller": controller(result, units),
        "law": DISCRETE_LAW,
    }
    return json.dumps(payload, indent=1) + "\n"


def export(result, fmt: str, units: str = "m", node: str = "wall_follower") -> str:
    """The text of ``result`` in format ``fmt`` (``ros2``, ``header`` or ``json``)."""
    if fmt == "ros2":
        return ros2_parameters(result, node, units)
    if fmt == "header":
        return c_header(result, units)
    if fmt == "json":
        return controller_json(result, units)
    raise ValueError(f"format={fmt!r} is invalid: must be one of {FORMATS}")
