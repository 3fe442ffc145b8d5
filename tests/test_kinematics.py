"""Robot kinematics against closed forms."""

import math

import jax
import numpy as np
import pytest

import wfjax
from wfjax.sim import robot as _robot


def test_wheel_speed_relations_are_the_standard_ones():
    # v = R (wr + wl) / 2, w = R (wr - wl) / L, with L = 10 cm and R = 3.5 cm.
    right, left = _robot.wheel_speeds(20.0, 1.0, 10.0, 3.5)
    assert float(right) == pytest.approx((20 + 5) / 3.5)
    assert float(left) == pytest.approx((20 - 5) / 3.5)
    v, w = _robot.body_velocity(right, left, 10.0, 3.5)
    assert (float(v), float(w)) == pytest.approx((20.0, 1.0))


def test_wheel_saturation_limits_each_wheel():
    # omega = 10 rad/s at 20 cm/s asks the right wheel for (20 + 50) / 3.5 = 20 rad/s.
    v, w = _robot.saturate(20.0, 10.0, 10.0, 3.5, 15.0)
    right, left = _robot.wheel_speeds(v, w, 10.0, 3.5)
    assert float(right) == pytest.approx(15.0)
    assert float(left) == pytest.approx((20 - 50) / 3.5)


def test_euler_circle_closed_form():
    # Forward Euler with constant (v, w): the points are vertices of a regular polygon
    # inscribed in a circle of radius v dt / (2 sin(w dt / 2)), which tends to v / w.
    v, w, dt = 20.0, 0.8, 0.05
    x, y, th = 0.0, 0.0, 0.0
    points = []
    with jax.enable_x64(True):
        for _ in range(400):
            x, y, th = _robot.euler_step(x, y, th, v, w, dt)
            points.append((float(x), float(y)))
    pts = np.array(points)
    chord_radius = v * dt / (2 * math.sin(w * dt / 2))
    # centre: the perpendicular bisector construction for the first chord from the origin
    centre = np.array([v * dt / 2, v * dt / 2 / math.tan(w * dt / 2)])
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), chord_radius, rtol=1e-9)
    assert chord_radius == pytest.approx(v / w, rel=1e-3)


def test_simulated_straight_line_and_circle():
    # Zero gains: omega = 0, a straight line at constant speed along the straight wall.
    cfg = wfjax.TuneConfig(
        course=wfjax.CourseConfig(preset="straight"),
        simulation=wfjax.SimulationConfig(steps=200, precision="float64"),
    )
    tr = wfjax.simulate((0.0, 0.0, 0.0), cfg)
    np.testing.assert_allclose(tr.x, 20.0 * tr.t, atol=1e-9)
    np.testing.assert_allclose(tr.y, 20.0)
    np.testing.assert_allclose(tr.theta, 0.0)
    # Far from every wall every ray misses, e = max_range - setpoint is constant, and
    # Kp alone gives a constant turn rate: a circle of radius v / omega (closed form above).
    far = wfjax.CourseConfig(preset="custom", polyline=((5000.0, 0.0), (5000.0, 10.0)), start=(0.0, 0.0, 0.0))
    cfg = wfjax.TuneConfig(course=far, simulation=wfjax.SimulationConfig(steps=300, precision="float64"))
    kp = 0.01  # u = 0.01 * (100 - 20) = 0.8 -> omega = -0.8 rad/s (a right turn)
    tr = wfjax.simulate((kp, 0.0, 0.0), cfg)
    np.testing.assert_allclose(tr.omega, -0.8)
    np.testing.assert_allclose(np.diff(tr.theta), -0.8 * 0.05, atol=1e-12)
    radius = 20.0 * 0.05 / (2 * math.sin(0.8 * 0.05 / 2))
    centre = np.array([20.0 * 0.05 / 2, -20.0 * 0.05 / 2 / math.tan(0.8 * 0.05 / 2)])
    np.testing.assert_allclose(np.hypot(tr.x - centre[0], tr.y - centre[1]), radius, rtol=1e-9)
