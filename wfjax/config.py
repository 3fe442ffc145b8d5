"""``TuneConfig``: the whole configuration of a run, and its TOML and dict forms.

It is assembled from sections that live beside their code: the simulator's
(``wfjax.sim.config``), the search space (``wfjax.optimizers.encoding``), one per registered
optimiser (``wfjax.optimizers.*``, a field of the optimiser's name), robust tuning
(``wfjax.robust``) and stability requirements (``wfjax.margins``). Every section checks
itself when built (``wfjax.checks``); a bad value raises ``ValueError`` naming the field, the
value and what is allowed, and
``dataclasses.replace`` re-runs the checks. Units: cm, s, rad.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from dataclasses import field
from pathlib import Path
from typing import Any

import numpy as np

from wfjax import files, optimizers
from wfjax.checks import fail, integer
from wfjax.margins import RequirementsConfig
from wfjax.optimizers.encoding import EncodingConfig
from wfjax.robust import RobustConfig
from wfjax.sim import course as _course
from wfjax.sim.config import ControllerConfig, CourseConfig, RobotConfig, SensorConfig, SimulationConfig

SECTIONS: dict[str, type] = {
    "course": CourseConfig,
    "robot": RobotConfig,
    "sensor": SensorConfig,
    "controller": ControllerConfig,
    "simulation": SimulationConfig,
    "encoding": EncodingConfig,
    **optimizers.sections(),
    "robust": RobustConfig,
    "requirements": RequirementsConfig,
}
"""Section name -> its dataclass; each is a field of ``TuneConfig``."""


class _TuneConfigMethods:
    """Checks and views of ``TuneConfig`` (its fields are made from ``SECTIONS`` below)."""

    def __post_init__(self):
        used = optimizers.stages(self.optimizer)
        unused = set(optimizers.sections()) - set(used)
        integer("seed", self.seed, 0, 2**32 - 1)
        integer("population", self.population, 2, 10_000_000)
        integer("generations", self.generations, 1, 10_000_000)
        integer("chunk", self.chunk, 1)
        for name, cls in SECTIONS.items():
            section = getattr(self, name)
            if not isinstance(section, cls):
                fail(name, section, f"a {cls.__name__}")
            # checks against the rest of the configuration; an optimiser's only when it runs
            # (the GA's elitism need not fit the population of an ACA run)
            if hasattr(section, "check") and name not in unused:
                section.check(self)
        self._check_sensor_sees_setpoint()
        self._check_precision_range()
        self._check_start()

    def _check_sensor_sees_setpoint(self) -> None:
        if self.controller.setpoint >= self.sensor.max_range:
            fail(
                "controller.setpoint",
                self.controller.setpoint,
                f"below sensor.max_range = {self.sensor.max_range} cm (the sensor cannot see a wall there)",
            )

    def _check_precision_range(self) -> None:
        """Every number the rollout squares or multiplies must stay finite in the precision."""
        if self.simulation.precision != "float32":
            return
        limit = float(np.finfo(np.float32).max) / 1e3  # headroom for the sums over steps
        scale = max(self.sensor.max_range, self.controller.setpoint)
        coordinate = float(np.abs(self.course.walls).max())
        checks = (
            ("sensor.max_range", self.sensor.max_range, scale * scale * 1e3),
            (
                "simulation.crash_weight",
                self.simulation.crash_weight,
                scale * scale * self.simulation.crash_weight,
            ),
            (
                "simulation.stall_weight",
                self.simulation.stall_weight,
                scale * scale * self.simulation.stall_weight,
            ),
            (
                "robot.speed",
                self.robot.speed,
                (self.robot.speed * self.simulation.dt * self.simulation.steps) ** 2,
            ),
            ("course.walls", f"coordinates up to {coordinate:.3g} cm", coordinate * coordinate * 4.0),
            ("controller.output_limit", self.controller.output_limit, self.controller.output_limit**2 * 1e3),
        )
        for name, value, size in checks:
            if not np.isfinite(size) or size > limit:
                fail(
                    name,
                    value,
                    f"small enough for float32 (a product of it reaches {size:.3g}, past {limit:.3g}); "
                    "use simulation.precision = 'float64' or a smaller value",
                )

    def _check_start(self) -> None:
        geo = self.geometry
        pose = geo.start
        clearance = float(_course.point_segment_distance(pose[None, :2], geo.walls).min())
        if clearance <= self.robot.body_radius:
            fail(
                "course.start",
                tuple(pose.tolist()),
                f"a pose farther than robot.body_radius = {self.robot.body_radius} cm from every "
                f"wall (it is {clearance:.3g} cm from the nearest)",
            )
        if geo.closed and self.course.map is None:  # a map's start is checked on the map
            verts = geo.walls[geo.followed, 0, :]
            if not _course.point_in_polygon(pose[:2], verts):
                fail("course.start", tuple(pose.tolist()), "a pose inside the room")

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


TuneConfig = dataclasses.make_dataclass(
    "TuneConfig",
    [
        ("optimizer", str, field(default="aca")),
        ("seed", int, field(default=0)),
        ("population", int, field(default=50)),
        ("generations", int, field(default=300)),
        ("chunk", int, field(default=50)),
        *((name, cls, field(default_factory=cls)) for name, cls in SECTIONS.items()),
    ],
    bases=(_TuneConfigMethods,),
    frozen=True,
)
TuneConfig.__module__ = __name__  # make_dataclass's module= is Python 3.12+
optimizers.base.seal(__name__)  # a section registered now would have no field
TuneConfig.__doc__ = f"""Everything a tuning run needs (a frozen dataclass).

Top-level fields: ``optimizer`` (one of {optimizers.registered()} or a chain such as
``aca+adam``), ``seed``, ``population`` (ants or individuals per generation),
``generations``, ``chunk`` (generations per call of the compiled program, for progress; one
program runs calls of any length up to it, the shorter last one too; does not change
results). Sections, each a field of the same name: {", ".join(SECTIONS)}.
"""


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
        fail(prefix.rstrip(".") or "config", data, "a table")
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            close = difflib.get_close_matches(key, list(names), n=1)
            hint = f"; did you mean '{prefix}{close[0]}'?" if close else ""
            raise ValueError(f"unknown key '{prefix}{key}'{hint} (known: {', '.join(names)})")
        if cls is TuneConfig and key in SECTIONS:
            kwargs[key] = _from_dict(SECTIONS[key], value, f"{key}.")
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
    text = files.read_text(path, "config file").removeprefix("\ufeff")  # editors write a BOM
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: TOML syntax error: {err}") from None
    try:
        return TuneConfig.from_dict(resolve_paths(data, Path(path).resolve().parent))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def resolve_paths(data: dict, folder: Path) -> dict:
    """A config dict with its relative file paths (``course.map``) made relative to ``folder``
    (the config file's), so that a file named in a config is found wherever it is run from."""
    course = data.get("course")
    if isinstance(course, dict) and isinstance(course.get("map"), str):
        data = {**data, "course": {**course, "map": str(Path(folder) / Path(course["map"]).expanduser())}}
    return data
