"""Configuration: frozen dataclasses that check themselves when built.

Every field is validated in ``__post_init__``; a bad value raises ``ValueError``
naming the field, the value and what is allowed. ``dataclasses.replace`` works on
every section and re-runs the checks. Units: cm, s, rad.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wfjax import _course

OBJECTIVES = ("mse", "rmse", "iae", "itae")
PRECISIONS = ("float32", "float64")
COMPOSITES = ("aca+adam",)  # an optimiser followed by gradient polishing (wfjax._tune)
ENCODING_PRESETS = {"reported": (-1, -1, -1), "eq11": (0, 0, 0)}
GA_ENCODINGS = ("digits", "real")


# --------------------------------------------------------------------------- checks
def _fail(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{name}={value!r} is invalid: must be {allowed}")


def _number(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Check a finite real number in a range; return it as float."""
    lo = "-inf" if low is None else repr(low)
    hi = "inf" if high is None else repr(high)
    allowed = (
        f"a finite number in {'(' if low_open or low is None else '['}{lo}, {hi}"
        f"{')' if high_open or high is None else ']'}"
    )
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        _fail(name, value, allowed)
    v = float(value)
    if not math.isfinite(v):
        _fail(name, value, allowed)
    if low is not None and (v < low or (low_open and v == low)):
        _fail(name, value, allowed)
    if high is not None and (v > high or (high_open and v == high)):
        _fail(name, value, allowed)
    return v


def _integer(name: str, value: Any, low: int, high: int | None = None) -> int:
    allowed = f"an integer >= {low}" + ("" if high is None else f" and <= {high}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        _fail(name, value, allowed)
    if value < low or (high is not None and value > high):
        _fail(name, value, allowed)
    return int(value)


def _choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    if value not in options:
        _fail(name, value, f"one of {options}")
    return value


def _triple(name: str, value: Any, allowed: str) -> tuple[float, float, float]:
    """Check three finite numbers; return them as a tuple of floats."""
    try:
        triple = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        triple = ()
    if len(triple) != 3 or not all(math.isfinite(v) for v in triple):
        _fail(name, value, allowed)
    return triple


def _points(name: str, value: Any, min_points: int) -> tuple[tuple[float, float], ...]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        _fail(name, value, f"a list of at least {min_points} [x, y] points in cm")
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < min_points:
        _fail(name, value, f"a list of at least {min_points} [x, y] points in cm")
    if not np.all(np.isfinite(arr)):
        _fail(name, value, "finite coordinates (no NaN or inf)")
    return tuple((float(x), float(y)) for x, y in arr)


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class CourseConfig:
    """The walls. ``preset`` is one of ``straight``, ``rectangle``, ``l_room`` (default),
    ``corridor``, or ``custom`` with ``polygon`` (a closed room) or ``polyline`` (an open
    followed wall), cm. ``extra_walls`` adds segments ``[[x1, y1], [x2, y2]]``. ``start`` is
    ``(x cm, y cm, theta rad)``; by default the robot starts on the first followed segment,
    at the setpoint distance, driving with the wall on its right.
    """

    preset: str = "l_room"
    polygon: tuple | None = None
    polyline: tuple | None = None
    extra_walls: tuple = ()
    start: tuple | None = None

    def __post_init__(self):
        _choice("course.preset", self.preset, (*_course.PRESETS, "custom"))
        if self.preset == "custom":
            if (self.polygon is None) == (self.polyline is None):
                _fail(
                    "course.polygon/course.polyline",
                    (self.polygon, self.polyline),
                    "exactly one of them given when course.preset='custom'",
                )
        elif self.polygon is not None or self.polyline is not None:
            _fail("course.preset", self.preset, "'custom' when course.polygon or course.polyline is given")
        if self.polygon is not None:
            object.__setattr__(self, "polygon", _points("course.polygon", self.polygon, 3))
            if abs(_course.signed_area(np.asarray(self.polygon))) < 1e-9:
                _fail("course.polygon", self.polygon, "a polygon with non-zero area")
        if self.polyline is not None:
            object.__setattr__(self, "polyline", _points("course.polyline", self.polyline, 2))
        extra = []
        for k, seg in enumerate(self.extra_walls):
            pts = _points(f"course.extra_walls[{k}]", seg, 2)
            if len(pts) != 2:
                _fail(f"course.extra_walls[{k}]", seg, "a segment [[x1, y1], [x2, y2]]")
            extra.append(pts)
        object.__setattr__(self, "extra_walls", tuple(extra))
        if self.start is not None:
            start = _triple("course.start", self.start, "three finite numbers (x cm, y cm, theta rad)")
            object.__setattr__(self, "start", start)
        walls = self.walls
        lengths = np.linalg.norm(walls[:, 1] - walls[:, 0], axis=-1)
        if np.any(lengths < 1e-6):
            k = int(np.argmin(lengths))
            _fail(f"course.walls[{k}]", walls[k].tolist(), "a segment of non-zero length")

    def geometry(self, distance: float = 20.0) -> _course.CourseGeometry:
        """Walls, followed wall and default start pose ``distance`` cm off the wall."""
        if self.preset != "custom":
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


@dataclass(frozen=True)
class RobotConfig:
    """The paper's differential-drive robot: ``wheel_base`` L = 10 cm, ``wheel_radius``
    R = 3.5 cm; ``body_radius`` (cm) for collisions; constant forward ``speed`` (cm/s);
    each wheel's angular speed is limited to ``max_wheel_speed`` (rad/s)."""

    wheel_base: float = 10.0
    wheel_radius: float = 3.5
    body_radius: float = 6.0
    speed: float = 20.0
    max_wheel_speed: float = 15.0

    def __post_init__(self):
        _number("robot.wheel_base", self.wheel_base, 0.0, low_open=True)
        _number("robot.wheel_radius", self.wheel_radius, 0.0, low_open=True)
        _number("robot.body_radius", self.body_radius, 0.0, low_open=True)
        _number("robot.speed", self.speed, 0.0, low_open=True)
        _number("robot.max_wheel_speed", self.max_wheel_speed, 0.0, low_open=True)
        if self.speed / self.wheel_radius > self.max_wheel_speed:
            _fail(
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
    optimiser seed sees the same realisation).
    The sensed wall distance is the shortest of the rays' ranges. The default is a fan of
    7 rays from 135 deg right-behind to straight ahead (every 22.5 deg): its shortest ray
    approximates the distance to the nearest wall on the right, so the robot rounds outer
    corners at the setpoint and sees the wall ahead at inner corners."""

    angles: tuple = tuple(np.linspace(-3 * math.pi / 4, 0.0, 7).tolist())
    max_range: float = 100.0
    noise_std: float = 0.0
    noise_seed: int = 0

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
            _fail("sensor.angles", self.angles, "a non-empty list of finite angles in [-2 pi, 2 pi] rad")
        object.__setattr__(self, "angles", angles)
        _number("sensor.max_range", self.max_range, 0.0, low_open=True)
        _number("sensor.noise_std", self.noise_std, 0.0)
        _integer("sensor.noise_seed", self.noise_seed, 0, 2**32 - 1)

    def __eq__(self, other):
        return (
            isinstance(other, SensorConfig)
            and np.array_equal(self.angles, other.angles)
            and (self.max_range, self.noise_std, self.noise_seed)
            == (other.max_range, other.noise_std, other.noise_seed)
        )

    def __hash__(self):
        return hash((tuple(self.angles.tolist()), self.max_range, self.noise_std, self.noise_seed))


@dataclass(frozen=True)
class ControllerConfig:
    """PID on ``error = sensed wall distance - setpoint`` (cm); output is the angular
    velocity command (rad/s), clamped to +-``output_limit``; the integral of the error
    (cm s) is clamped to +-``integral_limit`` (anti-windup); the derivative is low-pass
    filtered with time constant ``derivative_filter`` (s; 0 gives the raw difference)."""

    setpoint: float = 20.0
    output_limit: float = 4.0
    integral_limit: float = 20.0
    derivative_filter: float = 0.1

    def __post_init__(self):
        _number("controller.setpoint", self.setpoint, 0.0, low_open=True)
        _number("controller.output_limit", self.output_limit, 0.0, low_open=True)
        _number("controller.integral_limit", self.integral_limit, 0.0)
        _number("controller.derivative_filter", self.derivative_filter, 0.0)


@dataclass(frozen=True)
class SimulationConfig:
    """Time step ``dt`` (s) and number of ``steps``; the ``objective`` (``mse`` is the
    paper's eq. 18); penalties, in units of the objective's worst per-step cost:
    ``crash_weight`` per step left after a collision, ``stall_weight`` times the
    shortfall of progress below ``min_progress`` x speed x duration. ``precision`` is
    ``float32`` (default, about 1.4x faster on CPU) or ``float64``."""

    dt: float = 0.05
    steps: int = 800
    objective: str = "mse"
    crash_weight: float = 2.0
    stall_weight: float = 1.0
    min_progress: float = 0.5
    precision: str = "float32"

    def __post_init__(self):
        _number("simulation.dt", self.dt, 0.0, 10.0, low_open=True)
        _integer("simulation.steps", self.steps, 1, 10_000_000)
        _choice("simulation.objective", self.objective, OBJECTIVES)
        _number("simulation.crash_weight", self.crash_weight, 1.0, low_open=True)
        _number("simulation.stall_weight", self.stall_weight, 0.0)
        _number("simulation.min_progress", self.min_progress, 0.0, 1.0)
        _choice("simulation.precision", self.precision, PRECISIONS)

    @property
    def duration(self) -> float:
        """Simulated time, s."""
        return self.dt * self.steps


@dataclass(frozen=True)
class EncodingConfig:
    """Digit encoding of the gains, eq. (11): ``gain = sum_k digit_k 10^(e - k)``.

    ``preset="reported"`` (default) puts the first digit at 10^-1, the form of every gain
    the paper reports (0.y1y2y3y4y5); ``preset="eq11"`` is eq. (11) as printed (10^0,
    range 0..9.9999); ``preset="custom"`` takes ``leading_exponent`` (Kp, Ki, Kd).
    """

    preset: str = "reported"
    digits: int = 5
    leading_exponent: tuple | None = None

    def __post_init__(self):
        _choice("encoding.preset", self.preset, (*ENCODING_PRESETS, "custom"))
        _integer("encoding.digits", self.digits, 1, 9)
        if self.preset == "custom":
            le = self.leading_exponent
            if (
                le is None
                or len(le) != 3
                or not all(
                    isinstance(e, (int, np.integer)) and not isinstance(e, bool) and -9 <= e <= 9 for e in le
                )
            ):
                _fail(
                    "encoding.leading_exponent", le, "three integers in [-9, 9] when encoding.preset='custom'"
                )
            object.__setattr__(self, "leading_exponent", tuple(int(e) for e in le))
        else:
            preset_le = ENCODING_PRESETS[self.preset]
            if self.leading_exponent is not None and tuple(self.leading_exponent) != preset_le:
                _fail(
                    "encoding.leading_exponent",
                    self.leading_exponent,
                    f"{preset_le} for encoding.preset={self.preset!r} (or use preset='custom')",
                )
            object.__setattr__(self, "leading_exponent", preset_le)

    @property
    def place_values(self) -> np.ndarray:
        """(3, digits) value of one unit of each digit of each gain."""
        k = np.arange(self.digits)
        return 10.0 ** (np.asarray(self.leading_exponent)[:, None] - k[None, :])

    @property
    def upper(self) -> np.ndarray:
        """(3,) largest gain each encoding can express (all nines)."""
        return 9.0 * self.place_values.sum(axis=1)

    @property
    def lower(self) -> np.ndarray:
        """(3,) smallest gain (all zeros)."""
        return np.zeros(3)


@dataclass(frozen=True)
class ACAConfig:
    """The paper's ant colony: ``alpha`` (pheromone weight), ``beta`` (visibility
    weight), ``evaporation`` (gamma), ``q`` (Q), initial ``tau0`` and ``eta0``."""

    alpha: float = 1.0
    beta: float = 5.0
    evaporation: float = 0.1
    q: float = 0.5
    tau0: float = 1.0
    eta0: float = 1.0

    def __post_init__(self):
        _number("aca.alpha", self.alpha, 0.0, 100.0)
        _number("aca.beta", self.beta, 0.0, 100.0)
        _number("aca.evaporation", self.evaporation, 0.0, 1.0, high_open=True)
        _number("aca.q", self.q, 0.0, low_open=True)
        _number("aca.tau0", self.tau0, 0.0, low_open=True)
        _number("aca.eta0", self.eta0, 0.0, low_open=True)


@dataclass(frozen=True)
class GAConfig:
    """Genetic algorithm baseline: ``tournament_size``, ``crossover_rate`` (probability a
    pair is recombined; uniform crossover over genes), ``mutation_rate`` (per gene),
    ``elitism`` (best kept unchanged), ``encoding`` ``digits`` (15-digit chromosome, the
    ACA's search space) or ``real`` (three reals in the gain bounds, Gaussian mutation of
    ``mutation_scale`` x the bound width)."""

    tournament_size: int = 3
    crossover_rate: float = 0.8
    mutation_rate: float = 0.05
    elitism: int = 2
    encoding: str = "digits"
    mutation_scale: float = 0.1

    def __post_init__(self):
        _integer("ga.tournament_size", self.tournament_size, 1)
        _number("ga.crossover_rate", self.crossover_rate, 0.0, 1.0)
        _number("ga.mutation_rate", self.mutation_rate, 0.0, 1.0)
        _integer("ga.elitism", self.elitism, 0)
        _choice("ga.encoding", self.encoding, GA_ENCODINGS)
        _number("ga.mutation_scale", self.mutation_scale, 0.0, low_open=True)


@dataclass(frozen=True)
class ACORConfig:
    """ACOR (Socha and Dorigo 2008): ``archive_size`` k, locality ``q``, spread ``xi``, and
    whether the guiding solution is picked per ``ant`` (default) or per ``dimension``."""

    archive_size: int = 50
    q: float = 1e-4
    xi: float = 0.85
    guide: str = "ant"

    def __post_init__(self):
        _integer("acor.archive_size", self.archive_size, 2)
        _number("acor.q", self.q, 0.0, low_open=True)
        _number("acor.xi", self.xi, 0.0, low_open=True)
        _choice("acor.guide", self.guide, ("ant", "dimension"))


@dataclass(frozen=True)
class AdamConfig:
    """Projected gradient descent with optax's Adam: ``learning_rate`` (gain units per step),
    ``schedule`` (``constant``, ``cosine`` or ``exponential``, over the run), ``start``
    (Kp, Ki, Kd; default the centre of the bounds), and ``steps``, the polishing steps that
    ``aca+adam`` adds after the ACA (``adam`` alone runs ``generations`` steps)."""

    learning_rate: float = 0.01
    schedule: str = "cosine"
    start: tuple | None = None
    steps: int = 100

    def __post_init__(self):
        _number("adam.learning_rate", self.learning_rate, 0.0, low_open=True)
        _choice("adam.schedule", self.schedule, ("constant", "cosine", "exponential"))
        _integer("adam.steps", self.steps, 1)
        if self.start is not None:
            object.__setattr__(
                self, "start", _triple("adam.start", self.start, "three finite gains (Kp, Ki, Kd)")
            )


@dataclass(frozen=True)
class RobustConfig:
    """Robust tuning: score every candidate on ``samples`` scenarios (0: off, the nominal
    course only) and aggregate them by ``aggregate``: ``mean``, ``worst`` (the largest) or
    ``cvar`` (the mean of the worst ``cvar_alpha`` fraction). Scenario s drives course
    ``courses[s % len(courses)]`` (preset names; default: the configured course) from its
    default start moved uniformly by up to ``start_jitter`` (dx cm, dy cm, dtheta rad), at
    the robot's speed times a uniform factor in [1 - ``speed_jitter``, 1 + ``speed_jitter``],
    with its own sensor-noise draw when ``sensor.noise_std`` > 0. Scenarios are drawn from
    ``seed`` when the configuration is used, the same for every candidate."""

    samples: int = 0
    courses: tuple = ()
    start_jitter: tuple = (0.0, 0.0, 0.0)
    speed_jitter: float = 0.0
    aggregate: str = "mean"
    cvar_alpha: float = 0.2
    seed: int = 0

    def __post_init__(self):
        _integer("robust.samples", self.samples, 0, 4096)
        courses = tuple(self.courses)
        for k, name in enumerate(courses):
            _choice(f"robust.courses[{k}]", name, _course.PRESETS)
        object.__setattr__(self, "courses", courses)
        allowed = "three finite numbers >= 0 (dx cm, dy cm, dtheta rad)"
        jitter = _triple("robust.start_jitter", self.start_jitter, allowed)
        if min(jitter) < 0:
            _fail("robust.start_jitter", self.start_jitter, allowed)
        object.__setattr__(self, "start_jitter", jitter)
        _number("robust.speed_jitter", self.speed_jitter, 0.0, 1.0, high_open=True)
        _choice("robust.aggregate", self.aggregate, ("mean", "worst", "cvar"))
        _number("robust.cvar_alpha", self.cvar_alpha, 0.0, 1.0, low_open=True)
        _integer("robust.seed", self.seed, 0, 2**32 - 1)


# --------------------------------------------------------------------------- top level
_SECTIONS = {
    "course": CourseConfig,
    "robot": RobotConfig,
    "sensor": SensorConfig,
    "controller": ControllerConfig,
    "simulation": SimulationConfig,
    "encoding": EncodingConfig,
    "aca": ACAConfig,
    "ga": GAConfig,
    "acor": ACORConfig,
    "adam": AdamConfig,
    "robust": RobustConfig,
}


@dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run needs. Top-level fields: ``optimizer`` (``aca``, ``ga``, ``acor``,
    ``adam`` or ``aca+adam``),
    ``seed``, ``population`` (ants or individuals per generation), ``generations``,
    ``chunk`` (generations per compiled call, for progress; does not change results)."""

    optimizer: str = "aca"
    seed: int = 0
    population: int = 50
    generations: int = 300
    chunk: int = 50
    course: CourseConfig = field(default_factory=CourseConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    encoding: EncodingConfig = field(default_factory=EncodingConfig)
    aca: ACAConfig = field(default_factory=ACAConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    acor: ACORConfig = field(default_factory=ACORConfig)
    adam: AdamConfig = field(default_factory=AdamConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)

    def __post_init__(self):
        from wfjax.optimizers import registered

        _choice("optimizer", self.optimizer, (*registered(), *COMPOSITES))
        _integer("seed", self.seed, 0, 2**32 - 1)
        _integer("population", self.population, 2, 10_000_000)
        _integer("generations", self.generations, 1, 10_000_000)
        _integer("chunk", self.chunk, 1)
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                _fail(name, getattr(self, name), f"a {cls.__name__}")
        if self.ga.elitism >= self.population:
            _fail("ga.elitism", self.ga.elitism, f"< population = {self.population}")
        if self.ga.tournament_size > self.population:
            _fail("ga.tournament_size", self.ga.tournament_size, f"<= population = {self.population}")
        self._check_start()

    def _check_start(self) -> None:
        geo = self.geometry
        pose = geo.start
        clearance = float(_course.point_segment_distance(pose[None, :2], geo.walls).min())
        if clearance <= self.robot.body_radius:
            _fail(
                "course.start",
                tuple(pose.tolist()),
                f"a pose farther than robot.body_radius = {self.robot.body_radius} cm from every "
                f"wall (it is {clearance:.3g} cm from the nearest)",
            )
        if geo.closed:
            verts = geo.walls[geo.followed, 0, :]
            if not _course.point_in_polygon(pose[:2], verts):
                _fail("course.start", tuple(pose.tolist()), "a pose inside the room")

    @property
    def geometry(self) -> _course.CourseGeometry:
        """The course's walls, followed wall and start pose (setpoint distance off the wall)."""
        return self.course.geometry(self.controller.setpoint)

    @property
    def gain_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower (3,), upper (3,)) gain bounds of the search space."""
        return self.encoding.lower, self.encoding.upper

    def to_dict(self) -> dict:
        """Plain dict (TOML/JSON-able)."""
        return _to_plain(self)

    @classmethod
    def from_dict(cls, data: dict) -> TuneConfig:
        """Build from a nested dict, rejecting unknown keys with a did-you-mean."""
        return _from_dict(cls, data, "")


def _to_plain(obj):
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            value = _to_plain(getattr(obj, f.name))
            if value is not None:
                out[f.name] = value
        return out
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


def _from_dict(cls, data: Any, prefix: str):
    if not isinstance(data, dict):
        _fail(prefix.rstrip(".") or "config", data, "a table")
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            close = difflib.get_close_matches(key, list(names), n=1)
            hint = f"; did you mean '{prefix}{close[0]}'?" if close else ""
            raise ValueError(f"unknown key '{prefix}{key}'{hint} (known: {', '.join(names)})")
        if cls is TuneConfig and key in _SECTIONS:
            kwargs[key] = _from_dict(_SECTIONS[key], value, f"{key}.")
        else:
            kwargs[key] = _to_tuple(value)
    return cls(**kwargs)


def _to_tuple(value):
    if isinstance(value, list):
        return tuple(_to_tuple(v) for v in value)
    return value


def load_config(path: str | Path) -> TuneConfig:
    """Read a TOML file mirroring ``TuneConfig``: top-level fields at the top, each section
    a table (``[aca]``, ``[course]``, ...). Omitted keys keep their defaults.

    Raises:
        FileNotFoundError: no such file.
        ValueError: TOML syntax error (with its line), unknown key, or invalid value.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: TOML syntax error: {err}") from None
    return TuneConfig.from_dict(data)
