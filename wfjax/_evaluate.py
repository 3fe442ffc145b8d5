"""Public entry points of the simulator: ``evaluate`` (batch fitness) and ``simulate``.

jit sits here, at the top: one compiled, vmapped call scores a whole batch of gains.
Compiled functions are cached per (static sizes, dtype), so a second call with the
same configuration shapes never recompiles.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from wfjax import _devices, _rollout
from wfjax._config import TuneConfig


class Trajectory(NamedTuple):
    """One simulated run, NumPy arrays of length T = simulation.steps.

    Attributes:
        t: (T,) time of each sample, s.
        x, y: (T,) position, cm. theta: (T,) heading, rad.
        ranges: (T, num_rays) ranges read at pose t, cm.
        error: (T,) sensed wall distance - setpoint, cm.
        omega: (T,) applied angular velocity, rad/s.
        wall_distance: (T,) true distance from the robot centre to the nearest wall, cm.
        crashed: (T,) whether the body has touched a wall at or before t.
        progress: (T,) distance travelled along the followed wall, cm.
        walls: (num_walls, 2, 2) the course, cm.
        summary: dict of the run's scalar results (fitness, objective, true_mse, ...).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    ranges: np.ndarray
    error: np.ndarray
    omega: np.ndarray
    wall_distance: np.ndarray
    crashed: np.ndarray
    progress: np.ndarray
    walls: np.ndarray
    summary: dict


def precision_scope(cfg: TuneConfig):
    """Context in which arrays of the configured precision can be built and traced."""
    return jax.enable_x64(cfg.simulation.precision == "float64")


@functools.lru_cache(maxsize=16)
def _default_key(seed: int, x64: bool):
    return _devices.replicate(jax.random.key(seed))


def _noise_key(cfg: TuneConfig, key):
    if key is None:
        key = _default_key(cfg.sensor.noise_seed, jax.config.jax_enable_x64)
    return key


def batch_summaries(gains, params, static, key):
    """Summaries of a (N, 3) batch, candidates sharded over all local devices (traceable)."""
    n = gains.shape[0]
    padded = _devices.shard_candidates(_devices.pad_candidates(gains, _devices.padded_size(n)))
    out = jax.vmap(lambda g: _rollout.rollout(g, params, static, key))(padded)
    return jax.tree_util.tree_map(lambda a: a[:n], out)


_summaries = jax.jit(batch_summaries, static_argnames=("static",))


@functools.partial(jax.jit, static_argnames=("static",))
def _trace(gains, params, static, key):
    return _rollout.rollout(gains, params, static, key, record=True)


def _as_gain_batch(gains, dtype) -> jax.Array:
    arr = jnp.asarray(gains, dtype=dtype)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"gains has shape {tuple(arr.shape)}: must be (N, 3) or (3,) (Kp, Ki, Kd)")
    return arr


def summarize(gains, cfg: TuneConfig, key=None) -> _rollout.Summary:
    """Per-candidate results of the fitness path.

    Args:
        gains: (N, 3) PID gains (Kp, Ki, Kd).
        cfg: the configuration (course, robot, sensor, controller, simulation).
        key: PRNG key for sensor noise; default ``jax.random.key(cfg.sensor.noise_seed)``. All
            candidates see the same noise (common random numbers).

    Returns:
        Summary of (N,) NumPy arrays (in the configured precision).
    """
    with precision_scope(cfg):
        params, static = _rollout.sim_params(cfg, dtype=cfg.simulation.precision)
        batch = _as_gain_batch(gains, params.dt.dtype)
        out = jax.device_get(_summaries(batch, params, static, _noise_key(cfg, key)))
    chex.assert_shape(out.fitness, (batch.shape[0],))
    return out


def evaluate(gains, cfg: TuneConfig, key=None) -> jax.Array:
    """Fitness of a batch of gains in one compiled, vmapped call.

    Args:
        gains: (N, 3) or (3,) PID gains (Kp, Ki, Kd).
        cfg: TuneConfig.
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        (N,) NumPy fitness, lower is better, never NaN. With ``cfg.robust.samples`` > 0 it is
        the robust aggregate over the scenarios (``key`` is then unused: each scenario has
        its own noise draw).
    """
    if cfg.robust.samples:
        from wfjax import _robust

        return _robust.evaluate(gains, cfg)
    return summarize(gains, cfg, key).fitness


def lap_length(cfg: TuneConfig) -> float | None:
    """Length of the followed wall of a closed course (one lap, cm); None for an open one."""
    geo = cfg.geometry
    if not geo.closed:
        return None
    walls = geo.walls[geo.followed]
    return float(np.linalg.norm(walls[:, 1] - walls[:, 0], axis=-1).sum())


def simulate(gains, cfg: TuneConfig | None = None, key=None) -> Trajectory:
    """Simulate one run with the trajectory path.

    Args:
        gains: (3,) PID gains (Kp, Ki, Kd).
        cfg: TuneConfig (default ``TuneConfig()``).
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        Trajectory of NumPy arrays.
    """
    cfg = TuneConfig() if cfg is None else cfg
    with precision_scope(cfg):
        params, static = _rollout.sim_params(cfg, dtype=cfg.simulation.precision)
        batch = _as_gain_batch(gains, params.dt.dtype)
        if batch.shape[0] != 1:
            raise ValueError(f"gains has shape {tuple(batch.shape)}: simulate takes one gain set (3,)")
        summary, trace = _trace(batch[0], params, static, _noise_key(cfg, key))
        trace = jax.tree_util.tree_map(np.asarray, trace)
    steps = cfg.simulation.steps
    return Trajectory(
        t=np.arange(steps) * cfg.simulation.dt,
        walls=np.asarray(cfg.geometry.walls),
        summary={k: np.asarray(v).item() for k, v in summary._asdict().items()},
        **trace._asdict(),
    )
