"""The closed-loop rollout: sensor -> PID -> wheels -> pose, as one ``lax.scan``.

Two paths share one step function: the fitness path keeps only running sums in the
scan carry (no per-step outputs, memory flat in the number of steps) and is what the
optimisers call; the trajectory path also emits the per-step signals for analysis.

Fitness (lower is better), with ``c`` the objective's per-step cost and ``c_worst``
its worst value for a sensed range in ``[0, max_range]``:

    fitness = (1/T) sum_t cost_t + stall_weight * c_worst * shortfall
    cost_t  = c(e_t) + effort_weight u_t^2  while the robot has not touched a wall
            = crash_weight * c_worst        on every step from the touch on
    shortfall = clip(1 - progress / (min_progress * speed * T dt), 0, 1)

with ``u_t`` the controller's clamped turn command (rad/s), so a run that follows the wall
without collision and with enough progress scores exactly ``objective + effort_weight *
effort`` (the paper's eq. 18 alone when ``effort_weight`` = 0). ``rmse`` takes the square
root of the whole. Losing the wall (every ray misses) reads ``max_range`` and so costs
``c(max_range - setpoint)``.
Invalid gains (NaN, inf) score the worst fitness; no NaN leaves.

(About 480 lines: one robot's carry, plant, observation, step and summary, which share one
closure over the scenario's ``SimParams`` (``_parts``); how a batch of robots is laid out for
the CPU is ``wfjax.sim.layout``, which reaches the physics in one place: the ``Layout`` given
to ``_parts``, whose ``kept`` computes the plant's small-turn trigonometry.)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from wfjax.sim import controller as _controller
from wfjax.sim import robot as _robot
from wfjax.sim import sensor as _sensor
from wfjax.sim.params import Layout, RolloutStatic, SimParams


class Summary(NamedTuple):
    """Per-run results of the fitness path (all () arrays).

    Attributes:
        fitness: objective plus penalties (lower is better).
        objective: the plain objective over the steps driven before any collision.
        effort: mean squared turn command over those steps, (rad/s)^2.
        true_mse: mean of (true wall distance - setpoint)^2 before any collision, cm^2.
        crashed: whether the body touched a wall. crash_step: first such step (steps if none).
        lost_steps: steps on which every ray missed. progress: along the followed wall, cm,
            each step's at most the chord the robot drove (so never more than it drove).
        straight_steps: steps before any collision on the straights (robot centre farther
            than ``STRAIGHT_CLEARANCE`` cm from every wall end point).
        clamp_fraction: of those, the fraction whose turn command sat on its +-output_limit
            clamp (0 if there are none).
        heading_rms: RMS over those of the heading minus the direction of the nearest
            followed wall, wrapped to [-pi, pi), rad (0 if there are none).
    """

    fitness: jax.Array
    objective: jax.Array
    effort: jax.Array
    true_mse: jax.Array
    crashed: jax.Array
    crash_step: jax.Array
    lost_steps: jax.Array
    progress: jax.Array
    straight_steps: jax.Array
    clamp_fraction: jax.Array
    heading_rms: jax.Array


# Steps whose robot centre is farther than this from every wall end point are "straights"
# for the behaviour measures (Summary.clamp_fraction, heading_rms; wfjax.diagnostics), cm.
STRAIGHT_CLEARANCE = 40.0
# A turn command within this fraction of output_limit counts as on the clamp.
CLAMP_TOLERANCE = 1e-6
# The default Layout of ``rollout``: the plain program (``wfjax.sim.layout.choose`` picks another)
PLAIN = Layout()


class Trace(NamedTuple):
    """Per-step signals of the trajectory path, each (steps, ...). Sign convention: ``u`` is
    the controller's output; the body's turn-rate command is ``-u`` (REP 103: + is
    counter-clockwise), so a positive ``u`` turns the robot right, toward the followed wall."""

    x: jax.Array
    y: jax.Array
    theta: jax.Array
    ranges: jax.Array
    error: jax.Array
    turn_rate: jax.Array
    u: jax.Array
    wall_distance: jax.Array
    crashed: jax.Array
    progress: jax.Array


class _Carry(NamedTuple):
    x: jax.Array
    y: jax.Array
    theta: jax.Array
    # (right, left) () wheel speeds, rad/s (None: ideal wheels). Two scalars, not a (2,) array:
    # a stacked (N, 2) carry made a batch's results depend on its size in the last bit.
    wheels: tuple | None
    # (cos theta, sin theta) with static.small_turns, rotated by each sub-step's turn; else None
    heading_cs: tuple | None
    pid: _controller.PIDState
    # the errors sensed in the last static.delay ticks, oldest first (None without latency)
    delayed: tuple | None
    alive: jax.Array
    arc: jax.Array
    # (x, y) at the previous control step, cm: a step's progress is at most the chord driven
    previous: tuple
    progress: jax.Array
    cost: jax.Array
    objective: jax.Array
    effort: jax.Array
    true_sq: jax.Array
    alive_steps: jax.Array
    lost_steps: jax.Array
    straight_steps: jax.Array
    clamped_steps: jax.Array
    heading_sq: jax.Array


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


def worst_fitness(p: SimParams, static: RolloutStatic):
    """The largest fitness a run can score (a crash on the first step and no progress)."""
    c_worst = worst_step_cost(p, static)
    worst = p.crash_weight * c_worst + p.stall_weight * c_worst
    return jnp.sqrt(worst) if static.objective == "rmse" else worst


# Courses of at most this many walls compute the step's wall geometry (true distance, the
# followed wall, the nearest wall end) one wall at a time (``_parts``' ``geometry``): every
# operation elementwise over the batch, which XLA's CPU backend vectorises over candidates,
# where a reduction over the walls is a scalar loop per candidate. The same numbers; larger
# courses (maps) keep the reductions, whose code does not grow with the walls.
UNROLLED_WALLS = 16


def _least(values):
    """``jnp.min`` of a list of equally shaped arrays, as a tree of ``jnp.minimum``."""
    values = list(values)
    while len(values) > 1:
        pairs = [jnp.minimum(a, b) for a, b in zip(values[::2], values[1::2], strict=False)]
        values = pairs + values[len(pairs) * 2 :]
    return values[0]


def _least_over_walls(values):
    """``jnp.min`` of a (num_walls,) array: one wall at a time (a tree) up to UNROLLED_WALLS."""
    if values.shape[-1] > UNROLLED_WALLS:
        return jnp.min(values)
    return _least([values[w] for w in range(values.shape[-1])])


def _nearest_followed(distance, p: SimParams):
    """(num_walls,) one-hot of the followed wall closest to the robot (``distance`` may be squared)."""
    masked = jnp.where(p.followed > 0, distance, jnp.inf)
    return jax.nn.one_hot(jnp.argmin(masked), masked.shape[0], dtype=distance.dtype)


def _arc_position(nearest, along, p: SimParams):
    """Arc length of the closest point on the followed wall, cm (``nearest``: its one-hot)."""
    return jnp.sum(nearest * (p.wall_arc + along * p.wall_len))


def _unwrap(delta, loop_length):
    safe = jnp.where(loop_length > 0, loop_length, 1.0)
    wrapped = delta - safe * jnp.round(delta / safe)
    return jnp.where(loop_length > 0, wrapped, delta)


def _plant(
    x, y, theta, cos_theta, sin_theta, wheels, command, alive, p: SimParams, static: RolloutStatic,
    turn_cos_sin=_robot.small_angle_cos_sin,
):  # fmt: skip
    """The plant over one control period with the ``command`` held (zero-order hold): wheel
    speeds (right, left) with ``static.lag``, else the (speed, omega) of ideal wheels.

    ``static.substeps`` sub-steps of ``dt / substeps``. Ideal wheels: the exact arc
    (``robot.arc_step``) or a forward-Euler step. Lagging wheels: each wheel's speed on its
    exact exponential (``robot.wheel_lag``) and the pose by ``robot.lagged_step`` (exact
    heading, Gauss-Legendre position), or with ``euler`` a forward-Euler step at the sub-step's
    mean body velocity. A sub-step whose end pose touches a wall stops the robot there (the
    next control step records the collision), so no wall is passed through. A robot that is
    not ``alive`` does not move. ``turn_cos_sin``: the cosine and sine of a sub-step's small
    turn (``robot.small_angle_cos_sin``, or the same computed as ``Layout.kept``).

    Returns:
        (x, y, theta, (cos theta, sin theta) (kept up to date only with ``static.small_turns``),
        wheels (right, left), mean angular velocity over the period rad/s).
    """
    h = p.dt / static.substeps
    advance = _robot.arc_step if static.integrator == "exact" else _robot.euler_step_cs

    def real(right, left):  # wheel speeds (rad/s) as the real wheels' radii turn them into travel
        if not static.mismatched:
            return right, left
        return right * p.wheel_scale[0], left * p.wheel_scale[1]

    def substep(state, first: bool):
        x, y, theta, cos_t, sin_t, wheels, moving = state
        if static.lag and static.integrator == "exact":
            live = moving.astype(x.dtype)
            right, _ = _robot.wheel_lag(wheels[0], command[0], p.wheel_decay, p.wheel_mean)
            left, _ = _robot.wheel_lag(wheels[1], command[1], p.wheel_decay, p.wheel_mean)
            v_c, w_c = _robot.body_velocity(*real(command[0], command[1]), p.wheel_base, p.wheel_radius)
            gap_r, gap_l = wheels[0] - command[0], wheels[1] - command[1]
            v_g, w_g = _robot.body_velocity(*real(gap_r, gap_l), p.wheel_base, p.wheel_radius)
            x, y, theta, omega = _robot.lagged_step(
                x, y, theta, live * v_c, live * w_c, live * v_g, live * w_g, p.wheel_mean, p.lag_nodes, h,
                (cos_t, sin_t) if static.small_turns else None, turn_cos_sin,
            )  # fmt: skip
            if static.small_turns:  # the heading's cosine and sine follow it by the same rotation
                cos_r, sin_r = turn_cos_sin(omega * h)
                cos_t, sin_t = cos_t * cos_r - sin_t * sin_r, sin_t * cos_r + cos_t * sin_r
            wheels = (jnp.where(moving, right, wheels[0]), jnp.where(moving, left, wheels[1]))
            return (x, y, theta, cos_t, sin_t, wheels, moving), omega
        if static.lag:  # euler with lag: a forward-Euler step at the mean body velocity
            right, mean_right = _robot.wheel_lag(wheels[0], command[0], p.wheel_decay, p.wheel_mean)
            left, mean_left = _robot.wheel_lag(wheels[1], command[1], p.wheel_decay, p.wheel_mean)
            speed, omega = _robot.body_velocity(*real(mean_right, mean_left), p.wheel_base, p.wheel_radius)
            wheels = (jnp.where(moving, right, wheels[0]), jnp.where(moving, left, wheels[1]))
        else:
            speed, omega = command
        if not first:  # the pose moved in the previous sub-step
            cos_t, sin_t = jnp.cos(theta), jnp.sin(theta)
        speed = jnp.where(moving, speed, 0.0)
        omega = jnp.where(moving, omega, 0.0)
        x, y, theta = advance(x, y, theta, cos_t, sin_t, speed, omega, h)
        return (x, y, theta, cos_t, sin_t, wheels, moving), omega

    state = (x, y, theta, cos_theta, sin_theta, wheels, alive)
    state, omega = substep(state, True)
    if static.substeps == 1:
        x, y, theta, cos_theta, sin_theta, wheels, _ = state
        return x, y, theta, (cos_theta, sin_theta), wheels, omega

    def later(state, _):
        distance_sq, _ = _sensor.wall_distances_squared(
            state[0], state[1], p.wall_start, p.wall_vec, p.wall_inv_len2
        )
        clear = _least_over_walls(distance_sq) > p.body_radius * p.body_radius
        state = (*state[:6], state[6] & clear)
        return substep(state, False)

    state, omegas = jax.lax.scan(later, state, None, length=static.substeps - 1)
    x, y, theta, cos_theta, sin_theta, wheels, _ = state
    return x, y, theta, (cos_theta, sin_theta), wheels, (omega + jnp.sum(omegas)) / static.substeps


def rollout(
    gains, p: SimParams, static: RolloutStatic, key=None, record: bool = False, layout: Layout = PLAIN
):
    """Simulate one robot with PID ``gains`` (3,) (Kp, Ki, Kd).

    Args:
        gains: (3,) PID gains; error in cm, output in rad/s.
        p: SimParams of the scenario. static: RolloutStatic.
        key: PRNG key for sensor noise (used only when ``static.noisy``).
        record: also return the per-step Trace.
        layout: how XLA computes it (``wfjax.sim.layout.choose``); the same result either way.

    Returns:
        Summary, or (Summary, Trace) when ``record``.
    """
    parts = _parts(p, static, key, record, layout)
    gains, valid, carry0 = parts.init(gains)
    final, trace = jax.lax.scan(
        lambda c, t: parts.step(gains, c, t, parts.observe(c, t)), carry0, jnp.arange(static.steps)
    )
    summary = parts.finish(valid, final)
    return (summary, trace) if record else summary


def _heading_cs(carry: _Carry, static: RolloutStatic):
    """(cos, sin) of the carried heading: carried themselves with ``static.small_turns``."""
    if static.small_turns:  # carried, rotated with the heading (no trig per step)
        return carry.heading_cs
    return jnp.cos(carry.theta), jnp.sin(carry.theta)


class Observation(NamedTuple):
    """What the step acts on: ``ranges`` (num_rays,) cm (only recorded; None when not
    recording), ``shortest`` () cm; and, where the caller has computed them over the batch
    (``layout.rollouts``), the heading's ``(cos, sin)`` and ``wall_terms`` (else None: the
    step computes them)."""

    ranges: object
    shortest: object
    heading: object = None
    walls: object = None


class _Parts(NamedTuple):
    """One robot's rollout in pieces (``_parts``), for ``rollout`` and ``layout.rollouts``.

    Attributes:
        init: ``gains -> (gains, valid, carry)``; invalid gains (NaN, inf) run as zeros.
        observe: ``(carry, t) -> Observation(ranges, shortest)``, cm: what the sensor reads.
        step: ``(gains, carry, t, Observation) -> (carry, Trace or None)``: the PID acts on
            ``shortest``; what the observation carries besides is not computed again.
        finish: ``(valid, carry) -> Summary``.
        nearest_range: ``(x, y, cos_heading, sin_heading) -> shortest``, ``observe``'s shortest
            range by ``sensor.nearest_hit_unrolled``, elementwise over arrays of robots (no noise).
        wall_terms: ``(x, y) -> (distance_sq, arc)``, each (num_walls, *x.shape): the per-wall
            terms of the step's geometry, elementwise over arrays of robots;
            None for a course of more than ``UNROLLED_WALLS`` walls (reduced as arrays).
    """

    init: object
    observe: object
    step: object
    finish: object
    nearest_range: object
    wall_terms: object


def _parts(p: SimParams, static: RolloutStatic, key, record: bool, layout: Layout) -> _Parts:
    """The rollout of one robot in the scenario ``p`` as ``_Parts``, sharing its constants."""
    dtype = p.dt.dtype
    c_worst = worst_step_cost(p, static)
    crash_cost = p.crash_weight * c_worst
    x0, y0, theta0 = p.start[0], p.start[1], p.start[2]

    ray_cos, ray_sin = jnp.cos(p.ray_angles), jnp.sin(p.ray_angles)

    def ray_directions(cos_heading, sin_heading):
        # The mount directions rotated by the heading: no trig per ray.
        return cos_heading * ray_cos - sin_heading * ray_sin, sin_heading * ray_cos + cos_heading * ray_sin

    def ray_origin(x, y, cos_heading, sin_heading):
        # sensor.origin rotated by the heading (the axle midpoint when it is (0, 0))
        if not static.offset_sensor:
            return x, y
        ox, oy = p.sensor_origin[0], p.sensor_origin[1]
        return x + cos_heading * ox - sin_heading * oy, y + sin_heading * ox + cos_heading * oy

    def sense(x, y, cos_heading, sin_heading, t):
        dir_x, dir_y = ray_directions(cos_heading, sin_heading)
        x, y = ray_origin(x, y, cos_heading, sin_heading)
        ranges = _sensor.cast_ray_directions(x, y, dir_x, dir_y, p.wall_start, p.wall_vec, p.max_range)
        if static.noisy:
            noise = jax.random.normal(jax.random.fold_in(key, t), ranges.shape, dtype)
            ranges = jnp.clip(ranges + p.noise_std * noise, 0.0, p.max_range)
        return ranges

    def nearest_range(x, y, cos_heading, sin_heading):
        # ray_directions one ray at a time: the same operations, on arrays shaped like x
        rays = [(ray_cos[r], ray_sin[r]) for r in range(ray_cos.shape[0])]
        dir_x = [cos_heading * c - sin_heading * s for c, s in rays]
        dir_y = [sin_heading * c + cos_heading * s for c, s in rays]
        x, y = ray_origin(x, y, cos_heading, sin_heading)
        if layout.walls is not None:  # the same bits, with the walls as constants
            return _sensor.nearest_hit_constant_walls(x, y, dir_x, dir_y, layout.walls, p.max_range)
        return _sensor.nearest_hit_unrolled(x, y, dir_x, dir_y, p.wall_start, p.wall_vec, p.max_range)

    dist0, along0 = _sensor.wall_distances_squared(x0, y0, p.wall_start, p.wall_vec, p.wall_inv_len2)
    error0 = jnp.min(sense(x0, y0, jnp.cos(theta0), jnp.sin(theta0), 0)) - p.setpoint
    zero = jnp.zeros((), dtype)
    cruise = p.speed / p.wheel_radius  # the robot starts driving straight at its speed
    carry0 = _Carry(
        x0,
        y0,
        theta0,
        (cruise, cruise) if static.lag else None,
        (jnp.cos(theta0), jnp.sin(theta0)) if static.small_turns else None,
        _controller.pid_init(error0),
        (error0,) * static.delay if static.delay else None,  # the readings before the start
        jnp.array(True),
        _arc_position(_nearest_followed(dist0, p), along0, p),
        (x0, y0),
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
        zero,
    )
    # For the behaviour measures: every wall end point, the direction of every wall (rad).
    wall_ends = jnp.concatenate([p.wall_start, p.wall_start + p.wall_vec])
    wall_direction = jnp.arctan2(p.wall_vec[:, 1], p.wall_vec[:, 0])
    clearance_sq = jnp.asarray(STRAIGHT_CLEARANCE * STRAIGHT_CLEARANCE, dtype)

    num_walls = p.wall_start.shape[0]

    def wall_terms(x, y):
        """(squared distance to each wall cm^2, arc position of each wall's closest point cm):
        two (num_walls, *x.shape) arrays, elementwise over arrays of robots (the terms
        ``geometry`` reduces; the same operations on each robot and wall)."""
        column = lambda a: a.reshape(a.shape + (1,) * jnp.ndim(x))  # noqa: E731  (W, ...) -> (W, ..., 1, ...)
        distance_sq, along = _sensor.wall_distances_squared(
            x, y, column(p.wall_start), column(p.wall_vec), column(p.wall_inv_len2)
        )
        return distance_sq, column(p.wall_arc) + along * column(p.wall_len)

    def geometry(x, y, terms=None):
        """(squared distance to the nearest wall cm^2, arc position on the nearest followed
        wall cm, that wall's direction rad, squared distance to the nearest wall end cm^2).
        ``terms``: ``wall_terms(x, y)`` where the caller has them (small courses only)."""
        if num_walls > UNROLLED_WALLS:
            distance_sq, along = _sensor.wall_distances_squared(
                x, y, p.wall_start, p.wall_vec, p.wall_inv_len2
            )
            nearest = _nearest_followed(distance_sq, p)
            arc, direction = _arc_position(nearest, along, p), jnp.sum(nearest * wall_direction)
            end_sq = jnp.min((x - wall_ends[:, 0]) ** 2 + (y - wall_ends[:, 1]) ** 2)
            return _least_over_walls(distance_sq), arc, direction, end_sq
        # The same reductions one wall at a time: the minimum as a tree, the argmin of
        # _nearest_followed as a chain of selects (the first of equals; with every followed
        # distance inf, wall 0, as argmin), and the one-hot sums of _arc_position and the
        # heading as the selected wall's term itself (a sum of one term and zeros is that
        # term). The per-wall terms stay one array expression (``wall_terms``): written out per
        # wall, the arc position rounded otherwise in the last bit.
        distance_sq, arc_all = wall_terms(x, y) if terms is None else terms
        masked = [jnp.where(p.followed[w] > 0, distance_sq[w], jnp.inf) for w in range(num_walls)]
        best, arc, direction = masked[0], arc_all[0], wall_direction[0]
        for w in range(1, num_walls):
            closer = masked[w] < best
            best = jnp.where(closer, masked[w], best)
            arc = jnp.where(closer, arc_all[w], arc)
            direction = jnp.where(closer, wall_direction[w], direction)
        ends = [(x - wall_ends[k, 0]) ** 2 + (y - wall_ends[k, 1]) ** 2 for k in range(wall_ends.shape[0])]
        return _least_over_walls(distance_sq), arc, direction, _least(ends)

    def init(gains):  # invalid gains (NaN, inf) run as zeros and score the worst fitness
        valid = jnp.all(jnp.isfinite(gains))
        return jnp.where(valid, gains, 0.0), valid, carry0

    def observe(carry: _Carry, t):
        ranges = sense(carry.x, carry.y, *_heading_cs(carry, static), t)
        return Observation(ranges, jnp.min(ranges))

    def step(gains, carry: _Carry, t, observation):
        ranges, shortest, heading, terms = observation
        least_sq, arc, followed_direction, end_sq = geometry(carry.x, carry.y, terms)
        wall_distance = jnp.sqrt(least_sq)
        alive = carry.alive & (wall_distance > p.body_radius)
        # Along the followed wall, but never more than the robot drove: where the nearest wall
        # changes (an inner corner) the closest point jumps ahead of the robot.
        chord = jnp.sqrt((carry.x - carry.previous[0]) ** 2 + (carry.y - carry.previous[1]) ** 2)
        advance = jnp.clip(_unwrap(arc - carry.arc, p.loop_length), -chord, chord)
        progress = carry.progress + jnp.where(alive, advance, 0.0)
        cos_heading, sin_heading = heading if heading is not None else _heading_cs(carry, static)
        error = shortest - p.setpoint
        if static.delay:  # the controller acts on the error sensed static.delay ticks ago
            acted, delayed = carry.delayed[0], (*carry.delayed[1:], error)
            if static.varied_delay:  # or fewer: delay - delay_skip ticks ago
                window = (*carry.delayed, error)
                for k in range(1, len(window)):
                    acted = jnp.where(p.delay_skip == k, window[k], acted)
        else:
            acted, delayed = error, None
        pid, u = _controller.pid_step(
            carry.pid, acted, gains, p.dt, p.integral_limit, p.output_limit, p.derivative_filter
        )
        # Wall on the right: too far (error > 0, u > 0) means turn right: the turn-rate command
        # is -u (REP 103, + counter-clockwise); export.DISCRETE_LAW states the same.
        if static.lag:
            right, left = _robot.wheel_speeds(p.speed, -u, p.wheel_base, p.wheel_radius)
            command = (
                jnp.clip(right, -p.max_wheel_speed, p.max_wheel_speed),
                jnp.clip(left, -p.max_wheel_speed, p.max_wheel_speed),
            )
        elif static.mismatched:  # ideal wheels of unequal radii: the body velocity they give
            right, left = _robot.wheel_speeds(p.speed, -u, p.wheel_base, p.wheel_radius)
            right = jnp.clip(right, -p.max_wheel_speed, p.max_wheel_speed) * p.wheel_scale[0]
            left = jnp.clip(left, -p.max_wheel_speed, p.max_wheel_speed) * p.wheel_scale[1]
            command = _robot.body_velocity(right, left, p.wheel_base, p.wheel_radius)
        else:  # ideal wheels: the body velocity the clamped wheels give
            command = _robot.saturate(p.speed, -u, p.wheel_base, p.wheel_radius, p.max_wheel_speed)
        x, y, theta, heading_cs, wheels, omega = _plant(
            carry.x, carry.y, carry.theta, cos_heading, sin_heading, carry.wheels, command, alive, p, static,
            layout.kept(t, _robot.small_angle_cos_sin),
        )  # fmt: skip
        time = t.astype(dtype) * p.dt
        error_cost = _step_cost(static.objective, error, time)
        live = alive.astype(dtype)
        effort = carry.effort + live * u * u
        step_cost = error_cost + p.effort_weight * u * u if static.effort else error_cost
        true_error = wall_distance - p.setpoint
        straight = (alive & (end_sq > clearance_sq)).astype(dtype)
        clamped = jnp.abs(u) >= p.output_limit * (1.0 - CLAMP_TOLERANCE)
        heading = jnp.remainder(carry.theta - followed_direction + jnp.pi, 2 * jnp.pi) - jnp.pi
        new = _Carry(
            x,
            y,
            theta,
            wheels,
            heading_cs if static.small_turns else None,
            pid,
            delayed,
            alive,
            arc,
            (carry.x, carry.y),
            progress,
            cost=carry.cost + jnp.where(alive, step_cost, crash_cost),
            objective=carry.objective + live * error_cost,
            effort=effort,
            true_sq=carry.true_sq + live * true_error * true_error,
            alive_steps=carry.alive_steps + live,
            lost_steps=carry.lost_steps + live * (error >= p.max_range - p.setpoint),
            straight_steps=carry.straight_steps + straight,
            clamped_steps=carry.clamped_steps + straight * clamped,
            heading_sq=carry.heading_sq + straight * heading * heading,
        )
        if not record:
            return new, None
        return new, Trace(
            carry.x, carry.y, carry.theta, ranges, error, omega, u, wall_distance, ~alive, progress
        )

    def finish(valid, final: _Carry) -> Summary:
        steps = jnp.asarray(static.steps, dtype)
        target = p.min_progress * p.speed * steps * p.dt
        shortfall = jnp.clip(1.0 - final.progress / jnp.where(target > 0, target, 1.0), 0.0, 1.0)
        shortfall = jnp.where(target > 0, shortfall, 0.0)
        fitness = final.cost / steps + p.stall_weight * c_worst * shortfall
        worst = worst_fitness(p, static)
        objective = final.objective / jnp.maximum(final.alive_steps, 1.0)
        if static.objective == "rmse":
            fitness, objective = jnp.sqrt(fitness), jnp.sqrt(objective)
        fitness = jnp.where(valid & jnp.isfinite(fitness), fitness, worst)
        return Summary(
            fitness=fitness,
            objective=jnp.where(valid, objective, worst),
            effort=final.effort / jnp.maximum(final.alive_steps, 1.0),
            true_mse=final.true_sq / jnp.maximum(final.alive_steps, 1.0),
            crashed=~final.alive | ~valid,
            crash_step=jnp.where(valid, final.alive_steps, 0.0).astype(jnp.int32),
            lost_steps=final.lost_steps.astype(jnp.int32),
            progress=final.progress,
            straight_steps=final.straight_steps.astype(jnp.int32),
            clamp_fraction=final.clamped_steps / jnp.maximum(final.straight_steps, 1.0),
            heading_rms=jnp.sqrt(final.heading_sq / jnp.maximum(final.straight_steps, 1.0)),
        )

    small = num_walls <= UNROLLED_WALLS
    return _Parts(init, observe, step, finish, nearest_range, wall_terms if small else None)
