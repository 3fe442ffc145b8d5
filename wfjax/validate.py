"""A tuned result checked in an independent rigid-body engine: MuJoCo (extra ``mujoco``).

(About 500 lines, one check: the MJCF builder, the servo calibration, the sanity runs, the
drive of the exported law and the report all read the same exported file and nothing else.)

``validate(result)`` builds an MJCF of the result's robot and course from its exported JSON
(``wfjax.export.controller_json``, SI units) alone, none of wfjax's model:

- a chassis disc of ``body_radius`` on a free joint, two driven spherical wheels on hinges at
  ``wheel_base`` (of the plant's radii: ``wheel_radius_mismatch`` apart), a frictionless
  caster behind the axle, each wall a thin box standing on the
  exported segment (its face ``WALL_THICKNESS / 2`` off it);
- one MuJoCo ``rangefinder`` per ray at ``sensor_origin`` and ``ray_angles`` (a miss reads
  ``max_range``, as the export says);
- each wheel driven by a velocity servo whose command passes MuJoCo's first-order actuator
  filter (``dyntype="filterexact"``): the wheel's speed follows a command step with the exported
  ``motor_tau`` through contact, friction and the robot's inertia, as measured below.

It runs the exported law (``Law``, written from the file's ``law`` text) at the control
period on MuJoCo's own range readings and contacts, from ``PHASES`` starts spread over one
control period of travel along the start heading, and wfjax from the same starts. It reports
the medians of both fitnesses (one start can sit in a dip of the tick phase that a millimetre
loses: the default tuned gains score 7.27 cm^2 from the exported start and 7.39-8.07 from
the seven others), the path difference from the exported start (a figure), the crash and
lost-wall flags per start, and sanity runs (straight, circle, pivot) against the unicycle
with the same wheel lag.

Settings chosen by checks, written in the report:

- the actuator filter's time constant by a step response: a wheel on the floor, carrying the
  robot, must reach 63% of a command step after ``motor_tau`` (within ``SERVO_TOLERANCE``),
  found by bisection (the servo's own lag, about a physics step, makes the filter's constant a
  little under ``motor_tau``); the turning step is reported beside it;
- the physics step by convergence of the path, not of the fitness (which a tenth of a
  millimetre at a corner moves by a percent): the step is halved (``TIMESTEPS``) until halving
  it moves the path from the exported start by less than ``PATH_TOLERANCE`` (median).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wfjax import xla

WALL_HEIGHT = 0.2  # m
WALL_THICKNESS = 0.002  # m
CHASSIS_MASS = 0.4  # kg
WHEEL_MASS = 0.05  # kg
CASTER = 0.6  # the caster's distance behind the axle, x body_radius
LOAD = 0.2  # the chassis's centre of mass behind the axle, x body_radius: a third of its weight
# rests on the caster (with it over the axle the chassis balances on the wheels, rocked by the
# servos' reaction torque, and the wheel speeds ripple by 1.5%)
CONTACT_TIME = 0.002  # s, solref time constant of the wheels' and the floor's contacts: MuJoCo's
# default 0.02 s lets the wheels sink about 1 mm, 3% of their rolling radius
ARMATURE = 1e-4  # kg m^2, rotor inertia reflected to each wheel
SERVO_KV = 1.0  # N m s/rad: a stiff servo (mechanical lag about 0.5 ms) behind the filter
SERVO_TOLERANCE = 1e-4  # of motor_tau
PATH_TOLERANCE = 0.2  # cm, the median change of the path when the physics step is halved
TIMESTEPS = (0.001, 0.0005, 0.00025, 0.000125)  # s, tried in order
SANITY_SECONDS = 10.0
FILES = ("validation.json", "validation.png")
PHASES = 8  # starts, spread over one control period of travel


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ImportError("wfjax validate needs MuJoCo: pip install 'wfjax[mujoco]'") from None
    return mujoco


class Law:
    """The exported discrete law, from the export's ``controller`` dict (any length unit)."""

    def __init__(self, c: dict):
        self.c = c
        self.readings: list[float] = []
        self.integral = self.derivative = self.previous = 0.0

    def step(self, reading: float) -> tuple[float, float, float]:
        """One tick on the shortest range: u (rad/s) and the (right, left) wheel commands (rad/s)."""
        c, t = self.c, self.c["control_period"]
        first = not self.readings
        if first:
            self.readings = [reading] * (c["latency_periods"] + 1)
        self.readings = [*self.readings[1:], reading]
        e = self.readings[0] - c["setpoint"]
        if first:
            self.previous = e
        self.integral = min(max(self.integral + e * t, -c["integral_limit"]), c["integral_limit"])
        self.derivative += t / (c["derivative_filter"] + t) * ((e - self.previous) / t - self.derivative)
        self.previous = e
        u = c["kp"] * e + c["ki"] * self.integral + c["kd"] * self.derivative
        u = min(max(u, -c["output_limit"]), c["output_limit"])
        limit = c["max_wheel_speed"]
        right = (c["speed"] - u * c["wheel_base"] / 2) / c["wheel_radius"]
        left = (c["speed"] + u * c["wheel_base"] / 2) / c["wheel_radius"]
        return u, min(max(right, -limit), limit), min(max(left, -limit), limit)


def mjcf(exported: dict, filter_tau: float, timestep: float, walls: bool = True) -> str:
    """The MJCF text of the exported robot (SI units) and, with ``walls``, its course."""
    c, course = exported["controller"], exported["course"]
    if exported["units"]["length"] != "m":
        raise ValueError(f"units.length={exported['units']['length']!r}: validate reads the SI export (m)")
    r, half_base, body = c["wheel_radius"], c["wheel_base"] / 2, c["body_radius"]
    disc = CHASSIS_MASS * body**2 / 2  # kg m^2, the chassis disc's inertia about its axis
    height = 2 * r + 0.02  # the sensor above the wheels
    boxes = []
    for k, (x1, y1, x2, y2) in enumerate(course["walls"] if walls else []):
        length, angle = math.hypot(x2 - x1, y2 - y1), math.atan2(y2 - y1, x2 - x1)
        boxes.append(
            f'<geom name="wall{k}" type="box" pos="{(x1 + x2) / 2} {(y1 + y2) / 2} {WALL_HEIGHT / 2}" '
            f'size="{length / 2} {WALL_THICKNESS / 2} {WALL_HEIGHT / 2}" euler="0 0 {angle}"/>'
        )
    ox, oy = c["sensor_origin"]
    sites = "".join(
        f'<site name="ray{k}" pos="{ox} {oy} {height - r}" zaxis="{math.cos(a)} {math.sin(a)} 0"/>'
        for k, a in enumerate(c["ray_angles"])
    )
    sensors = "".join(
        f'<rangefinder name="range{k}" site="ray{k}" cutoff="{c["max_range"]}"/>'
        for k in range(len(c["ray_angles"]))
    )
    mismatch = c.get("wheel_radius_mismatch", 0.0)
    radius = {"right": r * (1 + mismatch / 2), "left": r * (1 - mismatch / 2)}  # the plant's wheels
    wheel = (
        '<geom type="sphere" size="{size}" mass="' + f'{WHEEL_MASS}" '
        f'friction="1.5 0.005 0.0001" condim="3" solref="{CONTACT_TIME} 1"/>'
    )
    joint = '<joint name="{side}" type="hinge" axis="0 1 0" armature="' + f'{ARMATURE}"/>'
    dynamics = f'dyntype="filterexact" dynprm="{filter_tau}"' if filter_tau > 0 else 'dyntype="none"'
    servo = (
        f'<general name="{{side}}" joint="{{side}}" {dynamics} gaintype="fixed" gainprm="{SERVO_KV}" '
        f'biastype="affine" biasprm="0 0 {-SERVO_KV}"/>'
    )
    return f"""<mujoco model="wfjax robot">
  <compiler angle="radian"/>
  <option timestep="{timestep}" integrator="implicitfast"/>
  <worldbody>
    <geom name="floor" type="plane" size="100 100 0.1" friction="1 0.005 0.0001" solref="{CONTACT_TIME} 1"/>
    {"".join(boxes)}
    <body name="chassis" pos="0 0 {r}">
      <freejoint name="base"/>
      <geom name="body" type="cylinder" size="{body} 0.01" pos="0 0 0.02" mass="0"/>
      <inertial pos="{-LOAD * body} 0 0.02" mass="{CHASSIS_MASS}" diaginertia="{disc / 2} {disc / 2} {disc}"/>
      <geom name="caster" type="sphere" size="0.01" pos="{-CASTER * body} 0 {-r + 0.01}" mass="0.01"
            condim="1" priority="1"/>
      {sites}
      <body name="right" pos="0 {-half_base} {radius["right"] - r}">{joint.format(side="right")}{
        wheel.format(size=radius["right"])
    }</body>
      <body name="left" pos="0 {half_base} {radius["left"] - r}">{joint.format(side="left")}{
        wheel.format(size=radius["left"])
    }</body>
    </body>
  </worldbody>
  <actuator>{servo.format(side="right")}{servo.format(side="left")}</actuator>
  <sensor>{sensors}</sensor>
</mujoco>"""


class Run(NamedTuple):
    """A MuJoCo run, per control tick (SI units): time s, pose (x, y m; theta rad), shortest
    range m, u rad/s; its fitness (wfjax's cost, SI units, inf after a crash), crash and lost flags."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    reading: np.ndarray
    u: np.ndarray
    fitness: float
    crashed: bool
    lost_steps: int


def _build(exported, filter_tau, timestep, walls=True):
    mujoco = _mujoco()
    model = mujoco.MjModel.from_xml_string(mjcf(exported, filter_tau, timestep, walls))
    return mujoco, model, mujoco.MjData(model)


def _place(mujoco, model, data, x, y, theta, right, left):
    """The chassis at (x, y, theta) on the floor, its wheels turning at (right, left) rad/s with
    the body moving to match, and the actuator filters settled on those speeds."""
    r_right = float(model.geom_size[model.body("right").geomadr[0]][0])
    r_left = float(model.geom_size[model.body("left").geomadr[0]][0])
    base = float(model.body("left").pos[1] - model.body("right").pos[1])
    speed, turn = (r_right * right + r_left * left) / 2, (r_right * right - r_left * left) / base
    data.qpos[:7] = [x, y, model.body("chassis").pos[2], math.cos(theta / 2), 0, 0, math.sin(theta / 2)]
    data.qvel[:6] = [speed * math.cos(theta), speed * math.sin(theta), 0, 0, 0, turn]
    data.qvel[6:8] = right, left
    if model.na:
        data.act[:] = right, left
    data.ctrl[:] = right, left
    mujoco.mj_forward(model, data)


def _pose(data):
    w, z = data.qpos[3], data.qpos[6]
    return float(data.qpos[0]), float(data.qpos[1]), 2.0 * math.atan2(z, w)


def _wall_distance(x, y, walls):
    best = math.inf
    for x1, y1, x2, y2 in walls:
        sx, sy = x2 - x1, y2 - y1
        s = min(max(((x - x1) * sx + (y - y1) * sy) / (sx * sx + sy * sy), 0.0), 1.0)
        best = min(best, math.hypot(x - x1 - s * sx, y - y1 - s * sy))
    return best


def _cost(course, error, u, t):
    per_tick = {"mse": error * error, "rmse": error * error, "iae": abs(error), "itae": t * abs(error)}
    return per_tick[course["objective"]] + course["effort_weight"] * u * u


def shifted_start(start, shift: float) -> tuple[float, float, float]:
    """``start`` (x, y, heading) moved ``shift`` along its heading (same unit as x, y)."""
    x, y, theta = start
    return x + shift * math.cos(theta), y + shift * math.sin(theta), theta


def drive(exported: dict, filter_tau: float, timestep: float, shift: float = 0.0) -> Run:
    """Drive the exported course in MuJoCo with the exported law from the start moved ``shift``
    (m) along its heading, scored by wfjax's per-tick cost."""
    mujoco, model, data = _build(exported, filter_tau, timestep)
    c, course = exported["controller"], exported["course"]
    cruise = c["speed"] / c["wheel_radius"]
    _place(mujoco, model, data, *shifted_start(course["start"], shift), cruise, cruise)
    law, period = Law(c), c["control_period"]
    substeps = max(1, round(period / timestep))
    rows, cost, crashed, lost = [], 0.0, False, 0
    for k in range(course["steps"]):
        x, y, theta = _pose(data)
        if _wall_distance(x, y, course["walls"]) <= c["body_radius"]:
            crashed = True
            break
        sensed = data.sensordata
        reading = float(np.where(sensed < 0, c["max_range"], np.minimum(sensed, c["max_range"])).min())
        u, right, left = law.step(reading)
        lost += reading >= c["max_range"]
        cost += _cost(course, reading - c["setpoint"], u, k * period)
        rows.append((k * period, x, y, theta, reading, u))
        data.ctrl[:] = right, left
        mujoco.mj_step(model, data, nstep=substeps)
        mujoco.mj_forward(model, data)  # mj_step leaves the sensors at the last sub-step's start
    fitness = math.inf if crashed else cost / course["steps"]
    if course["objective"] == "rmse":
        fitness = math.sqrt(fitness)
    columns = np.array(rows).T if rows else np.zeros((6, 0))
    return Run(*columns, fitness=fitness, crashed=crashed, lost_steps=int(lost))


def step_time_constant(exported: dict, filter_tau: float, timestep: float, turning: bool = False) -> float:
    """The time (s) the right wheel takes to 63% of a command step on the floor, carrying the
    robot: cruise -> 1.5 cruise on both wheels, or (``turning``) on the right wheel alone."""
    mujoco, model, data = _build(exported, filter_tau, timestep, walls=False)
    c = exported["controller"]
    cruise = c["speed"] / c["wheel_radius"]
    _place(mujoco, model, data, 0.0, 0.0, 0.0, cruise, cruise)
    target = 1.5 * cruise
    data.ctrl[:] = target, cruise if turning else target
    threshold = cruise + (1 - math.exp(-1)) * (target - cruise)
    before = float(data.qvel[6])
    for k in range(round(max(1.0, 20 * c["motor_tau"]) / timestep)):
        mujoco.mj_step(model, data)
        now = float(data.qvel[6])
        if now >= threshold:  # the crossing, interpolated within the step
            return (k + (threshold - before) / (now - before)) * timestep
        before = now
    return math.inf


def calibrate(exported: dict, timestep: float) -> tuple[float, float]:
    """(filter time constant s, measured wheel time constant s): the actuator filter that
    gives the exported ``motor_tau``, by bisection (the response slows as the filter's constant
    grows); ideal wheels (``motor_tau`` 0) get no filter."""
    tau = exported["controller"]["motor_tau"]
    if tau <= 0:
        return 0.0, step_time_constant(exported, 0.0, timestep)
    lo, hi = 0.0, tau
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        measured = step_time_constant(exported, mid, timestep)
        if abs(measured / tau - 1) <= SERVO_TOLERANCE:
            break
        lo, hi = (lo, mid) if measured > tau else (mid, hi)
    return mid, measured


def sanity(exported: dict, filter_tau: float, timestep: float, seconds: float = SANITY_SECONDS) -> dict:
    """Straight, circle and pivot runs with fixed wheel commands from a cruise start, without
    walls: MuJoCo's position after ``seconds`` against the unicycle with the same first-order
    wheel lag (gap in cm)."""
    mujoco, model, data = _build(exported, filter_tau, timestep, walls=False)
    c = exported["controller"]
    r, base, tau = c["wheel_radius"], c["wheel_base"], c["motor_tau"]
    cruise = c["speed"] / r
    out = {}
    for name, (right, left) in {
        "straight": (cruise, cruise),
        "circle": (1.2 * cruise, 0.8 * cruise),
        "pivot": (0.5 * cruise, -0.5 * cruise),
    }.items():
        mujoco.mj_resetData(model, data)
        _place(mujoco, model, data, 0.0, 0.0, 0.0, cruise, cruise)
        data.ctrl[:] = right, left
        mujoco.mj_step(model, data, nstep=round(seconds / timestep))
        x, y, _ = _pose(data)
        want = _unicycle(right, left, cruise, r, base, tau, seconds)
        out[name] = {"gap_cm": 100 * math.hypot(x - want[0], y - want[1])}
    return out


def _unicycle(right, left, cruise, r, base, tau, seconds, h=1e-4):
    """Position (m) of the unicycle whose wheels lag their commands by ``tau`` after ``seconds``
    from a cruise start: the wheel speeds in closed form, the pose by the midpoint rule on ``h``."""
    x = y = theta = 0.0
    for k in range(round(seconds / h)):
        decay = math.exp(-(k + 0.5) * h / tau) if tau > 0 else 0.0
        wr, wl = right + (cruise - right) * decay, left + (cruise - left) * decay
        v, w = r * (wr + wl) / 2, r * (wr - wl) / base
        x += v * math.cos(theta + 0.5 * w * h) * h
        y += v * math.sin(theta + 0.5 * w * h) * h
        theta += w * h
    return x, y


class Validation(NamedTuple):
    """The report (``report``, JSON-ready), MuJoCo's runs at the chosen physics step and
    wfjax's trajectories, one per start shift (the first from the exported start)."""

    report: dict
    runs: list
    trajectories: list


def shifted_config(cfg, shift_cm: float):
    """``cfg`` with its start moved ``shift_cm`` along the start heading."""
    import dataclasses

    start = shifted_start(tuple(float(v) for v in cfg.geometry.start), shift_cm)
    return dataclasses.replace(cfg, course=dataclasses.replace(cfg.course, start=start))


def path_change(a: Run, b: Run) -> float:
    """Median distance (cm) between two runs' positions tick by tick (inf if their lengths differ:
    one crashed sooner)."""
    if len(a.x) != len(b.x):
        return math.inf
    return float(np.median(np.hypot(a.x - b.x, a.y - b.y))) * 100 if len(a.x) else 0.0


def _finite(value: float):
    return float(value) if math.isfinite(value) else None


def _median(values) -> float:
    return float(np.median(np.asarray(values, dtype=float)))


@xla.entry
def validate(result, out: Path | str | None = None, phases: int = PHASES) -> Validation:
    """Run ``result`` (a TuneResult) in MuJoCo from its SI export, from ``phases`` starts
    spread over one control period of travel, beside wfjax on the same starts; with ``out``,
    write ``validation.json`` and ``validation.png`` there.

    Why several starts: a fitness measured from one start can sit in a dip of the tick phase
    (where the corners fall between the control ticks) that a nudge of the start of a
    millimetre loses; the median over the phases is a property of the gains.
    """
    import wfjax
    from wfjax import export

    if isinstance(phases, bool) or not isinstance(phases, int) or phases < 1:
        raise ValueError(f"phases={phases!r}: must be a whole number >= 1")
    exported = json.loads(export.controller_json(result, "m"))
    c, course = exported["controller"], exported["course"]
    scale = 1e4 if course["objective"] == "mse" else 1e2  # wfjax scores in cm (cm^2 for mse)
    shifts = [k / phases * c["speed"] * c["control_period"] for k in range(phases)]  # m
    trajectories = [wfjax.simulate(result.gains, shifted_config(result.config, 100 * d)) for d in shifts]
    wfjax_fitness = [float(t.summary["fitness"]) for t in trajectories]
    checks, chosen, previous = [], None, None
    for timestep in TIMESTEPS:
        filter_tau, measured = calibrate(exported, timestep)
        servo_ok = c["motor_tau"] <= 0 or abs(measured / c["motor_tau"] - 1) <= SERVO_TOLERANCE
        check = {
            "timestep_s": timestep,
            "filter_tau_s": filter_tau,
            "wheel_tau_s": measured,
            "servo_ok": servo_ok,
        }
        checks.append(check)
        if not servo_ok:  # this step cannot give the wheel its time constant: a finer one
            continue
        run = drive(exported, filter_tau, timestep)
        check["fitness"] = _finite(run.fitness * scale)
        if previous is not None:
            change = path_change(previous[3], run)
            check["path_change_cm"] = _finite(change)
            if change <= PATH_TOLERANCE:
                chosen = previous
                break
        previous = (timestep, filter_tau, measured, run)
    if previous is None:
        raise ValueError(f"no physics step in {TIMESTEPS} s gives the wheels motor_tau = {c['motor_tau']} s")
    converged = chosen is not None
    timestep, filter_tau, measured, run = chosen if converged else previous
    runs = [run] + [drive(exported, filter_tau, timestep, d) for d in shifts[1:]]
    median = _median([r.fitness * scale for r in runs])
    mujoco_fitness = [r.fitness * scale for r in runs]
    run, reference = runs[0], trajectories[0]
    n = min(len(run.x), len(reference.x))
    gap = np.hypot(run.x[:n] * 100 - reference.x[:n], run.y[:n] * 100 - reference.y[:n])
    wfjax_median = _median(wfjax_fitness)
    report = {
        "engine": "mujoco",
        "mujoco_version": _mujoco().__version__,
        "timestep_s": timestep,
        "converged": converged,
        "path_tolerance_cm": PATH_TOLERANCE,
        "filter_tau_s": filter_tau,
        "wheel_tau_s": measured,
        "wheel_tau_turning_s": step_time_constant(exported, filter_tau, timestep, turning=True),
        "motor_tau_s": c["motor_tau"],
        "convergence": checks,
        "fitness_unit": exported["provenance"]["fitness_unit"],
        "start_shifts_m": shifts,
        "wfjax_fitness": wfjax_fitness,
        "mujoco_fitness": [_finite(f) for f in mujoco_fitness],
        "wfjax_median": _finite(wfjax_median),
        "mujoco_median": _finite(median),
        "relative_difference": (median / wfjax_median - 1.0)
        if math.isfinite(median * wfjax_median)
        else None,
        "mujoco_crashed": [r.crashed for r in runs],
        "wfjax_crashed": [bool(t.summary["crashed"]) for t in trajectories],
        "mujoco_lost_steps": [r.lost_steps for r in runs],
        "wfjax_lost_steps": [int(t.summary["lost_steps"]) for t in trajectories],
        "path_difference_median_cm": float(np.median(gap)) if n else None,
        "path_difference_max_cm": float(gap.max()) if n else None,
        "sanity": sanity(exported, filter_tau, timestep),
    }
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        from wfjax import files, plotting

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files.write_text(out / "validation.json", json.dumps(report, indent=1) + "\n")
        plotting.save(plotting.plot_validation(reference, run, result.config), out / "validation.png")
    return Validation(report, runs, trajectories)


def describe(report: dict) -> str:
    """Lines for the command line: MuJoCo's fitness beside wfjax's, flags, settings, sanity runs."""

    def fitness(value):
        return "crash" if value is None else f"{value:.4f}"

    difference = report["relative_difference"]
    phases = len(report["start_shifts_m"])
    crashes = sum(report["mujoco_crashed"]), sum(report["wfjax_crashed"])
    wheel = 1e3 * report["wheel_tau_s"], 1e3 * report["wheel_tau_turning_s"], 1e3 * report["motor_tau_s"]
    sanity_runs = ", ".join(f"{k} {v['gap_cm']:.2f} cm" for k, v in report["sanity"].items())
    return "\n".join(
        [
            f"MuJoCo fitness {fitness(report['mujoco_median'])} against wfjax "
            f"{fitness(report['wfjax_median'])} {report['fitness_unit']}"
            + ("" if difference is None else f" ({100 * difference:+.1f}%)")
            + f", medians over {phases} starts spread over one control period (wfjax from the exported "
            f"start: {fitness(report['wfjax_fitness'][0])})",
            f"crashed: MuJoCo {crashes[0]} of {phases}, wfjax {crashes[1]}; "
            f"steps with the wall lost: MuJoCo {max(report['mujoco_lost_steps'])}, "
            f"wfjax {max(report['wfjax_lost_steps'])} (the most of any start)",
            f"path difference from the exported start: median {report['path_difference_median_cm']:.2f} cm, "
            f"max {report['path_difference_max_cm']:.2f} cm",
            f"physics step {1e3 * report['timestep_s']:g} ms ("
            + (
                f"halving it moves the path less than {report['path_tolerance_cm']:g} cm"
                if report["converged"]
                else "NOT converged"
            )
            + f"); wheel time constant {wheel[0]:.1f} ms straight, {wheel[1]:.1f} ms turning "
            f"(motor_tau {wheel[2]:g} ms)",
            f"sanity, {SANITY_SECONDS:g} s against the lagged unicycle: {sanity_runs}",
        ]
    )
