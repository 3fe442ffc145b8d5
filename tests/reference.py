"""Slow, obviously-correct NumPy references of the simulator.

Written to be read, not to be fast: plain Python loops, float64, no shared code with
the JAX implementation. Tests check wfjax against them; the benchmark times them as
"what a Python user would write instead" (one candidate at a time, as MATLAB code is).
"""

from __future__ import annotations

import math

import numpy as np


def ray_range(x, y, heading, walls, max_range):
    """Distance along one ray (absolute direction ``heading``, rad) to the first wall.

    Solves ``origin + t d = a + u (b - a)`` for every wall with ``np.linalg.solve``;
    a singular system (parallel ray) is a miss. Returns ``max_range`` on a miss.
    """
    d = np.array([math.cos(heading), math.sin(heading)])
    best = math.inf
    for a, b in walls:
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        m = np.column_stack([d, a - b])  # t d - u (b - a) = a - origin
        if abs(np.linalg.det(m)) < 1e-9:
            continue
        t, u = np.linalg.solve(m, a - np.array([x, y]))
        if t >= 0.0 and 0.0 <= u <= 1.0:
            best = min(best, t)
    return min(best, max_range)


def point_wall_distance(x, y, a, b):
    """Distance from (x, y) to the segment a-b and the closest point's fraction along it."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    p = np.array([x, y])
    s = b - a
    u = float(np.clip(np.dot(p - a, s) / np.dot(s, s), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + u * s))), u


def rollout(gains, cfg):
    """Simulate one candidate exactly as documented in ``wfjax.sim.rollout``.

    Args:
        gains: (3,) Kp, Ki, Kd. cfg: TuneConfig (noise-free).

    Returns:
        dict with fitness, objective, effort, true_mse, crashed, crash_step, lost_steps, progress.
    """
    kp, ki, kd = (float(g) for g in gains)
    geo = cfg.geometry
    walls = [(w[0], w[1]) for w in geo.walls]
    followed = list(geo.followed)
    lengths = [float(np.linalg.norm(walls[k][1] - walls[k][0])) for k in range(len(walls))]
    arc_start = {}
    total = 0.0
    for k in followed:
        arc_start[k] = total
        total += lengths[k]
    loop = total if geo.closed else 0.0
    r, s, c, m = cfg.robot, cfg.sensor, cfg.controller, cfg.simulation
    worst_error = max(s.max_range - c.setpoint, c.setpoint)
    duration = m.steps * m.dt

    def step_cost(error, time):
        if m.objective in ("mse", "rmse"):
            return error**2
        if m.objective == "iae":
            return abs(error)
        return time * abs(error)

    c_worst = step_cost(worst_error, duration)
    crash_cost = m.crash_weight * c_worst

    def arc_position(x, y):
        best_k, best_d, best_u = None, math.inf, 0.0
        for k in followed:
            d, u = point_wall_distance(x, y, *walls[k])
            if d < best_d:
                best_k, best_d, best_u = k, d, u
        return arc_start[best_k] + best_u * lengths[best_k]

    def sensed(x, y, theta):
        return min(ray_range(x, y, theta + a, walls, s.max_range) for a in s.angles)

    substeps = max(m.substeps, math.ceil(r.speed * m.dt / (r.body_radius / 2) - 1e-9))
    h = m.dt / substeps
    cruise = r.speed / r.wheel_radius
    wheels = [cruise, cruise]  # actual right, left wheel speeds (rad/s)

    def touching(x, y):
        return min(point_wall_distance(x, y, a, b)[0] for a, b in walls) <= r.body_radius

    def move(x, y, theta, v, omega):
        """One sub-step of h seconds at constant (v, omega)."""
        if m.integrator == "euler":
            return x + v * math.cos(theta) * h, y + v * math.sin(theta) * h, theta + omega * h
        if omega == 0.0:
            return x + v * math.cos(theta) * h, y + v * math.sin(theta) * h, theta
        # the circle of radius v / omega: exact
        new_theta = theta + omega * h
        return (
            x + v / omega * (math.sin(new_theta) - math.sin(theta)),
            y - v / omega * (math.cos(new_theta) - math.cos(theta)),
            new_theta,
        )

    def lag(actual, command):
        """(end, mean) of a first-order lag towards command over h seconds."""
        if r.motor_tau == 0:
            return command, command
        end = command + (actual - command) * math.exp(-h / r.motor_tau)
        mean = command + (actual - command) * r.motor_tau / h * (1 - math.exp(-h / r.motor_tau))
        return end, mean

    def lagged_motion(x, y, theta, wheels, command, intervals=128):
        """h seconds of lagging wheels. Each wheel's speed is on its exponential, so the heading
        is known in closed form; the position integral of v(s) (cos, sin) theta(s) is taken by
        composite Simpson's rule on ``intervals`` intervals (error about 1e-9 cm per step)."""
        tau = r.motor_tau

        def wheel(k, s):
            return command[k] + (wheels[k] - command[k]) * math.exp(-s / tau)

        def heading(s):  # theta + integral of R (wr - wl) / L over [0, s]
            turn = (command[0] - command[1]) * s + (
                (wheels[0] - command[0]) - (wheels[1] - command[1])
            ) * tau * (1 - math.exp(-s / tau))
            return theta + r.wheel_radius * turn / r.wheel_base

        def velocity(s):
            v = r.wheel_radius * (wheel(0, s) + wheel(1, s)) / 2
            return v * math.cos(heading(s)), v * math.sin(heading(s))

        delta = h / intervals
        dx = dy = 0.0
        for j in range(intervals + 1):
            weight = 1 if j in (0, intervals) else (4 if j % 2 else 2)
            vx, vy = velocity(j * delta)
            dx += weight * vx
            dy += weight * vy
        return x + dx * delta / 3, y + dy * delta / 3, heading(h), [wheel(0, h), wheel(1, h)]

    x, y, theta = (float(v) for v in geo.start)
    previous_error = sensed(x, y, theta) - c.setpoint
    integral = 0.0
    derivative = 0.0
    blend = m.dt / (c.derivative_filter + m.dt)
    alive = True
    arc = arc_position(x, y)
    previous = (x, y)
    progress = cost = objective = true_sq = effort = 0.0
    alive_steps = lost_steps = 0
    for t in range(m.steps):
        wall_distance = min(point_wall_distance(x, y, a, b)[0] for a, b in walls)
        alive = alive and wall_distance > r.body_radius
        new_arc = arc_position(x, y)
        if alive:
            delta = new_arc - arc
            if loop > 0:
                delta -= loop * round(delta / loop)
            driven = math.hypot(x - previous[0], y - previous[1])  # no more than the robot drove
            progress += min(max(delta, -driven), driven)
        arc = new_arc
        previous = (x, y)
        error = sensed(x, y, theta) - c.setpoint
        integral = min(max(integral + error * m.dt, -c.integral_limit), c.integral_limit)
        derivative += blend * ((error - previous_error) / m.dt - derivative)
        u = kp * error + ki * integral + kd * derivative
        previous_error = error
        u = min(max(u, -c.output_limit), c.output_limit)
        omega_cmd = -u
        right = (r.speed + omega_cmd * r.wheel_base / 2) / r.wheel_radius
        left = (r.speed - omega_cmd * r.wheel_base / 2) / r.wheel_radius
        right = min(max(right, -r.max_wheel_speed), r.max_wheel_speed)
        left = min(max(left, -r.max_wheel_speed), r.max_wheel_speed)
        if alive:
            for k in range(substeps):
                if k > 0 and touching(x, y):
                    break  # stopped against the wall; the next step records the collision
                if r.motor_tau > 0 and m.integrator == "exact":
                    x, y, theta, wheels = lagged_motion(x, y, theta, wheels, (right, left))
                    continue
                (end_r, mean_r), (end_l, mean_l) = lag(wheels[0], right), lag(wheels[1], left)
                wheels = [end_r, end_l]
                v = r.wheel_radius * (mean_r + mean_l) / 2
                omega = r.wheel_radius * (mean_r - mean_l) / r.wheel_base
                x, y, theta = move(x, y, theta, v, omega)
            cost += step_cost(error, t * m.dt) + m.effort_weight * u**2
            objective += step_cost(error, t * m.dt)
            effort += u**2
            true_sq += (wall_distance - c.setpoint) ** 2
            alive_steps += 1
            lost_steps += error >= s.max_range - c.setpoint
        else:
            cost += crash_cost
    target = m.min_progress * r.speed * duration
    shortfall = min(max(1.0 - progress / target, 0.0), 1.0) if target > 0 else 0.0
    fitness = cost / m.steps + m.stall_weight * c_worst * shortfall
    objective /= max(alive_steps, 1)
    if m.objective == "rmse":
        fitness, objective = math.sqrt(fitness), math.sqrt(objective)
    return {
        "fitness": fitness,
        "objective": objective,
        "effort": effort / max(alive_steps, 1),
        "true_mse": true_sq / max(alive_steps, 1),
        "crashed": not alive,
        "crash_step": alive_steps,
        "lost_steps": lost_steps,
        "progress": progress,
    }


def segments_cross(a, b, c, d) -> bool:
    """Whether segments ab and cd share a point (touching included), float64."""

    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    def on(p, q, r):  # r on segment pq, given collinear
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 != o2 and o3 != o4:
        return True
    return any(
        o == 0 and on(p, q, r) for o, p, q, r in ((o1, a, b, c), (o2, a, b, d), (o3, c, d, a), (o4, c, d, b))
    )
