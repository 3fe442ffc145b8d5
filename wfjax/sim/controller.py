"""PID controller on the wall-distance error (cm) with output and integral clamps."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class PIDState(NamedTuple):
    """Controller memory.

    Attributes:
        integral: () clamped integral of the error, cm s.
        previous_error: () error at the previous step, cm.
        derivative: () low-pass filtered derivative of the error, cm/s.
    """

    integral: jnp.ndarray
    previous_error: jnp.ndarray
    derivative: jnp.ndarray


def pid_init(error):
    """Start with an empty integral and no derivative kick on the first step."""
    zero = jnp.zeros_like(error)
    return PIDState(integral=zero, previous_error=error, derivative=zero)


def pid_step(state, error, gains, dt, integral_limit, output_limit, derivative_filter=0.0):
    """One PID update.

    ``u = Kp e + Ki I + Kd D``, where ``I`` is the integral of the error clamped to
    +-integral_limit (anti-windup by clamping), ``D`` is the backward difference
    ``(e - e_prev) / dt`` passed through a first-order low-pass filter of time constant
    ``derivative_filter`` (s; 0 is the raw difference), and ``u`` is clamped to
    +-output_limit.

    Args:
        state: PIDState. error: () cm. gains: (3,) (Kp, Ki, Kd).
        dt: s. integral_limit: cm s. output_limit: output units (rad/s).
        derivative_filter: s.

    Returns:
        (new state, clamped output u).
    """
    integral = jnp.clip(state.integral + error * dt, -integral_limit, integral_limit)
    raw = (error - state.previous_error) / dt
    blend = dt / (derivative_filter + dt)
    derivative = state.derivative + blend * (raw - state.derivative)
    u = gains[0] * error + gains[1] * integral + gains[2] * derivative
    return PIDState(integral, error, derivative), jnp.clip(u, -output_limit, output_limit)
