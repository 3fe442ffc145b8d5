"""The closed-loop rollout: sensor -> PID -> wheels -> pose, as one ``lax.scan``.

Two paths share one step function: the fitness path keeps only running sums in the
scan carry (no per-step outputs, memory flat in the number of steps) and is what the
optimisers call; the trajectory path also emits the per-step signals for analysis.

Fitness (lower is better), with ``c`` the objective's per-step cost and ``c_worst``
its worst value for a sensed range in ``[0, max_range]``:

    fitness = (1/T) sum_t cost_t + stall_weight * c_worst * shortfall
    cost_t  = c(e_t)                   while the robot has not touched a wall
            = crash_weight * c_worst   on every step from the touch on
    shortfall = clip(1 - progress / (min_progress * speed * T dt), 0, 1)

so a run that follows the wall without collision and with enough progress scores
exactly the objective. ``rmse`` takes the square root of the whole. Losing the wall
(every ray misses) reads ``max_range`` and so costs ``c(max_range - setpoint)``.
Invalid gains (NaN, inf) score the worst fitness; no NaN leaves.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.sim import controller as _controller
from wfjax.sim import robot as _robot
from wfjax.sim import sensor as _sensor


class SimParams(NamedTuple):
    """Traced numbers of one scenario (a pytree; vmappable over scenarios).

    Attributes:
        wall_start: (num_walls, 2) cm. wall_vec: (num_walls, 2) cm.
        wall_inv_len2: (num_walls,) 1/cm^2.
        followed: (num_walls,) 1.0 for walls of the followed wall, else 0.0.
        wall_arc: (num_walls,) arc length of the followed wall at each wall's start, cm.
        wall_len: (num_walls,) cm.
        loop_length: () length of a closed followed wall, cm; 0 for an open one.
        start: (3,) x cm, y cm, theta rad.
        ray_angles: (num_rays,) rad. Every other field is a () scalar in cm, s, rad.
    """

    wall_start: jax.Array
    wall_vec: jax.Array
    wall_inv_len2: jax.Array
    followed: jax.Array
    wall_arc: jax.Array
    wall_len: jax.Array
    loop_length: jax.Array
    start: jax.Array
    ray_angles: jax.Array
    max_range: jax.Array
    noise_std: jax.Array
    speed: jax.Array
    wheel_base: jax.Array
    wheel_radius: jax.Array
    max_wheel_speed: jax.Array
    body_radius: jax.Array
    setpoint: jax.Array
    output_limit: jax.Array
    integral_limit: jax.Array
    derivative_filter: jax.Array
    dt: jax.Array
    crash_weight: jax.Array
    stall_weight: jax.Array
    min_progress: jax.Array


class RolloutStatic(NamedTuple):
    """Python-level sizes and switches (static under jit)."""

    steps: int
    objective: str
    noisy: bool


class Summary(NamedTuple):
    """Per-run results of the fitness path (all () arrays).

    Attributes:
        fitness: objective plus penalties (lower is better).
        objective: the plain objective over the steps driven before any collision.
        true_mse: mean of (true wall distance - setpoint)^2 before any collision, cm^2.
        crashed: whether the body touched a wall. crash_step: first such step (steps if none).
        lost_steps: steps on which every ray missed. progress: along the followed wall, cm.
    """

    fitness: jax.Array
    objective: jax.Array
    true_mse: jax.Array
    crashed: jax.Array
    crash_step: jax.Array
    lost_steps: jax.Array
    progress: jax.Array


class Trace(NamedTuple):
    """Per-step signals of the trajectory path, each (steps, ...)."""

    x: jax.Array
    y: jax.Array
    theta: jax.Array
    ranges: jax.Array
    error: jax.Array
    omega: jax.Array
    wall_distance: jax.Array
    crashed: jax.Array
    progress: jax.Array


class _Carry(NamedTuple):
    x: jax.Array
    y: jax.Array
    theta: jax.Array
    pid: _controller.PIDState
    alive: jax.Array
    arc: jax.Array
    progress: jax.Array
    cost: jax.Array
    objective: jax.Array
    true_sq: jax.Array
    alive_steps: jax.Array
    lost_steps: jax.Array


def sim_params(cfg, dtype=jnp.float32) -> tuple[SimParams, RolloutStatic]:
    """Build the traced parameters and static sizes of a ``TuneConfig``.

    Cached on the simulator's sections, so that the optimiser fields (seed, ...) do not
    rebuild them and repeated ``evaluate`` calls cost no host work. The arrays live on the
    default device; ``wfjax.objective`` replicates them over all devices.
    """
    return _sim_params(
        cfg.course, cfg.robot, cfg.sensor, cfg.controller, cfg.simulation, jnp.dtype(dtype).name
    )


def wall_arrays(geo) -> dict:
    """NumPy float64 per-wall constants of a CourseGeometry: ``start`` (W, 2), ``vec`` (W, 2),
    ``length`` (W,), ``followed`` (W,) 0/1, ``arc`` (W,) arc length of the followed wall at
    each wall's start, and ``loop``, the length of a closed followed wall (0 if open), cm."""
    walls = np.asarray(geo.walls, dtype=np.float64)
    vec = walls[:, 1] - walls[:, 0]
    length = np.linalg.norm(vec, axis=-1)
    followed = np.zeros(len(walls))
    followed[geo.followed] = 1.0
    arc = np.zeros(len(walls))
    arc[geo.followed] = np.concatenate([[0.0], np.cumsum(length[geo.followed])[:-1]])
    loop = float(length[geo.followed].sum()) if geo.closed else 0.0
    return {
        "start": walls[:, 0],
        "vec": vec,
        "length": length,
        "followed": followed,
        "arc": arc,
        "loop": loop,
    }


@functools.lru_cache(maxsize=32)
def _sim_params(course, robot, sensor, controller, simulation, dtype):
    geo = course.geometry(controller.setpoint)
    w = wall_arrays(geo)
    r, s, c, m = robot, sensor, controller, simulation

    def arr(v):
        return jnp.asarray(v, dtype=dtype)

    params = SimParams(
        wall_start=arr(w["start"]),
        wall_vec=arr(w["vec"]),
        wall_inv_len2=arr(1.0 / w["length"] ** 2),
        followed=arr(w["followed"]),
        wall_arc=arr(w["arc"]),
        wall_len=arr(w["length"]),
        loop_length=arr(w["loop"]),
        start=arr(geo.start),
        ray_angles=arr(s.angles),
        max_range=arr(s.max_range),
        noise_std=arr(s.noise_std),
        speed=arr(r.speed),
        wheel_base=arr(r.wheel_base),
        wheel_radius=arr(r.wheel_radius),
        max_wheel_speed=arr(r.max_wheel_speed),
        body_radius=arr(r.body_radius),
        setpoint=arr(c.setpoint),
        output_limit=arr(c.output_limit),
        integral_limit=arr(c.integral_limit),
        derivative_filter=arr(c.derivative_filter),
        dt=arr(m.dt),
        crash_weight=arr(m.crash_weight),
        stall_weight=arr(m.stall_weight),
        min_progress=arr(m.min_progress),
    )
    return params, RolloutStatic(m.steps, m.objective, s.noise_std > 0)


def _step_cost(objective, error, time):
    if objective in ("mse", "rmse"):
        return error * error
    if objective == "iae":
        return jnp.abs(error)
    return time * jnp.abs(error)  # itae


def worst_step_cost(p: SimParams, static: RolloutStatic):
    """Largest per-step objective cost for a sensed range in [0, max_range]."""
    worst_error = jnp.maximum(p.max_range - p.setpoint, p.setpoint)
    duration = static.steps * p.dt
    return _step_cost(static.objective, worst_error, duration)


def _arc_position(distance, along, p: SimParams):
    """Arc length of the closest point on the followed wall, cm (``distance`` may be squared)."""
    masked = jnp.where(p.followed > 0, distance, jnp.inf)
    nearest = jax.nn.one_hot(jnp.argmin(masked), masked.shape[0], dtype=distance.dtype)
    return jnp.sum(nearest * (p.wall_arc + along * p.wall_len))


def _unwrap(delta, loop_length):
    safe = jnp.where(loop_length > 0, loop_length, 1.0)
    wrapped = delta - safe * jnp.round(delta / safe)
    return jnp.where(loop_length > 0, wrapped, delta)


def rollout(gains, p: SimParams, static: RolloutStatic, key=None, record: bool = False):
    """Simulate one robot with PID ``gains`` (3,) (Kp, Ki, Kd).

    Args:
        gains: (3,) PID gains; error in cm, output in rad/s.
        p: SimParams of the scenario. static: RolloutStatic.
        key: PRNG key for sensor noise (used only when ``static.noisy``).
        record: also return the per-step Trace.

    Returns:
        Summary, or (Summary, Trace) when ``record``.
    """
    valid = jnp.all(jnp.isfinite(gains))
    gains = jnp.where(valid, gains, 0.0)
    dtype = p.dt.dtype
    c_worst = worst_step_cost(p, static)
    crash_cost = p.crash_weight * c_worst
    x0, y0, theta0 = p.start[0], p.start[1], p.start[2]

    ray_cos, ray_sin = jnp.cos(p.ray_angles), jnp.sin(p.ray_angles)

    def sense(x, y, cos_heading, sin_heading, t):
        # Rotate the mount directions by the heading: two trig calls per step, not 2 per ray.
        dir_x = cos_heading * ray_cos - sin_heading * ray_sin
        dir_y = sin_heading * ray_cos + cos_heading * ray_sin
        ranges = _sensor.cast_ray_directions(x, y, dir_x, dir_y, p.wall_start, p.wall_vec, p.max_range)
        if static.noisy:
            noise = jax.random.normal(jax.random.fold_in(key, t), ranges.shape, dtype)
            ranges = jnp.clip(ranges + p.noise_std * noise, 0.0, p.max_range)
        return ranges

    dist0, along0 = _sensor.wall_distances_squared(x0, y0, p.wall_start, p.wall_vec, p.wall_inv_len2)
    error0 = jnp.min(sense(x0, y0, jnp.cos(theta0), jnp.sin(theta0), 0)) - p.setpoint
    zero = jnp.zeros((), dtype)
    carry0 = _Carry(
        x0,
        y0,
        theta0,
        _controller.pid_init(error0),
        jnp.array(True),
        _arc_position(dist0, along0, p),
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
    )

    def step(carry: _Carry, t):
        distance_sq, along = _sensor.wall_distances_squared(
            carry.x, carry.y, p.wall_start, p.wall_vec, p.wall_inv_len2
        )
        wall_distance = jnp.sqrt(jnp.min(distance_sq))
        alive = carry.alive & (wall_distance > p.body_radius)
        arc = _arc_position(distance_sq, along, p)
        progress = carry.progress + jnp.where(alive, _unwrap(arc - carry.arc, p.loop_length), 0.0)
        cos_heading, sin_heading = jnp.cos(carry.theta), jnp.sin(carry.theta)
        ranges = sense(carry.x, carry.y, cos_heading, sin_heading, t)
        error = jnp.min(ranges) - p.setpoint
        pid, u = _controller.pid_step(
            carry.pid, error, gains, p.dt, p.integral_limit, p.output_limit, p.derivative_filter
        )
        # Wall on the right: too far (error > 0) means turn right (negative omega).
        speed, omega = _robot.saturate(p.speed, -u, p.wheel_base, p.wheel_radius, p.max_wheel_speed)
        speed = jnp.where(alive, speed, 0.0)
        omega = jnp.where(alive, omega, 0.0)
        x, y, theta = _robot.euler_step_cs(
            carry.x, carry.y, carry.theta, cos_heading, sin_heading, speed, omega, p.dt
        )
        time = t.astype(dtype) * p.dt
        step_cost = _step_cost(static.objective, error, time)
        live = alive.astype(dtype)
        true_error = wall_distance - p.setpoint
        new = _Carry(
            x,
            y,
            theta,
            pid,
            alive,
            arc,
            progress,
            cost=carry.cost + jnp.where(alive, step_cost, crash_cost),
            objective=carry.objective + live * step_cost,
            true_sq=carry.true_sq + live * true_error * true_error,
            alive_steps=carry.alive_steps + live,
            lost_steps=carry.lost_steps + live * (error >= p.max_range - p.setpoint),
        )
        if not record:
            return new, None
        return new, Trace(
            carry.x, carry.y, carry.theta, ranges, error, omega, wall_distance, ~alive, progress
        )

    final, trace = jax.lax.scan(step, carry0, jnp.arange(static.steps))
    steps = jnp.asarray(static.steps, dtype)
    target = p.min_progress * p.speed * steps * p.dt
    shortfall = jnp.clip(1.0 - final.progress / jnp.where(target > 0, target, 1.0), 0.0, 1.0)
    shortfall = jnp.where(target > 0, shortfall, 0.0)
    fitness = final.cost / steps + p.stall_weight * c_worst * shortfall
    worst = crash_cost + p.stall_weight * c_worst
    objective = final.objective / jnp.maximum(final.alive_steps, 1.0)
    if static.objective == "rmse":
        fitness, worst, objective = jnp.sqrt(fitness), jnp.sqrt(worst), jnp.sqrt(objective)
    fitness = jnp.where(valid & jnp.isfinite(fitness), fitness, worst)
    summary = Summary(
        fitness=fitness,
        objective=jnp.where(valid, objective, worst),
        true_mse=final.true_sq / jnp.maximum(final.alive_steps, 1.0),
        crashed=~final.alive | ~valid,
        crash_step=jnp.where(valid, final.alive_steps, 0.0).astype(jnp.int32),
        lost_steps=final.lost_steps.astype(jnp.int32),
        progress=final.progress,
    )
    return (summary, trace) if record else summary
