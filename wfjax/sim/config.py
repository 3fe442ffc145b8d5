"""Configuration sections of the simulator: course, robot, sensor, controller, simulation.

Frozen dataclasses that check themselves when built (``wfjax.checks``); units cm, s, rad.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from wfjax.checks import choice, fail, integer, number, points, triple
from wfjax.sim import course as _course

OBJECTIVES = ("mse", "rmse", "iae", "itae")
PRECISIONS = ("float32", "float64")
INTEGRATORS = ("exact", "euler")


@dataclass(frozen=True)
class CourseConfig:
    """The walls. ``preset`` is one of ``straight``, ``rectangle``, ``l_room`` (default),
    ``corridor``, ``custom`` with ``polygon`` (a closed room) or ``polyline`` (an open
    followed wall), cm, or ``map``: the walls of a ROS map_server occupancy map, the YAML
    file ``map`` (``wfjax.sim.occupancy``; giving ``map`` sets ``preset = "map"``; a relative
    path in a config file is relative to that file), simplified with a tolerance of
    ``map_tolerance`` cm (default: half a cell), with ``start`` required and the followed wall
    the boundary nearest to it. ``extra_walls`` adds segments ``[[x1, y1], [x2, y2]]``.
    ``start`` is ``(x cm, y cm, theta rad)``; by default the robot starts on the first
    followed segment, at the setpoint distance, driving with the wall on its right.
    """

    preset: str = "l_room"
    polygon: tuple | None = None
    polyline: tuple | None = None
    extra_walls: tuple = ()
    start: tuple | None = None
    map: str | None = None
    map_tolerance: float | None = None

    def __post_init__(self):
        choice("course.preset", self.preset, (*_course.PRESETS, "custom", "map"))
        self._check_map()
        if self.preset == "custom":
            if (self.polygon is None) == (self.polyline is None):
                fail(
                    "course.polygon/course.polyline",
                    (self.polygon, self.polyline),
                    "exactly one of them given when course.preset='custom'",
                )
        elif self.polygon is not None or self.polyline is not None:
            fail("course.preset", self.preset, "'custom' when course.polygon or course.polyline is given")
        if self.polygon is not None:
            object.__setattr__(self, "polygon", points("course.polygon", self.polygon, 3))
            _simple_path("course.polygon", self.polygon, closed=True)
            if abs(_course.signed_area(np.asarray(self.polygon))) < 1e-9:
                fail("course.polygon", self.polygon, "a polygon with non-zero area")
        if self.polyline is not None:
            object.__setattr__(self, "polyline", points("course.polyline", self.polyline, 2))
            _simple_path("course.polyline", self.polyline, closed=False)
        extra = []
        if not isinstance(self.extra_walls, (list, tuple)):
            fail("course.extra_walls", self.extra_walls, "a list of segments [[x1, y1], [x2, y2]]")
        for k, seg in enumerate(self.extra_walls):
            pts = points(f"course.extra_walls[{k}]", seg, 2)
            if len(pts) != 2:
                fail(f"course.extra_walls[{k}]", seg, "a segment [[x1, y1], [x2, y2]]")
            extra.append(pts)
        object.__setattr__(self, "extra_walls", tuple(extra))
        if self.start is not None:
            start = triple("course.start", self.start, "three finite numbers (x cm, y cm, theta rad)")
            object.__setattr__(self, "start", start)
        walls = self.walls
        lengths = np.linalg.norm(walls[:, 1] - walls[:, 0], axis=-1)
        if np.any(lengths < 1e-6):
            k = int(np.argmin(lengths))
            fail(f"course.walls[{k}]", walls[k].tolist(), "a segment of non-zero length")

    def _check_map(self) -> None:
        if self.map is None:
            if self.preset == "map":
                fail("course.map", None, "a map_server YAML file when course.preset='map'")
            if self.map_tolerance is not None:
                fail("course.map_tolerance", self.map_tolerance, "left out unless course.map is given")
            return
        if self.preset not in ("l_room", "map"):  # l_room: the default, i.e. not chosen
            fail("course.preset", self.preset, "'map' (or left out) when course.map is given")
        if self.polygon is not None or self.polyline is not None:
            fail("course.map", self.map, "left out when course.polygon or course.polyline is given")
        if not isinstance(self.map, (str, os.PathLike)):
            fail("course.map", self.map, "the path of a map_server YAML file")
        if self.start is None:
            fail("course.start", None, "given (x cm, y cm, theta rad in the map's frame) with course.map")
        if self.map_tolerance is not None:
            number("course.map_tolerance", self.map_tolerance, 0.0)
        object.__setattr__(self, "preset", "map")
        object.__setattr__(self, "map", os.path.abspath(os.fspath(self.map)))
        start = triple("course.start", self.start, "three finite numbers (x cm, y cm, theta rad)")
        from wfjax.sim import occupancy

        occupancy.map_course(self.map, start, self.map_tolerance)  # reads and checks it now

    def geometry(self, distance: float = 20.0) -> _course.CourseGeometry:
        """Walls, followed wall and default start pose ``distance`` cm off the wall."""
        if self.preset == "map":
            from wfjax.sim import occupancy

            geo = occupancy.map_course(self.map, self.start, self.map_tolerance)[1]
        elif self.preset != "custom":
            geo = _course.preset_geometry(self.preset, distance)
        elif self.polygon is not None:
            geo = _course.room_geometry(self.polygon, distance)
        else:
            geo = _course.wall_geometry(self.polyline, distance)
        if self.extra_walls:
            geo = geo._replace(walls=np.concatenate([geo.walls, np.asarray(self.extra_walls)]))
        if self.start is not None:
            geo = geo._replace(start=np.asarray(self.start, dtype=np.float64))
        return geo

    @property
    def walls(self) -> np.ndarray:
        """(num_walls, 2, 2) wall segments, cm."""
        return self.geometry().walls


def _crossing_pairs(a, b, c, d) -> np.ndarray:
    """Per pair of segments ab and cd ((P, 2) arrays each), whether they share a point
    (touching included), vectorised (tests/reference.py has the scalar form)."""

    def orient(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    def on(p, q, r):  # r on segment pq, given collinear
        return np.all((np.minimum(p, q) <= r) & (r <= np.maximum(p, q)), axis=1)

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    touch = (
        ((o1 == 0) & on(a, b, c))
        | ((o2 == 0) & on(a, b, d))
        | ((o3 == 0) & on(c, d, a))
        | ((o4 == 0) & on(c, d, b))
    )
    return ((o1 != o2) & (o3 != o4)) | touch


_PAIRS_PER_CHUNK = 1 << 22  # candidate pairs tested at once (a few tens of MB)


def _simple_path(name: str, pts, closed: bool) -> None:
    """Reject a repeated vertex and edges that cross or touch (other than neighbours at their
    shared vertex): a pentagram is not a room. A sweep over the edges sorted by their left
    end: only pairs whose x ranges overlap are tested, vectorised (a 10,000-vertex room takes
    a fraction of a second; the pure Python pair loop took minutes)."""
    arr = np.asarray(pts, dtype=np.float64)
    _, first, inverse = np.unique(arr, axis=0, return_index=True, return_inverse=True)
    earliest = first[inverse.reshape(-1)]  # per vertex, the first vertex equal to it
    repeats = np.flatnonzero(earliest != np.arange(len(arr)))
    if len(repeats):
        k, j = int(repeats[0]), int(earliest[repeats[0]])
        fail(name, pts, f"distinct vertices (vertex {k} repeats vertex {j}: {arr[k].tolist()})")
    starts = arr if closed else arr[:-1]
    ends = np.roll(arr, -1, axis=0) if closed else arr[1:]
    m = len(starts)
    low, high = np.minimum(starts, ends), np.maximum(starts, ends)
    order = np.argsort(low[:, 0], kind="stable")
    # for the edge at sorted position p, the later ones whose left end is left of its right end
    reach = np.searchsorted(low[order, 0], high[order, 0], side="right")
    counts = np.maximum(reach - np.arange(m) - 1, 0)
    found = []
    position = 0
    while position < m:
        stop = position + 1
        total = counts[position]
        while stop < m and total + counts[stop] <= _PAIRS_PER_CHUNK:
            total += counts[stop]
            stop += 1
        rows = np.repeat(np.arange(position, stop), counts[position:stop])
        offsets = np.arange(len(rows)) - np.repeat(
            np.cumsum(counts[position:stop]) - counts[position:stop], counts[position:stop]
        )
        e, f = order[rows], order[rows + 1 + offsets]
        e, f = np.minimum(e, f), np.maximum(e, f)
        keep = np.all((low[e] <= high[f]) & (low[f] <= high[e]), axis=1)
        keep &= (f != e + 1) & ~(closed & (e == 0) & (f == m - 1))
        e, f = e[keep], f[keep]
        crossing = _crossing_pairs(starts[e], ends[e], starts[f], ends[f])
        found.extend(zip(e[crossing].tolist(), f[crossing].tolist(), strict=True))
        position = stop
    if found:
        e, f = min(found)
        fail(name, pts, f"a simple {'polygon' if closed else 'polyline'} (edges {e} and {f} cross)")


@dataclass(frozen=True)
class RobotConfig:
    """The paper's differential-drive robot: ``wheel_base`` L = 10 cm, ``wheel_radius``
    R = 3.5 cm; ``body_radius`` (cm), the collision disc, which should contain the wheels
    (``wheel_reach``: their rims reach hypot(L / 2, R) = 6.10 cm from the centre; default 6.5;
    a smaller one is accepted, so that older results load, and every result says so in its
    diagnostics); constant forward ``speed`` (cm/s);
    each wheel's angular speed is limited to ``max_wheel_speed`` (rad/s) and follows its
    command with a first-order lag of time constant ``motor_tau`` (s; 0 = ideal wheels).
    The default 0.05 s is the speed response of a small geared DC motor under its driver's
    speed loop (tens of ms). At the defaults the wheel limit never binds: the fastest wheel
    command is (speed + output_limit wheel_base / 2) / wheel_radius = 11.4 rad/s < 15.
    ``wheel_radius_mismatch`` m (default 0) is a plant property: the real right wheel's radius
    is wheel_radius (1 + m / 2), the left's wheel_radius (1 - m / 2), while the controller
    maps its command to wheel speeds with wheel_radius; such a robot drifts to the side of the
    smaller wheel (``robust.wheel_radius_jitter`` varies it)."""

    wheel_base: float = 10.0
    wheel_radius: float = 3.5
    body_radius: float = 6.5
    speed: float = 20.0
    max_wheel_speed: float = 15.0
    motor_tau: float = 0.05
    wheel_radius_mismatch: float = 0.0

    @property
    def wheel_reach(self) -> float:
        """How far the wheels' rims reach from the centre, cm: hypot(wheel_base / 2, wheel_radius)."""
        return math.hypot(0.5 * self.wheel_base, self.wheel_radius)

    def __post_init__(self):
        number("robot.wheel_base", self.wheel_base, 0.0, low_open=True)
        number("robot.wheel_radius", self.wheel_radius, 0.0, low_open=True)
        number("robot.body_radius", self.body_radius, 0.0, low_open=True)
        number("robot.speed", self.speed, 0.0, low_open=True)
        number("robot.max_wheel_speed", self.max_wheel_speed, 0.0, low_open=True)
        number("robot.motor_tau", self.motor_tau, 0.0, 10.0)
        number("robot.wheel_radius_mismatch", self.wheel_radius_mismatch, -0.5, 0.5)
        if self.speed / self.wheel_radius > self.max_wheel_speed:
            fail(
                "robot.max_wheel_speed",
                self.max_wheel_speed,
                f">= robot.speed / robot.wheel_radius = {self.speed / self.wheel_radius:.4g} rad/s "
                "so that the robot can drive straight at its speed",
            )


@dataclass(frozen=True)
class SensorConfig:
    """Ray-cast range sensor: mount ``angles`` (rad, relative to the heading; negative is
    to the right), ``max_range`` (cm, returned on a miss), Gaussian ``noise_std`` (cm)
    drawn from ``noise_seed`` (the noise is part of the scenario: every candidate and every
    optimiser seed sees the same realisation). ``origin`` (x forward, y left; cm in the robot
    frame, default the axle midpoint (0, 0)) is where every ray starts: the ranges, and so
    ``controller.setpoint``, are measured from there.
    The sensed wall distance is the shortest of the rays' ranges. The default is a fan of
    7 rays from 135 deg right-behind to straight ahead (every 22.5 deg): its shortest ray
    approximates the distance to the nearest wall on the right, so the robot rounds outer
    corners at the setpoint and sees the wall ahead at inner corners."""

    angles: tuple = tuple(np.linspace(-3 * math.pi / 4, 0.0, 7).tolist())
    max_range: float = 100.0
    noise_std: float = 0.0
    noise_seed: int = 0
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        try:
            angles = np.atleast_1d(np.asarray(self.angles, dtype=np.float64))
        except (TypeError, ValueError):
            angles = np.array([np.nan])
        if (
            angles.ndim != 1
            or angles.size == 0
            or not np.all(np.isfinite(angles))
            or np.any(np.abs(angles) > 2 * math.pi)
        ):
            fail("sensor.angles", self.angles, "a non-empty list of finite angles in [-2 pi, 2 pi] rad")
        # A tuple, not an array: the section is frozen and hashed (compiled programs are cached on it).
        object.__setattr__(self, "angles", tuple(float(a) for a in angles))
        number("sensor.max_range", self.max_range, 0.0, low_open=True)
        number("sensor.noise_std", self.noise_std, 0.0)
        integer("sensor.noise_seed", self.noise_seed, 0, 2**32 - 1)
        try:
            origin = tuple(float(v) for v in self.origin)
        except (TypeError, ValueError):
            origin = ()
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            fail("sensor.origin", self.origin, "two finite numbers [x, y] (cm in the robot frame)")
        object.__setattr__(self, "origin", origin)


@dataclass(frozen=True)
class ControllerConfig:
    """PID on ``error = sensed wall distance - setpoint`` (cm); output is the angular
    velocity command (rad/s), clamped to +-``output_limit``; the integral of the error
    (cm s) is clamped to +-``integral_limit`` (anti-windup); the derivative is low-pass
    filtered with time constant ``derivative_filter`` (s; 0 gives the raw difference).
    ``latency`` (s, whole control periods, default 0): the command applied at tick k is
    computed from the range sensed ``latency`` earlier (a sensing, transport and compute
    delay); the readings before the start equal the first one. The error that is scored is
    the one sensed at tick k."""

    setpoint: float = 20.0
    output_limit: float = 4.0
    integral_limit: float = 20.0
    derivative_filter: float = 0.1
    latency: float = 0.0

    def __post_init__(self):
        number("controller.setpoint", self.setpoint, 0.0, low_open=True)
        number("controller.output_limit", self.output_limit, 0.0, low_open=True)
        number("controller.integral_limit", self.integral_limit, 0.0)
        number("controller.derivative_filter", self.derivative_filter, 0.0)
        number("controller.latency", self.latency, 0.0, 10.0)

    def check(self, cfg) -> None:
        """``latency`` must be whole control periods (``latency_periods``)."""
        latency_periods(self.latency, cfg.simulation.dt)


MAX_LATENCY_PERIODS = 100


def latency_periods(latency: float, dt: float) -> int:
    """``latency`` (s) as whole control periods of ``dt`` s; ValueError if it is not one."""
    periods = round(latency / dt)
    if abs(periods * dt - latency) > 1e-9 * max(dt, latency) or periods > MAX_LATENCY_PERIODS:
        fail(
            "controller.latency",
            latency,
            f"a whole number of control periods (simulation.dt = {dt} s), at most {MAX_LATENCY_PERIODS}",
        )
    return periods


@dataclass(frozen=True)
class SimulationConfig:
    """Time step ``dt`` (s) and number of ``steps``; the ``objective`` (``mse`` is the
    paper's eq. 18); penalties, in units of the objective's worst per-step cost:
    ``crash_weight`` per step left after a collision, ``stall_weight`` times the
    shortfall of progress below ``min_progress`` x speed x duration. ``precision`` is
    ``float32`` (default, about 1.4x faster on CPU) or ``float64``.

    The controller runs every ``dt`` (the control period); between ticks its command is held
    and the plant is integrated over ``substeps`` sub-steps (at least; more are added so that
    no sub-step moves the robot farther than half its body radius, which keeps it from
    passing through a wall at any ``dt``). ``integrator = "exact"`` (default) advances each
    sub-step along the unicycle's exact arc; ``"euler"`` is the paper's forward-Euler
    step (the paper's eq. 2 as printed), kept to reproduce and compare its numbers.

    ``effort_weight`` (cm^2 per (rad/s)^2, default 2) adds ``effort_weight * u^2`` per step
    for the turn command u: without it the MSE rewards gains that saturate and wobble along
    every wall (benchmarks/landscape.py); 0 gives the paper's eq. (18) alone."""

    dt: float = 0.05
    steps: int = 800
    objective: str = "mse"
    crash_weight: float = 2.0
    stall_weight: float = 1.0
    min_progress: float = 0.5
    precision: str = "float32"
    integrator: str = "exact"
    substeps: int = 1
    effort_weight: float = 2.0

    def __post_init__(self):
        number("simulation.dt", self.dt, 0.0, 10.0, low_open=True)
        integer("simulation.steps", self.steps, 1, 10_000_000)
        choice("simulation.objective", self.objective, OBJECTIVES)
        number("simulation.crash_weight", self.crash_weight, 1.0, low_open=True)
        number("simulation.stall_weight", self.stall_weight, 0.0)
        number("simulation.min_progress", self.min_progress, 0.0, 1.0)
        choice("simulation.precision", self.precision, PRECISIONS)
        choice("simulation.integrator", self.integrator, INTEGRATORS)
        integer("simulation.substeps", self.substeps, 1, 1000)
        number("simulation.effort_weight", self.effort_weight, 0.0, 1e6)

    @property
    def duration(self) -> float:
        """Simulated time, s."""
        return self.dt * self.steps
