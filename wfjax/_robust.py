"""Robust tuning: every candidate scored on a batch of scenarios in one vmapped call.

A scenario is a full simulator configuration (course, start pose, speed, noise draw).
Their ``SimParams`` are stacked along a leading axis (walls padded to the largest course
with zero-length walls far away, which no ray hits and no robot nears), and the fitness
of a candidate is the aggregate over scenarios: ``mean``, ``worst`` or ``cvar``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import _devices, _evaluate, _rollout
from wfjax._config import TuneConfig

_FAR = 1e6  # cm: where padding walls sit
_WALL_FIELDS = ("wall_start", "wall_vec", "wall_inv_len2", "followed", "wall_arc", "wall_len")


def scenarios(cfg: TuneConfig) -> list[TuneConfig]:
    """The ``cfg.robust.samples`` scenario configurations, drawn from ``cfg.robust.seed``."""
    robust = cfg.robust
    rng = np.random.default_rng(robust.seed)
    names = robust.courses or (None,)
    out = []
    for s in range(robust.samples):
        name = names[s % len(names)]
        course = cfg.course if name is None else type(cfg.course)(preset=name)
        base = dataclasses.replace(cfg, course=course, robust=type(robust)())
        start = base.geometry.start
        speed = cfg.robot.speed
        for _attempt in range(100):
            pose = start + rng.uniform(-1.0, 1.0, 3) * np.asarray(robust.start_jitter)
            factor = 1.0 + robust.speed_jitter * rng.uniform(-1.0, 1.0)
            robot = dataclasses.replace(
                cfg.robot, speed=min(speed * factor, cfg.robot.max_wheel_speed * cfg.robot.wheel_radius)
            )
            try:
                scenario = dataclasses.replace(
                    base, course=dataclasses.replace(course, start=tuple(pose.tolist())), robot=robot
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


def _pad_walls(params: _rollout.SimParams, num_walls: int) -> _rollout.SimParams:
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


def stacked_params(cfg: TuneConfig):
    """(SimParams with a leading scenario axis, RolloutStatic, (S,) noise keys)."""
    return _stacked(
        cfg.robust,
        cfg.course,
        cfg.robot,
        cfg.sensor,
        cfg.controller,
        cfg.simulation,
        cfg.encoding,
        cfg.simulation.precision,
    )


@functools.lru_cache(maxsize=8)
def _stacked(robust, course, robot, sensor, controller, simulation, encoding, dtype):
    cfg = TuneConfig(
        course=course,
        robot=robot,
        sensor=sensor,
        controller=controller,
        simulation=simulation,
        encoding=encoding,
        robust=robust,
    )
    built = [_rollout.sim_params(s, dtype=dtype) for s in scenarios(cfg)]
    static = built[0][1]
    num_walls = max(p.wall_start.shape[0] for p, _ in built)
    padded = [_pad_walls(jax.device_get(p), num_walls) for p, _ in built]
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *padded)
    base = jax.random.key(sensor.noise_seed)
    keys = jax.vmap(lambda s: jax.random.fold_in(base, s))(jnp.arange(len(built)))
    return _devices.replicate(stacked), static, _devices.replicate(keys)


def aggregate(values: jax.Array, how: str, alpha: float) -> jax.Array:
    """(S, N) per-scenario fitness -> (N,): ``mean``, ``worst`` (max) or ``cvar`` (mean of
    the worst ceil(alpha S) values)."""
    if how == "mean":
        return jnp.mean(values, axis=0)
    if how == "worst":
        return jnp.max(values, axis=0)
    count = max(1, math.ceil(alpha * values.shape[0]))
    return jnp.mean(-jnp.sort(-values, axis=0)[:count], axis=0)


def robust_fitness_batch(gains, stacked, static, keys, how, alpha):
    """(N, 3) -> (N,) aggregated fitness over the stacked scenarios (traceable)."""
    per_scenario = jax.vmap(lambda p, k: _evaluate.batch_summaries(gains, p, static, k).fitness)(
        stacked, keys
    )
    return aggregate(per_scenario, how, alpha)


@functools.partial(jax.jit, static_argnames=("static", "how", "alpha"))
def _robust_fitness(gains, stacked, static, keys, how, alpha):
    return robust_fitness_batch(gains, stacked, static, keys, how, alpha)


def evaluate(gains, cfg: TuneConfig) -> np.ndarray:
    """(N, 3) -> (N,) robust fitness (NumPy) of ``cfg.robust``'s scenarios."""
    with _evaluate.precision_scope(cfg):
        stacked, static, keys = stacked_params(cfg)
        batch = _evaluate._as_gain_batch(gains, stacked.dt.dtype)
        return np.asarray(
            _robust_fitness(batch, stacked, static, keys, cfg.robust.aggregate, float(cfg.robust.cvar_alpha))
        )
