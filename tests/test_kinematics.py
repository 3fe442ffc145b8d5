"""Robot kinematics against closed forms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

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


FAR = wfjax.CourseConfig(preset="custom", polyline=((5000.0, 0.0), (5000.0, 10.0)), start=(0.0, 0.0, 0.0))
KP = 0.01  # far from every wall every ray misses: u = 0.01 * (100 - 20) = 0.8 -> omega = -0.8 rad/s


def far_run(integrator, motor_tau):
    cfg = wfjax.TuneConfig(
        course=FAR,
        robot=wfjax.RobotConfig(motor_tau=motor_tau),
        simulation=wfjax.SimulationConfig(steps=300, precision="float64", integrator=integrator),
    )
    return wfjax.simulate((KP, 0.0, 0.0), cfg)


def test_exact_arcs_with_ideal_wheels_lie_on_the_true_circle():
    # A constant turn rate: the exact model's poses lie on the circle of radius v / omega = 25 cm
    # centred at (0, -25), whatever the step.
    tr = far_run("exact", 0.0)
    np.testing.assert_allclose(tr.turn_rate, -0.8)
    np.testing.assert_allclose(np.diff(tr.theta), -0.8 * 0.05, atol=1e-12)
    np.testing.assert_allclose(np.hypot(tr.x, tr.y + 25.0), 25.0, rtol=1e-9)


def test_euler_steps_lie_on_the_inscribed_polygon_circle():
    # The Euler model: the regular polygon's circle of the Euler test above.
    tr = far_run("euler", 0.0)
    radius = 20.0 * 0.05 / (2 * math.sin(0.8 * 0.05 / 2))
    centre = np.array([20.0 * 0.05 / 2, -20.0 * 0.05 / 2 / math.tan(0.8 * 0.05 / 2)])
    np.testing.assert_allclose(np.hypot(tr.x - centre[0], tr.y - centre[1]), radius, rtol=1e-9)


def test_motor_lag_turn_rate_closed_form():
    # Wheels start straight (omega 0) and lag the held command -0.8 rad/s with tau = 0.2 s: the
    # mean turn rate over control period k is -0.8 (1 - tau / dt (1 - d) d^k), d = exp(-dt / tau).
    tau, dt = 0.2, 0.05
    tr = far_run("exact", tau)
    d = math.exp(-dt / tau)
    k = np.arange(len(tr.turn_rate))
    np.testing.assert_allclose(tr.turn_rate, -0.8 * (1 - tau / dt * (1 - d) * d**k), rtol=1e-9, atol=1e-12)
    # and the heading is its integral
    np.testing.assert_allclose(np.diff(tr.theta), tr.turn_rate[:-1] * dt, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("omega", [0.0, 1e-9, 1e-4, 0.3, -2.0, 12.0])
def test_arc_step_matches_a_fine_euler_reference(omega):
    # One exact step against 200,000 forward-Euler steps of the same motion (float64).
    v, dt, theta = 20.0, 0.5, 0.7
    with jax.enable_x64(True):
        got = _robot.arc_step(1.0, 2.0, theta, math.cos(theta), math.sin(theta), v, omega, dt)
    x, y, th = 1.0, 2.0, theta
    n = 200_000
    h = dt / n
    for _ in range(0, n, 1000):  # vectorised in blocks of 1000 sub-steps
        ths = th + omega * h * np.arange(1000)
        x += float(np.sum(v * np.cos(ths) * h))
        y += float(np.sum(v * np.sin(ths) * h))
        th += omega * h * 1000
    np.testing.assert_allclose([float(g) for g in got], [x, y, th], rtol=0, atol=2e-4)


def test_arc_step_is_smooth_and_finite_as_omega_goes_to_zero():
    with jax.enable_x64(True):

        def end_x(omega):
            return _robot.arc_step(0.0, 0.0, 0.0, 1.0, 0.0, 20.0, omega, 0.05)[1]

        grads = [float(jax.grad(end_x)(w)) for w in (0.0, 1e-12, 1e-6)]
        # y = v dt sin(w dt / 2) sinc... -> dy/dw at 0 is v dt^2 / 2
        np.testing.assert_allclose(grads, 20.0 * 0.05**2 / 2, rtol=1e-6)
        for w in (0.0, 1e-30, 1e-8):
            assert all(np.isfinite(float(c)) for c in _robot.arc_step(0.0, 0.0, 0.0, 1.0, 0.0, 20.0, w, 0.05))


def test_wheel_lag_matches_the_ode_integrated_finely():
    tau, dt = 0.05, 0.03
    decay, mean_factor = _robot.lag_coefficients(tau, dt)
    end, mean = _robot.wheel_lag(2.0, 10.0, decay, mean_factor)
    n = 100_000  # the ODE d w / dt = (10 - w) / tau by 1e5 forward-Euler steps
    h = dt / n
    w, total = 2.0, 0.0
    for _ in range(n):
        total += w * h
        w += h * (10.0 - w) / tau
    assert float(end) == pytest.approx(w, rel=1e-4)
    assert float(mean) == pytest.approx(total / dt, rel=1e-4)
    assert _robot.lag_coefficients(0.0, dt) == (0.0, 0.0)  # ideal wheels follow at once


@given(st.floats(-_robot.SMALL_TURN, _robot.SMALL_TURN, allow_nan=False))
def test_small_angle_cos_sin_is_cos_and_sin_to_float64_rounding(a):
    with jax.enable_x64(True):
        c, s = _robot.small_angle_cos_sin(jnp.float64(a))
    assert abs(float(c) - math.cos(a)) < 5e-12 and abs(float(s) - math.sin(a)) < 5e-12


def test_carried_heading_equals_the_trig_heading_in_float64():
    # The default model carries cos/sin of the heading and rotates them by each turn; the same
    # rollout computing cos/sin of the heading afresh every step agrees to float64 rounding.
    cfg = wfjax.TuneConfig(simulation=wfjax.SimulationConfig(precision="float64"))
    with jax.enable_x64(True):
        params, static = wfjax.sim.sim_params(cfg, jnp.float64)
        assert static.small_turns
        gains = jnp.array([0.3, 0.05, 0.3])
        carried = wfjax.sim.rollout(gains, params, static, record=True)[1]
        fresh = wfjax.sim.rollout(gains, params, static._replace(small_turns=False), record=True)[1]
    for name in ("x", "y", "theta", "error"):
        np.testing.assert_allclose(getattr(carried, name), getattr(fresh, name), rtol=1e-9, atol=1e-9)


def test_fast_turning_robots_keep_the_trig_heading():
    # 0.2 s control period: the clamped wheels can turn 2.1 rad within a step, past SMALL_TURN
    slow = wfjax.TuneConfig(simulation=wfjax.SimulationConfig(dt=0.2, steps=200))
    assert not wfjax.sim.sim_params(slow)[1].small_turns
    ideal = wfjax.TuneConfig(robot=wfjax.RobotConfig(motor_tau=0.0))
    assert not wfjax.sim.sim_params(ideal)[1].small_turns  # ideal wheels: the exact arc step


@pytest.mark.parametrize("motor_tau", [0.0, 0.05])
@pytest.mark.parametrize("mismatch", [0.02, -0.01])
def test_mismatched_wheels_drift_on_the_closed_form_circle(motor_tau, mismatch):
    # Zero gains, far from every wall: both wheels at speed / R (where they start, so the lag
    # never acts), but they roll with radii R (1 +- m / 2): the body turns at speed m / L rad/s
    # (left for a larger right wheel) at the same forward speed, on a circle of radius L / m.
    cfg = wfjax.TuneConfig(
        course=FAR,
        robot=wfjax.RobotConfig(motor_tau=motor_tau, wheel_radius_mismatch=mismatch),
        simulation=wfjax.SimulationConfig(steps=300, precision="float64"),
    )
    tr = wfjax.simulate((0.0, 0.0, 0.0), cfg)
    rate = 20.0 * mismatch / 10.0
    np.testing.assert_allclose(tr.theta, rate * tr.t, atol=1e-9)
    radius = 10.0 / mismatch
    np.testing.assert_allclose(tr.x, radius * np.sin(rate * tr.t), atol=1e-7)
    np.testing.assert_allclose(tr.y, radius * (1 - np.cos(rate * tr.t)), atol=1e-7)
