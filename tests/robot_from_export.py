"""A robot integrator's re-implementation of an exported controller, from the file alone.

Reads the dict of ``wfjax export --format json`` (any units) and drives the course it
describes with its own NumPy robot: rays against segments, the exported discrete law as
written in the file's ``law``, each wheel's first-order lag and the unicycle integrated by
RK4 on fine sub-steps (no closed forms shared with wfjax). Nothing from wfjax is imported.
"""

from __future__ import annotations

import math

import numpy as np


def cast(ox, oy, heading, angles, walls, max_range):
    """(num_rays,) ranges from (ox, oy) along heading + angles to the nearest wall segment."""
    ranges = np.full(len(angles), max_range)
    for k, angle in enumerate(angles):
        dx, dy = math.cos(heading + angle), math.sin(heading + angle)
        for x1, y1, x2, y2 in walls:
            sx, sy = x2 - x1, y2 - y1
            denom = dx * sy - dy * sx
            if abs(denom) < 1e-12:
                continue  # parallel: no hit
            wx, wy = x1 - ox, y1 - oy
            t = (wx * sy - wy * sx) / denom  # along the ray
            s = (wx * dy - wy * dx) / denom  # along the wall
            if t >= 0.0 and -1e-12 <= s <= 1.0 + 1e-12:
                ranges[k] = min(ranges[k], t)
    return ranges


def wall_distance(x, y, walls):
    best = math.inf
    for x1, y1, x2, y2 in walls:
        sx, sy = x2 - x1, y2 - y1
        s = min(max(((x - x1) * sx + (y - y1) * sy) / (sx * sx + sy * sy), 0.0), 1.0)
        best = min(best, math.hypot(x - x1 - s * sx, y - y1 - s * sy))
    return best


class Controller:
    """The exported law, line by line (``law`` in the file)."""

    def __init__(self, c: dict):
        self.c = c
        self.readings: list[float] = []

    def step(self, reading: float) -> tuple[float, float, float]:
        """One tick on the shortest range: (u, right, left) wheel commands."""
        c = self.c
        t = c["control_period"]
        if not self.readings:  # readings before tick 0 equal r_0
            self.readings = [reading] * (c["latency_periods"] + 1)
        self.readings = [*self.readings[1:], reading]
        e = self.readings[0] - c["setpoint"]
        if not hasattr(self, "integral"):
            self.integral, self.derivative, self.previous = 0.0, 0.0, e
        self.integral = min(max(self.integral + e * t, -c["integral_limit"]), c["integral_limit"])
        self.derivative += t / (c["derivative_filter"] + t) * ((e - self.previous) / t - self.derivative)
        self.previous = e
        u = c["kp"] * e + c["ki"] * self.integral + c["kd"] * self.derivative
        u = min(max(u, -c["output_limit"]), c["output_limit"])
        limit = c["max_wheel_speed"]
        right = (c["speed"] - u * c["wheel_base"] / 2) / c["wheel_radius"]
        left = (c["speed"] + u * c["wheel_base"] / 2) / c["wheel_radius"]
        return u, min(max(right, -limit), limit), min(max(left, -limit), limit)


def _derivative(state, command, c):
    x, y, theta, right, left = state
    tau = c["motor_tau"]
    mismatch = c.get("wheel_radius_mismatch", 0.0)  # the plant's wheels, not the law's radius
    rolled_right, rolled_left = right * (1 + mismatch / 2), left * (1 - mismatch / 2)
    v = c["wheel_radius"] * (rolled_right + rolled_left) / 2
    omega = c["wheel_radius"] * (rolled_right - rolled_left) / c["wheel_base"]
    dr = (command[0] - right) / tau if tau > 0 else 0.0
    dl = (command[1] - left) / tau if tau > 0 else 0.0
    return np.array([v * math.cos(theta), v * math.sin(theta), omega, dr, dl])


def drive(exported: dict, substeps: int = 20) -> dict:
    """Drive the exported course: fitness (the file's ``fitness`` rule), crashed, u, errors."""
    c, course = exported["controller"], exported["course"]
    walls = course["walls"]
    x, y, theta = course["start"]
    cruise = c["speed"] / c["wheel_radius"]
    state = np.array([x, y, theta, cruise, cruise])
    controller = Controller(c)
    t = c["control_period"]
    h = t / substeps
    costs, us, errors, rights, lefts = [], [], [], [], []
    crashed = False
    for k in range(course["steps"]):
        x, y, theta = state[:3]
        if wall_distance(x, y, walls) <= c["body_radius"]:
            crashed = True
            break
        ox, oy = c["sensor_origin"]
        origin_x = x + math.cos(theta) * ox - math.sin(theta) * oy
        origin_y = y + math.sin(theta) * ox + math.cos(theta) * oy
        reading = float(cast(origin_x, origin_y, theta, c["ray_angles"], walls, c["max_range"]).min())
        u, right, left = controller.step(reading)
        if c["motor_tau"] <= 0:  # ideal wheels: at the command at once
            state[3:] = right, left
        error = reading - c["setpoint"]
        cost = {"mse": error * error, "rmse": error * error, "iae": abs(error), "itae": k * t * abs(error)}
        costs.append(cost[course["objective"]] + course["effort_weight"] * u * u)
        us.append(u), errors.append(error), rights.append(right), lefts.append(left)
        for _ in range(substeps):  # RK4 with the command held
            k1 = _derivative(state, (right, left), c)
            k2 = _derivative(state + h / 2 * k1, (right, left), c)
            k3 = _derivative(state + h / 2 * k2, (right, left), c)
            k4 = _derivative(state + h * k3, (right, left), c)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    fitness = float(np.mean(costs)) if costs else math.inf
    if course["objective"] == "rmse":
        fitness = math.sqrt(fitness)
    return {
        "fitness": fitness,
        "crashed": crashed,
        "u": np.asarray(us),
        "error": np.asarray(errors),
        "right": np.asarray(rights),
        "left": np.asarray(lefts),
    }
