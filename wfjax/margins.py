"""Stability margins of the linearised straight-wall loop, vectorised over candidates in JAX.

The loop, about driving parallel to a straight wall at the setpoint (wall on the right, heading
error small; the fan's ray at -90 deg is the shortest, so the sensed range moves with the
wall distance d one for one and with the heading by the sensor's forward offset x_s):

    e = d + x_s theta          d' = v theta        theta' = omega = -lag(u)

so from the controller's output u to the error e the plant is ``-(v + x_s s) / (s^2 (tau s +
1))`` (``tau`` the wheels' lag), sampled with a zero-order hold at the control period T, and
the loop gain is

    L(z) = z^-latency C(z) (v G2(z) + x_s G1(z)),

    G2 = T^2 (z + 1) / (2 (z - 1)^2) - tau T / (z - 1) + tau^2 (1 - p) / (z - p)
    G1 = T / (z - 1) - tau (1 - p) / (z - p)
    C  = kp + ki T z / (z - 1) + kd b (z - 1) / (T (z - a))

(G2, G1: the ZOH samplings of 1 / (s^2 (tau s + 1)) and 1 / (s (tau s + 1)); C: the exported law)

with ``p = exp(-T / tau)``, ``b = T / (derivative_filter + T)``, ``a = 1 - b``. The clamps
are ignored (a small-signal model). The margins are read off ``L(e^{j w T})`` on a log grid of
w in (``LOW_FREQUENCY``, pi / T), each crossing refined by
regula falsi (Illinois, ``REFINEMENTS`` steps, to float precision):

- phase margin (deg) and crossover (rad/s): the smallest ``180 + angle L`` over the gain
  crossovers (|L| = 1); delay margin (s): the smallest ``phase margin / crossover``;
- gain margin (dB): ``-20 log10 |L|`` at the phase crossovers (angle L = -180 deg) where
  |L| < 1 (how much the gain may grow); ``lower_gain_margin`` where |L| > 1 (negative dB: how
  much it may shrink; the loop is conditionally stable, a triple integrator at low frequency).

A margin with no crossing is ``inf`` (``-inf`` for the lower gain margin), except where |L|
stays above 1 up to Nyquist without a gain crossover (very large gains, far outside the default
box): there is then no phase margin (``-inf``) and no delay margin (0), and each such loop in a
log-uniform sample over [1e-3, 1e4]^3 was closed-loop unstable; never NaN.
Differentiated (a gradient optimiser under ``[requirements]``), a refined crossing moves as the
crossing itself does (the implicit function theorem on its level), not as the refinement's
steps would: the exact derivative of each margin (tests/test_margins.py: central differences),
and a gradient program that compiles in seconds (``wfjax.gradient`` on the defaults: about 8 s
on a 2-core EPYC, 79 s through the steps); an absent crossing's margin has gradient 0. With
wfjax's XLA settings the refinement is one loop compiled as one kernel (``wfjax.xla.repeat``:
the margins of 50 candidates compile in 1.2 s against 4.1 s unrolled, and run in 370 against
406 us; its float32 rounding differs from the unrolled steps' in the last bits for 2-14% of
random gain sets, as close to float64's margins, and no default tune changes); without them,
the steps unrolled.
``margins`` runs in JAX (traceable: the ``[requirements]`` constraint), ``margins_numpy`` the
same code in NumPy float64 (a result's diagnostics: no compile); ``closed_loop_stable``
checks the poles of the same loop in NumPy (host side, one gain set).
Tested against python-control's ``c2d`` and ``stability_margins`` (tests/test_margins.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import xla

LOW_FREQUENCY = 1e-2  # rad/s, the grid's lowest
GRID = 256  # log-spaced frequencies
REFINEMENTS = 8  # Illinois regula falsi steps per crossing
MAX_VIOLATION = 10.0  # per requirement, in units of the requirement
CROSSINGS = 4  # of each kind, the lowest in frequency, refined


@dataclass(frozen=True)
class RequirementsConfig:
    """Stability requirements every optimiser enforces (0: none). ``min_phase_margin`` (deg),
    ``min_gain_margin`` (dB, both ways: the upper gain margin at least this and the lower one
    at most minus this), ``min_delay_margin`` (s), of the linearised straight-wall loop
    (this module). A candidate that misses any scores above every candidate that meets them
    all (``penalized``): feasibility first, then fitness.

    On by default at the usual floor of 30 deg and a delay margin of 100 ms (two control
    periods at the default 50 ms): on the default course this costs the tuned fitness 3.7-4.8%
    for every optimiser and makes the gains survive one period of latency
    (benchmarks/requirements.py, benchmarks/transfer.py). ``RequirementsConfig.none()``
    turns them off (the paper's reproduction does)."""

    min_phase_margin: float = 30.0
    min_gain_margin: float = 0.0
    min_delay_margin: float = 0.1

    @classmethod
    def none(cls) -> RequirementsConfig:
        """No requirements: the unconstrained problem (the paper's)."""
        return cls(0.0, 0.0, 0.0)

    def __post_init__(self):
        from wfjax.checks import number

        number("requirements.min_phase_margin", self.min_phase_margin, 0.0, 90.0, high_open=True)
        number("requirements.min_gain_margin", self.min_gain_margin, 0.0, 60.0)
        number("requirements.min_delay_margin", self.min_delay_margin, 0.0, 10.0)

    @property
    def active(self) -> bool:
        return self.min_phase_margin > 0 or self.min_gain_margin > 0 or self.min_delay_margin > 0


def violation(m: Margins, requirements: RequirementsConfig) -> jax.Array:
    """(N,) how far margins ``m`` miss ``requirements``: the sum of each shortfall relative to
    its requirement, 0 where all are met, at most ``MAX_VIOLATION`` per requirement (never
    NaN or inf)."""
    r = requirements
    total = jnp.zeros_like(m.phase_margin)

    def short(value, need):
        gap = jnp.clip((need - value) / need, 0.0, MAX_VIOLATION)
        return jnp.where(jnp.isnan(gap), MAX_VIOLATION, gap)

    if r.min_phase_margin > 0:
        total = total + short(m.phase_margin, r.min_phase_margin)
    if r.min_delay_margin > 0:
        total = total + short(m.delay_margin, r.min_delay_margin)
    if r.min_gain_margin > 0:
        total = (
            total + short(m.gain_margin, r.min_gain_margin) + short(-m.lower_gain_margin, r.min_gain_margin)
        )
    return total


def penalized(
    fitness, gains, model: LoopModel, requirements: RequirementsConfig, worst, brackets: tuple | None = None
) -> jax.Array:
    """(N,) ``fitness`` where ``gains`` meet ``requirements``, else ``worst (1 + violation)``:
    with ``worst`` the largest fitness a run can score, every infeasible candidate ranks below
    every feasible one, and the infeasible ones by how far they miss (a dominating penalty:
    every optimiser, ranking or not, then needs nothing of its own). ``brackets`` as in
    ``margins``."""
    if not requirements.active:
        return fitness
    miss = violation(margins(gains, model, brackets), requirements)
    return jnp.where(miss > 0, worst * (1.0 + miss), fitness).astype(fitness.dtype)


class LoopModel(NamedTuple):
    """The linearised loop's constants (host floats): speed cm/s, motor_tau s, control period
    dt s, derivative_filter s, sensor_x (the rays' origin ahead of the axle) cm, latency in
    control periods."""

    speed: float
    motor_tau: float
    dt: float
    derivative_filter: float
    sensor_x: float
    latency: int


class Margins(NamedTuple):
    """(N,) arrays: phase_margin deg, crossover rad/s, delay_margin s, gain_margin dB,
    lower_gain_margin dB."""

    phase_margin: jax.Array
    crossover: jax.Array
    delay_margin: jax.Array
    gain_margin: jax.Array
    lower_gain_margin: jax.Array


def loop_model(cfg) -> LoopModel:
    """The LoopModel of a TuneConfig's robot, sensor and controller."""
    from wfjax.sim.config import latency_periods

    m = cfg.simulation
    return LoopModel(
        float(cfg.robot.speed),
        float(cfg.robot.motor_tau),
        float(m.dt),
        float(cfg.controller.derivative_filter),
        float(cfg.sensor.origin[0]),
        latency_periods(cfg.controller.latency, m.dt),
    )


def basis(model: LoopModel, omega, xp=jnp):
    """The loop's response per unit gain at frequencies ``omega`` (rad/s, any shape): a tuple
    (P, I, D) of complex arrays of that shape with ``L = kp P + ki I + kd D`` (L is linear in
    the gains, so a candidate costs three products per frequency)."""
    w = omega * model.dt
    cos_half, sin_half = xp.cos(0.5 * w), xp.sin(0.5 * w)
    # e^{jw/2}: in JAX from the cosine and sine that z - 1 and z + 1 need anyway, the very bits
    # of exp(0.5j w) (tests/test_margins.py), one pair of calls instead of two
    half = np.exp(0.5j * w) if xp is np else jax.lax.complex(cos_half, sin_half)
    z = half * half
    z_minus_1 = 2j * sin_half * half  # exact near w = 0, where z - 1 would cancel
    z_plus_1 = 2.0 * cos_half * half
    t, tau = model.dt, model.motor_tau  # floats, or traced () arrays inside margins
    p = xp.where(tau > 0, xp.exp(-t / xp.where(tau > 0, tau, 1.0)), 0.0)
    b = t / (model.derivative_filter + t)
    a = 1.0 - b
    g2 = t * t * z_plus_1 / (2.0 * z_minus_1**2) - tau * t / z_minus_1 + tau * tau * (1.0 - p) / (z - p)
    g1 = t / z_minus_1 - tau * (1.0 - p) / (z - p)
    if model.latency:  # z^-latency, one expression (NumPy's product then in place, its bits)
        proportional = (model.speed * g2 + model.sensor_x * g1) * xp.exp(-1j * model.latency * w)
    else:  # a static int: without latency, no factor 1 - 0j (one more cosine and sine) to compute
        proportional = model.speed * g2 + model.sensor_x * g1
    return proportional, proportional * (t * z / z_minus_1), proportional * (b * z_minus_1 / (t * (z - a)))


def _crossings(mask, grid, xp):
    """The first ``CROSSINGS`` intervals of (N, 2, F - 1) ``mask`` (two kinds of crossing) as
    (N, 2 K) arrays (lo, hi, valid), the first kind's K then the second's. Found by K masked
    minimum reductions over the positions, each O(F) (a cumulative sum lowers to an O(F^2)
    window reduction on XLA's CPU backend, an argmax to a scalar loop)."""
    size = mask.shape[-1]
    position = xp.arange(size)
    previous = xp.full(mask.shape[:-1], -1)
    index = []
    for _ in range(CROSSINGS):
        previous = xp.min(xp.where(mask & (position > previous[..., None]), position, size), axis=-1)
        index.append(previous)
    index = xp.stack(index, axis=-1).reshape(mask.shape[0], -1)  # (N, 2 K)
    valid = index < size
    index = xp.minimum(index, size - 1)
    return grid[index], grid[index + 1], valid


def margins(gains, model: LoopModel, brackets: tuple | None = None) -> Margins:
    """The margins of (N, 3) gains (Kp, Ki, Kd in cm units) on ``model``, in JAX (traceable,
    for constraints); see the module doc. One compiled program per batch shape and latency:
    the model's numbers are traced. ``brackets``: the grid's stage computed already
    (``crossing_brackets`` of these gains), the rest from it: the same bits."""
    gains = jnp.asarray(gains)
    numbers = jnp.asarray(model[:5], gains.dtype)
    if brackets is not None:
        return _jitted_from_brackets(gains, numbers, model.latency, *brackets)
    grid, table = (jnp.asarray(a, gains.dtype) for a in _grid(model))
    return _jitted(gains, numbers, model.latency, grid, table)


def crossing_brackets(gains, model: LoopModel) -> tuple:
    """The first stage of ``margins`` (traceable): ``(lo, hi, valid)``, (N, 2 K) each, the grid
    intervals (rad/s) that bracket the gain crossings (|L| = 1), then the phase crossings
    (Im L = 0), and (N,) ``open_top`` (|L| > 1 at the grid's top). Real arithmetic only (the
    basis on the grid is a host table), so its bits are the same in any program, a loop's body
    included, which is where ``evaluate`` computes it (``Objective.one_call``); the
    refinement's complex arithmetic is not (``wfjax.xla``)."""
    grid, table = (jnp.asarray(a, gains.dtype) for a in _grid(model))
    return _brackets(gains, jnp, grid, table)


def margins_numpy(gains, model: LoopModel) -> Margins:
    """``margins`` on the host in NumPy float64, the same code (no compile): a result's
    diagnostics."""
    with np.errstate(all="ignore"):
        return _margins(np.asarray(gains, np.float64), model, np, *_grid(model))


def _grid(model: LoopModel):
    """The (F,) log grid of frequencies (rad/s) and the loop's basis on it, as a (6, F) real
    table (real and imaginary parts of P, I, D), in NumPy float64 on the host: computed once
    per model, never per candidate."""
    low = math.log(LOW_FREQUENCY)
    grid = np.exp(np.linspace(low, math.log(math.pi / model.dt * (1 - 1e-6)), GRID))
    with np.errstate(all="ignore"):
        parts = basis(model, grid, np)
    return grid, np.stack(_table(parts, np))


@functools.partial(jax.jit, static_argnames="latency")
def _jitted(gains, numbers, latency: int, grid, table) -> Margins:
    return _margins(gains, LoopModel(*numbers, latency), jnp, grid, table)


@functools.partial(jax.jit, static_argnames="latency")
def _jitted_from_brackets(gains, numbers, latency: int, lo, hi, cross, open_top) -> Margins:
    return _from_brackets(gains, LoopModel(*numbers, latency), jnp, lo, hi, cross, open_top)


def _margins(gains, model: LoopModel, xp, grid, table) -> Margins:
    return _from_brackets(gains, model, xp, *_brackets(gains, xp, grid, table))


def _brackets(gains, xp, grid, table):
    """The grid's stage: (N, 2 K) ``lo``, ``hi`` (rad/s) and ``cross`` (valid) of the gain
    crossings (|L| = 1), then the phase crossings (Im L = 0), from the basis ``table`` on
    ``grid``, and (N,) ``open_top``: |L| > 1 at the grid's top (just below Nyquist). Real
    arithmetic only."""
    real, imag = _response(gains, table)
    above = real * real + imag * imag > 1.0  # |L| > 1, without a complex abs per grid point
    positive = imag > 0
    lo, hi, cross = _crossings(
        xp.stack([above[:, :-1] != above[:, 1:], positive[:, :-1] != positive[:, 1:]], axis=1), grid, xp
    )
    return lo, hi, cross, above[:, -1]


def _from_brackets(gains, model: LoopModel, xp, lo, hi, cross, open_top) -> Margins:
    """The margins from the grid's brackets (``_brackets``): each crossing refined, then read."""
    dtype = gains.dtype
    k = CROSSINGS
    gain_cross, phase_cross = cross[:, :k], cross[:, k:]

    lo, hi = xp.log(lo), xp.log(hi)
    if xp is np:
        w = np.exp(_refined(lo, hi, gains, model, np))
    else:
        w = jnp.exp(_refined_jax(lo, hi, gains, jnp.stack(model[:5]), model.latency))
    real, imag = _response(gains, _table(basis(model, w, xp), xp))
    w_gain = w[:, :k]

    phase = xp.where(gain_cross, xp.degrees(xp.arctan2(-imag[:, :k], -real[:, :k])), xp.inf)  # 180 + angle L
    worst = xp.argmin(phase, axis=1)[:, None]
    phase_margin = xp.take_along_axis(phase, worst, 1)[:, 0]
    crossover = xp.where(xp.isfinite(phase_margin), xp.take_along_axis(w_gain, worst, 1)[:, 0], xp.inf)
    # the phase inside the where too: an absent crossing's inf phase would make 0 x inf in a gradient
    lead = xp.where(gain_cross, xp.maximum(xp.radians(phase), 0.0), 0.0)
    delay_margin = xp.min(xp.where(gain_cross, lead / w_gain, xp.inf), 1)
    # |L| above 1 from the lowest frequency up to Nyquist, never crossing it: no phase margin
    # and no delay margin (not the inf of an absent crossing; every such loop sampled was
    # unstable, tests/test_margins.py)
    unbounded = open_top & ~xp.any(gain_cross, axis=1)
    phase_margin = xp.where(unbounded, -xp.inf, phase_margin)
    delay_margin = xp.where(unbounded, 0.0, delay_margin)

    on_negative_axis = phase_cross & (real[:, k:] < 0)
    size = xp.hypot(real[:, k:], imag[:, k:])
    level_db = -20.0 * xp.log10(xp.maximum(size, xp.finfo(dtype).tiny))
    gain_margin = xp.min(xp.where(on_negative_axis & (level_db > 0), level_db, xp.inf), axis=1)
    lower = xp.max(xp.where(on_negative_axis & (level_db <= 0), level_db, -xp.inf), axis=1)
    finite = xp.all(xp.isfinite(gains), axis=1)
    worst_case = lambda v, bad: xp.where(finite & ~xp.isnan(v), v, bad)  # noqa: E731
    return Margins(
        worst_case(phase_margin, -xp.inf),
        worst_case(crossover, xp.inf),
        worst_case(delay_margin, 0.0),
        worst_case(gain_margin, -xp.inf),
        worst_case(lower, 0.0),
    )


def _level(x, gains, model: LoopModel, xp):
    """(N, 2 K) at log frequencies ``x``: log|L| on the gain crossings' half (zero at |L| = 1),
    sin(angle L) on the phase crossings' (zero at angle L = -180 deg)."""
    real, imag = _response(gains, _table(basis(model, xp.exp(x), xp), xp))
    size = xp.maximum(real * real + imag * imag, xp.finfo(gains.dtype).tiny)
    return xp.where(xp.arange(2 * CROSSINGS) < CROSSINGS, 0.5 * xp.log(size), imag / xp.sqrt(size))


def _refined(lo, hi, gains, model: LoopModel, xp):
    """(N, 2 K) log frequencies of the crossings bracketed by (N, 2 K) ``lo`` and ``hi`` (log
    rad/s): regula falsi on log w, both kinds at once, ``REFINEMENTS`` steps (Illinois: halves
    a stuck end); in JAX through ``wfjax.xla.repeat``."""

    def level(x):
        return _level(x, gains, model, xp)

    def illinois(state):
        lo, hi, at_lo, at_hi = state
        step = at_hi * (hi - lo) / (at_hi - at_lo)
        new = hi - step
        inside = xp.isfinite(new) & (new >= xp.minimum(lo, hi)) & (new <= xp.maximum(lo, hi))
        new = xp.where(inside, new, 0.5 * (lo + hi))
        at_new = level(new)
        flipped = (at_new > 0) != (at_hi > 0)
        lo, at_lo = xp.where(flipped, hi, lo), xp.where(flipped, at_hi, 0.5 * at_lo)
        return lo, new, at_lo, at_new

    state = (lo, hi, level(lo), level(hi))
    if xp is np:
        for _ in range(REFINEMENTS):
            state = illinois(state)
    else:  # one kernel with wfjax's XLA settings, the steps unrolled without (wfjax.xla.repeat)
        state = xla.repeat(REFINEMENTS, illinois, state)
    return state[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def _refined_jax(lo, hi, gains, numbers, latency: int):
    """``_refined`` in JAX with ``numbers`` the model's first five fields as a (5,) array. Its
    derivative is the crossing's own (implicit function theorem: ``level(x, gains) = 0`` moves
    ``x`` by ``-d level / level'``), not that of the refinement's steps: the same value where
    the refinement converged, and a gradient program that compiles in seconds, not minutes."""
    return _refined(lo, hi, gains, LoopModel(*numbers, latency), jnp)


@_refined_jax.defjvp
def _refined_jax_jvp(latency, primals, tangents):
    lo, hi, gains, numbers = primals
    x = _refined_jax(lo, hi, gains, numbers, latency)

    def level(x, gains, numbers):
        return _level(x, gains, LoopModel(*numbers, latency), jnp)

    def along(gains_dot, numbers_dot):  # d level along a direction, at the crossings (a primal)
        d = jax.jvp(lambda g, n: level(x, g, n), (gains, numbers), (gains_dot, numbers_dot))[1]
        return jnp.where(jnp.isfinite(d), d, 0.0)

    # the partial derivatives as primal values, so that the tangent is linear in the gains'
    # (reverse mode transposes it); the brackets lo, hi are grid points, fixed
    slope = jax.jvp(lambda x: level(x, gains, numbers), (x,), (jnp.ones_like(x),))[1]
    inverse = jnp.where(jnp.isfinite(slope) & (slope != 0), 1.0 / jnp.where(slope != 0, slope, 1.0), 0.0)
    zero_gains, zero_numbers = jnp.zeros_like(gains), jnp.zeros_like(numbers)
    gains_dot, numbers_dot = tangents[2:]
    moved = sum(
        along(zero_gains.at[:, i].set(1.0), zero_numbers) * gains_dot[:, i : i + 1] for i in range(3)
    ) + sum(along(zero_gains, zero_numbers.at[j].set(1.0)) * numbers_dot[j] for j in range(len(numbers)))
    return x, -moved * inverse


def _table(parts, xp):
    """``basis`` parts (P, I, D) as six real arrays: the real and imaginary part of each."""
    return [f(part) for part in parts for f in (xp.real, xp.imag)]


def _response(gains, table):
    """(real, imag) of L for (N, 3) gains from a ``_table`` of shape (F,) or (N, F) parts."""
    kp, ki, kd = gains[:, 0:1], gains[:, 1:2], gains[:, 2:3]
    real = kp * table[0] + ki * table[2] + kd * table[4]
    imag = kp * table[1] + ki * table[3] + kd * table[5]
    return real, imag


def closed_loop_poles(gains, model: LoopModel) -> np.ndarray:
    """Poles (complex, NumPy float64) of the closed loop of one gain set (3,)."""
    kp, ki, kd = (float(g) for g in gains)
    t, tau = model.dt, model.motor_tau
    p = math.exp(-t / tau) if tau > 0 else 0.0
    b = t / (model.derivative_filter + t)
    a = 1.0 - b
    mul = np.polymul
    one, zp, za = np.array([1.0, -1.0]), np.array([1.0, -p]), np.array([1.0, -a])
    pid_num = np.polyadd(
        np.polyadd(kp * mul(one, za), ki * t * mul([1.0, 0.0], za)), kd * b / t * mul(one, one)
    )
    pid_den = mul(one, za)
    if abs(ki) * t <= 1e-12 * (abs(kp) + abs(kd) / t):
        # a PD law (or an integral too small to matter): C's pole at z = 1 cancels with its
        # numerator's zero there, which would otherwise leave a root on the unit circle
        pid_num, pid_den = np.polyadd(kp * za, kd * b / t * one), za
    g2 = np.polyadd(
        np.polyadd(t * t / 2 * mul([1.0, 1.0], zp), -tau * t * mul(one, zp)),
        tau * tau * (1 - p) * mul(one, one),
    )
    g1 = np.polyadd(t * mul(one, zp), -tau * (1 - p) * mul(one, one))
    plant_num = np.polyadd(model.speed * g2, model.sensor_x * g1)
    plant_den = mul(mul(one, one), zp)
    shift = np.zeros(model.latency + 1)
    shift[0] = 1.0
    characteristic = np.polyadd(mul(mul(pid_den, plant_den), shift), mul(pid_num, plant_num))
    return np.roots(characteristic)


def closed_loop_stable(gains, model: LoopModel) -> bool:
    """Whether every closed-loop pole lies inside the unit circle (with a 1e-9 margin)."""
    return bool(np.max(np.abs(closed_loop_poles(gains, model))) < 1.0 - 1e-9)
