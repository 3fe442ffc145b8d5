"""Gradients of the fitness with respect to the PID gains, by ``jax.grad`` through the rollout.

How the gradient is taken where the simulation is not smooth (a documented choice): it is
the exact derivative of the branch that the simulation takes, computed on the very
fitness that ``evaluate`` returns; nothing is smoothed.

- ``min`` over rays and walls: the derivative flows to the ray/wall that is the minimum;
- clamps (output, integral, wheel speeds, the shortfall): zero where a clamp is active;
- the collision switch and ``where`` masks: the derivative of the branch taken;
- rounding in the lap unwrapping: zero.

So in a smooth region (no clamp switching, no change of the nearest wall, no collision)
it equals the derivative of ``evaluate`` and agrees with central finite differences; at
a kink it is one of the one-sided derivatives. Through long chaotic runs (a robot that
chatters at corners) gradients can be large and uninformative: use them to polish a good
solution (``aca+adam``), not to search from scratch.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import _evaluate, _rollout
from wfjax._config import TuneConfig


def value_and_gradient_batch(gains, params, static, key):
    """(N, 3) gains -> ((N,) fitness, (N, 3) d fitness / d gains); traceable.

    Candidates are independent, so the gradient of each fitness is the vector-Jacobian
    product of the batch with a vector of ones.
    """
    fitness, pullback = jax.vjp(lambda g: _evaluate.batch_summaries(g, params, static, key).fitness, gains)
    (gradient,) = pullback(jnp.ones_like(fitness))
    return fitness, jnp.where(jnp.isfinite(gradient), gradient, 0.0)


@functools.partial(jax.jit, static_argnames=("static",))
def _value_and_gradient(gains, params, static, key):
    return value_and_gradient_batch(gains, params, static, key)


def value_and_gradient(gains, cfg: TuneConfig, key=None):
    """Fitness and its gradient for a batch of gains.

    Args:
        gains: (N, 3) or (3,) PID gains.
        cfg: TuneConfig.
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        ((N,) fitness, (N, 3) gradient) as NumPy arrays; non-finite gradients are 0.
    """
    with _evaluate.precision_scope(cfg):
        params, static = _rollout.sim_params(cfg, dtype=cfg.simulation.precision)
        batch = _evaluate._as_gain_batch(gains, params.dt.dtype)
        fitness, grad = _value_and_gradient(batch, params, static, _evaluate._noise_key(cfg, key))
        return np.asarray(fitness), np.asarray(grad)


def gradient(gains, cfg: TuneConfig, key=None) -> np.ndarray:
    """d fitness / d (Kp, Ki, Kd) at one gain set: (3,) -> (3,). See the module docstring
    for how kinks (min, clamps, collision) are differentiated."""
    arr = np.asarray(gains)
    if arr.shape != (3,):
        raise ValueError(f"gains has shape {arr.shape}: gradient takes one gain set (3,)")
    return value_and_gradient(arr, cfg, key)[1][0]
