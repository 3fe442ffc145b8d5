"""Differential-drive kinematics of the paper's robot (cm, s, rad).

The paper's eq. (3)-(6) are dimensionally inconsistent (v = (wr + wl) / 2R,
w = (wr - wl) / 2RL). wfjax uses the standard relations instead:
``v = R (wr + wl) / 2``, ``w = R (wr - wl) / L`` and their inverse
``wr = (v + w L / 2) / R``, ``wl = (v - w L / 2) / R``.
"""

from __future__ import annotations

import jax.numpy as jnp


def wheel_speeds(speed, omega, wheel_base, wheel_radius):
    """Body velocities -> wheel angular speeds.

    Args:
        speed: linear velocity v, cm/s. omega: angular velocity, rad/s.
        wheel_base: L, cm. wheel_radius: R, cm.

    Returns:
        (right, left) wheel angular speeds, rad/s.
    """
    half = 0.5 * omega * wheel_base
    return (speed + half) / wheel_radius, (speed - half) / wheel_radius


def body_velocity(right, left, wheel_base, wheel_radius):
    """Wheel angular speeds (rad/s) -> (v cm/s, omega rad/s)."""
    return (
        0.5 * wheel_radius * (right + left),
        wheel_radius * (right - left) / wheel_base,
    )


def saturate(speed, omega, wheel_base, wheel_radius, max_wheel_speed):
    """Clamp each wheel to +-max_wheel_speed (rad/s); return the resulting (v, omega)."""
    right, left = wheel_speeds(speed, omega, wheel_base, wheel_radius)
    right = jnp.clip(right, -max_wheel_speed, max_wheel_speed)
    left = jnp.clip(left, -max_wheel_speed, max_wheel_speed)
    return body_velocity(right, left, wheel_base, wheel_radius)


def euler_step(x, y, theta, speed, omega, dt):
    """Pose update eq. (2) as a forward-Euler step of ``dt`` s."""
    return euler_step_cs(x, y, theta, jnp.cos(theta), jnp.sin(theta), speed, omega, dt)


def euler_step_cs(x, y, theta, cos_theta, sin_theta, speed, omega, dt):
    """``euler_step`` with the heading's cosine and sine already computed."""
    return (
        x + speed * cos_theta * dt,
        y + speed * sin_theta * dt,
        theta + omega * dt,
    )
