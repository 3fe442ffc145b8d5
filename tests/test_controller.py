"""The PID controller, worked by hand."""

import jax
import jax.numpy as jnp
import pytest

from wfjax.sim import controller as _controller


def run(errors, gains, dt, integral_limit=1e9, output_limit=1e9, derivative_filter=0.0):
    with jax.enable_x64(True):
        state = _controller.pid_init(jnp.float64(errors[0]))
        outputs = []
        for e in errors:
            state, u = _controller.pid_step(
                state,
                jnp.float64(e),
                jnp.asarray(gains, jnp.float64),
                dt,
                integral_limit,
                output_limit,
                derivative_filter,
            )
            outputs.append(float(u))
    return outputs, state


def test_pid_sequence_by_hand():
    # Kp=2, Ki=0.5, Kd=0.1, dt=0.1, errors 1, 2, -1:
    # t0: I=0.1, D=0 (no kick)        u = 2 + 0.05 + 0     = 2.05
    # t1: I=0.3, D=(2-1)/0.1=10       u = 4 + 0.15 + 1.0   = 5.15
    # t2: I=0.2, D=(-1-2)/0.1=-30     u = -2 + 0.10 - 3.0  = -4.90
    outputs, _ = run([1.0, 2.0, -1.0], (2.0, 0.5, 0.1), 0.1)
    assert outputs == pytest.approx([2.05, 5.15, -4.90])


def test_anti_windup_clamps_the_integral():
    # A constant error of 10 for 10 steps of 0.5 s would integrate to 50; clamp at 3.
    outputs, state = run([10.0] * 10, (0.0, 1.0, 0.0), 0.5, integral_limit=3.0)
    assert float(state.integral) == pytest.approx(3.0)
    assert outputs[-1] == pytest.approx(3.0)
    # and it unwinds at once when the error changes sign: 3 - 2 * 0.5 = 2
    outputs, state = run([10.0] * 10 + [-2.0], (0.0, 1.0, 0.0), 0.5, integral_limit=3.0)
    assert outputs[-1] == pytest.approx(2.0)


def test_output_clamp():
    outputs, _ = run([100.0, -100.0], (1.0, 0.0, 0.0), 0.1, output_limit=4.0)
    assert outputs == pytest.approx([4.0, -4.0])


def test_derivative_filter_first_order_low_pass():
    # tau = 0.1, dt = 0.1: blend = 0.5. Errors 0, 1, 1: raw D = 0, 10, 0 -> filtered 0, 5, 2.5.
    outputs, _ = run([0.0, 1.0, 1.0], (0.0, 0.0, 1.0), 0.1, derivative_filter=0.1)
    assert outputs == pytest.approx([0.0, 5.0, 2.5])
