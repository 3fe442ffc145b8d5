"""Robust tuning: every candidate scored on a batch of scenarios in one vmapped call.

A scenario is a full simulator configuration (course, start pose, speed, noise draw).
Their ``SimParams`` are stacked along a leading axis (walls padded to the largest course
with zero-length walls far away, which no ray hits and no robot nears), and the fitness
of a candidate is the aggregate over scenarios: ``mean``, ``worst`` or ``cvar``. The
objective that scores them is ``wfjax.objective``; this module knows scenarios only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import sim
from wfjax.checks import choice, fail, integer, number, triple
from wfjax.sim import course as _course

_FAR = 1e6  # cm: where padding walls sit
_WALL_FIELDS = ("wall_start", "wall_vec", "wall_inv_len2", "followed", "wall_arc", "wall_len")
AGGREGATES = ("mean", "worst", "cvar")


@dataclass(frozen=True)
class RobustConfig:
    """Robust tuning: score every candidate on ``samples`` scenarios (0: off, the nominal
    course only) and aggregate them by ``aggregate``: ``mean``, ``worst`` (the largest) or
    ``cvar`` (the mean of the worst ``cvar_alpha`` fraction). Scenario s drives course
    ``courses[s % len(courses)]`` (preset names; default: the configured course) from its
    default start moved uniformly by up to ``start_jitter`` (dx cm, dy cm, dtheta rad), at
    the robot's speed times a uniform factor in [1 - ``speed_jitter``, 1 + ``speed_jitter``],
    with its own sensor-noise draw when ``sensor.noise_std`` > 0. Scenarios are drawn from
    ``seed`` when the configuration is used, the same for every candidate.

    The robot itself can vary too (uncertainty of the robot you tune for): each scenario's
    ``robot.motor_tau`` times a uniform factor in [1 - ``motor_tau_jitter``, 1 +
    ``motor_tau_jitter``], ``robot.wheel_base`` likewise by ``wheel_base_jitter``, and
    ``sensor.origin`` moved uniformly by up to ``origin_jitter`` (dx cm, dy cm); drawn from a
    stream of their own, so turning them on leaves the start and speed draws as they were.
    ``wheel_radius_jitter`` j draws each scenario's ``robot.wheel_radius_mismatch`` uniformly
    in [-j, j] (the right wheel larger by up to j x wheel_radius, or the left), from a third
    stream; ``latency_jitter`` (s, whole control periods) adds to each scenario's
    ``controller.latency`` a whole number of periods drawn uniformly from 0 to it, from a
    fourth.
    ``preset = "robot"`` is one line for a robot you have not measured closely: ``PRESETS``
    fills each of these fields (and ``samples``) that is left at its default."""

    samples: int = 0
    courses: tuple = ()
    start_jitter: tuple = (0.0, 0.0, 0.0)
    speed_jitter: float = 0.0
    aggregate: str = "mean"
    cvar_alpha: float = 0.2
    seed: int = 0
    motor_tau_jitter: float = 0.0
    wheel_base_jitter: float = 0.0
    origin_jitter: tuple = (0.0, 0.0)
    wheel_radius_jitter: float = 0.0
    latency_jitter: float = 0.0
    preset: str = "none"

    def __post_init__(self):
        choice("robust.preset", self.preset, tuple(PRESETS))
        for name, value in PRESETS[self.preset].items():
            if getattr(self, name) == getattr(RobustConfig, name):
                object.__setattr__(self, name, value)
        integer("robust.samples", self.samples, 0, 4096)
        if isinstance(self.courses, str) or not isinstance(self.courses, (list, tuple)):
            fail("robust.courses", self.courses, f"a list of course presets from {_course.PRESETS}")
        courses = tuple(self.courses)
        for k, name in enumerate(courses):
            choice(f"robust.courses[{k}]", name, _course.PRESETS)
        object.__setattr__(self, "courses", courses)
        allowed = "three finite numbers >= 0 (dx cm, dy cm, dtheta rad)"
        jitter = triple("robust.start_jitter", self.start_jitter, allowed)
        if min(jitter) < 0:
            fail("robust.start_jitter", self.start_jitter, allowed)
        object.__setattr__(self, "start_jitter", jitter)
        number("robust.speed_jitter", self.speed_jitter, 0.0, 1.0, high_open=True)
        choice("robust.aggregate", self.aggregate, AGGREGATES)
        number("robust.cvar_alpha", self.cvar_alpha, 0.0, 1.0, low_open=True)
        integer("robust.seed", self.seed, 0, 2**32 - 1)
        number("robust.motor_tau_jitter", self.motor_tau_jitter, 0.0, 1.0, high_open=True)
        number("robust.wheel_base_jitter", self.wheel_base_jitter, 0.0, 1.0, high_open=True)
        number("robust.wheel_radius_jitter", self.wheel_radius_jitter, 0.0, 0.5)
        number("robust.latency_jitter", self.latency_jitter, 0.0, 10.0)
        try:
            origin = tuple(float(v) for v in self.origin_jitter)
        except (TypeError, ValueError):
            origin = ()
        if len(origin) != 2 or not all(math.isfinite(v) and v >= 0 for v in origin):
            fail("robust.origin_jitter", self.origin_jitter, "two finite numbers >= 0 (dx cm, dy cm)")
        object.__setattr__(self, "origin_jitter", origin)


# robust.preset -> the fields it fills (where left at their defaults)
PRESETS = {
    "none": {},
    # a robot whose numbers are known to a few per cent: 16 scenarios of the configured course,
    # start +-2 cm / +-2 cm / +-0.05 rad, speed +-10%, wheel lag +-30%, wheel base +-5%, sensor
    # mount +-1 cm each way, wheel radii apart by up to 1%, latency up to one more period
    "robot": {
        "samples": 16,
        "start_jitter": (2.0, 2.0, 0.05),
        "speed_jitter": 0.1,
        "motor_tau_jitter": 0.3,
        "wheel_base_jitter": 0.05,
        "origin_jitter": (1.0, 1.0),
        "wheel_radius_jitter": 0.01,
        "latency_jitter": 0.05,
    },
}


def scenarios(cfg) -> list:
    """The ``cfg.robust.samples`` scenario configurations, drawn from ``cfg.robust.seed``."""
    robust = cfg.robust
    rng = np.random.default_rng(robust.seed)
    robot_rng = np.random.default_rng([robust.seed, 1])  # the robot's own stream
    wheel_rng = np.random.default_rng([robust.seed, 2])  # and its wheels'
    latency_rng = np.random.default_rng([robust.seed, 3])  # and its latency's
    dt = cfg.simulation.dt
    extra_periods = round(robust.latency_jitter / dt)
    if abs(extra_periods * dt - robust.latency_jitter) > 1e-9 * max(dt, robust.latency_jitter):
        fail(
            "robust.latency_jitter", robust.latency_jitter, f"whole control periods (simulation.dt = {dt} s)"
        )
    names = robust.courses or (None,)
    out = []
    for s in range(robust.samples):
        tau_factor, base_factor = 1.0 + np.array([robust.motor_tau_jitter, robust.wheel_base_jitter]) * (
            robot_rng.uniform(-1.0, 1.0, 2)
        )
        origin = np.asarray(cfg.sensor.origin) + robot_rng.uniform(-1.0, 1.0, 2) * np.asarray(
            robust.origin_jitter
        )
        mismatch = robust.wheel_radius_jitter * float(wheel_rng.uniform(-1.0, 1.0))
        varied = {
            "motor_tau": cfg.robot.motor_tau * float(tau_factor),
            "wheel_base": cfg.robot.wheel_base * float(base_factor),
            "wheel_radius_mismatch": cfg.robot.wheel_radius_mismatch + mismatch
            if mismatch
            else cfg.robot.wheel_radius_mismatch,
        }
        sensor = dataclasses.replace(cfg.sensor, origin=tuple(origin.tolist()))
        controller = cfg.controller
        if extra_periods:
            extra = int(latency_rng.integers(0, extra_periods + 1))
            controller = dataclasses.replace(controller, latency=controller.latency + extra * dt)
        name = names[s % len(names)]
        course = cfg.course if name is None else type(cfg.course)(preset=name)
        base = dataclasses.replace(cfg, course=course, robust=type(robust)())
        start = base.geometry.start
        speed = cfg.robot.speed
        for _attempt in range(100):
            pose = start + rng.uniform(-1.0, 1.0, 3) * np.asarray(robust.start_jitter)
            factor = 1.0 + robust.speed_jitter * rng.uniform(-1.0, 1.0)
            robot = dataclasses.replace(
                cfg.robot,
                speed=min(speed * factor, cfg.robot.max_wheel_speed * cfg.robot.wheel_radius),
                **varied,
            )
            try:
                scenario = dataclasses.replace(
                    base,
                    course=dataclasses.replace(course, start=tuple(pose.tolist())),
                    robot=robot,
                    sensor=sensor,
                    controller=controller,
                )
            except ValueError:
                continue  # the jitter put the robot outside the room or against a wall
            break
        else:
            raise ValueError(
                f"robust.start_jitter={robust.start_jitter} is invalid: no valid start pose "
                f"found for scenario {s} in 100 draws; use a smaller jitter"
            )
        out.append(scenario)
    return out


def _pad_walls(params: sim.SimParams, num_walls: int) -> sim.SimParams:
    extra = num_walls - params.wall_start.shape[0]
    if extra == 0:
        return params
    fill = {"wall_start": _FAR}
    return params._replace(
        **{
            name: jnp.concatenate(
                [
                    getattr(params, name),
                    jnp.full(
                        (extra, *getattr(params, name).shape[1:]),
                        fill.get(name, 0.0),
                        getattr(params, name).dtype,
                    ),
                ]
            )
            for name in _WALL_FIELDS
        }
    )


def stacked_params(cfg):
    """(SimParams with a leading scenario axis S, RolloutStatic, (S,) noise keys) of a
    TuneConfig's scenarios, in ``cfg.simulation.precision``."""
    built = [sim.sim_params(s, dtype=cfg.simulation.precision) for s in scenarios(cfg)]
    # One program for all scenarios: what only a static switch can express must agree (an
    # offset sensor's and the small-turn carry's switches where the robot varies).
    delays = [b[1].delay for b in built]
    merged = {
        "offset_sensor": any(b[1].offset_sensor for b in built),
        "mismatched": any(b[1].mismatched for b in built),
        "small_turns": all(b[1].small_turns for b in built),
        "delay": max(delays),
        "varied_delay": len(set(delays)) > 1,
    }
    static = built[0][1]._replace(**merged)
    if any(b[1]._replace(**merged) != static for b in built):
        fail(
            "robust",
            cfg.robust,
            "scenarios that share the simulator's static settings (steps, lag on/off)",
        )
    num_walls = max(p.wall_start.shape[0] for p, _ in built)
    padded = [
        _pad_walls(jax.device_get(p), num_walls)._replace(delay_skip=np.int32(merged["delay"] - s.delay))
        for p, s in built
    ]
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *padded)
    base = jax.random.key(cfg.sensor.noise_seed)
    keys = jax.vmap(lambda s: jax.random.fold_in(base, s))(jnp.arange(len(built)))
    return stacked, static, keys


def aggregate(values: jax.Array, how: str, alpha: float) -> jax.Array:
    """(S, N) per-scenario fitness -> (N,): ``mean``, ``worst`` (max) or ``cvar`` (mean of
    the worst ceil(alpha S) values)."""
    if how == "mean":
        return jnp.mean(values, axis=0)
    if how == "worst":
        return jnp.max(values, axis=0)
    count = max(1, math.ceil(alpha * values.shape[0]))
    return jnp.mean(-jnp.sort(-values, axis=0)[:count], axis=0)
