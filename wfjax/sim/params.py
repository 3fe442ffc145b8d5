"""The simulator's numbers: ``SimParams`` (traced arrays) and ``RolloutStatic`` (Python sizes
and switches, static under jit), built from a configuration's simulator sections.

Everything here runs on the host, once per configuration (cached); the rollout only ever sees
the arrays it builds. Per-configuration constants that need transcendental functions (the
wheel lag's exponentials) are computed here in float64, never per candidate.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import jaxpr_as_fun

from wfjax.sim import robot as _robot
from wfjax.sim.config import latency_periods


class SimParams(NamedTuple):
    """Traced numbers of one scenario (a pytree; vmappable over scenarios).

    Attributes:
        wall_start: (num_walls, 2) cm. wall_vec: (num_walls, 2) cm.
        wall_inv_len2: (num_walls,) 1/cm^2.
        followed: (num_walls,) 1.0 for walls of the followed wall, else 0.0.
        wall_arc: (num_walls,) arc length of the followed wall at each wall's start, cm.
        wall_len: (num_walls,) cm.
        loop_length: () length of a closed followed wall, cm; 0 for an open one.
        start: (3,) x cm, y cm, theta rad.
        ray_angles: (num_rays,) rad. sensor_origin: (2,) where the rays start, cm in the
            robot frame (x forward, y left). Every other field is a () scalar in cm, s, rad.
    """

    wall_start: jax.Array
    wall_vec: jax.Array
    wall_inv_len2: jax.Array
    followed: jax.Array
    wall_arc: jax.Array
    wall_len: jax.Array
    loop_length: jax.Array
    start: jax.Array
    ray_angles: jax.Array
    max_range: jax.Array
    noise_std: jax.Array
    speed: jax.Array
    wheel_base: jax.Array
    wheel_radius: jax.Array
    max_wheel_speed: jax.Array
    wheel_decay: jax.Array
    wheel_mean: jax.Array
    lag_nodes: jax.Array
    body_radius: jax.Array
    setpoint: jax.Array
    output_limit: jax.Array
    integral_limit: jax.Array
    derivative_filter: jax.Array
    dt: jax.Array
    crash_weight: jax.Array
    effort_weight: jax.Array
    stall_weight: jax.Array
    min_progress: jax.Array
    sensor_origin: jax.Array
    wheel_scale: jax.Array  # (2,) the real right and left wheel radius / wheel_radius
    # ticks of RolloutStatic.delay this robot does not wait (robust scenarios whose latencies
    # differ share the longest buffer; 0 otherwise)
    delay_skip: jax.Array


class RolloutStatic(NamedTuple):
    """Python-level sizes and switches (static under jit)."""

    steps: int
    objective: str
    noisy: bool
    integrator: str = "exact"
    substeps: int = 1
    lag: bool = False  # robot.motor_tau > 0: the wheels' speeds are state
    effort: bool = False  # simulation.effort_weight > 0: the turn command is costed
    # exact with lag, and no sub-step can turn more than robot.SMALL_TURN: the heading's cosine
    # and sine are carried and rotated by each sub-step's turn (no trig per step)
    small_turns: bool = False
    # controller.latency in control periods: the PID acts on the error sensed this many ticks earlier
    delay: int = 0
    # sensor.origin is not the axle midpoint: the rays start at the rotated offset
    offset_sensor: bool = False
    # robot.wheel_radius_mismatch is not 0: the plant scales each wheel's speed by its radius
    mismatched: bool = False
    # robust scenarios with different latencies: each acts on its own slot of the buffer
    varied_delay: bool = False


class Layout(NamedTuple):
    """How rollouts are computed for a backend (static under jit): it changes how, never what,
    the step computes (tests/test_rollout.py compares the bits). ``wfjax.sim.layout.choose``
    picks it once per objective; the default is the plain program.

    Attributes:
        cpu: laid out for XLA's CPU backend (``wfjax.sim.layout.rollouts``): a batch padded to
            whole vectors of ``LANES`` candidates and run in blocks, and the values that several
            fused loops read computed once and kept in memory (``kept``). False: the batch whole,
            every value where XLA puts it, as a GPU wants it.
        unrolled_cast: with ``cpu``, a batch of one block also casts its rays pair by pair over
            the batch (larger batches always do): faster per step, a little longer to compile;
            the optimisers' calls (``wfjax.plan.Plan.unrolled_cast``).
        walls: the course's walls as compile-time constants (``sensor.constant_walls``) for
            the ray cast pair by pair (``sensor.nearest_hit_constant_walls``: the same bits,
            fewer operations); they must be the walls of the ``SimParams`` the rollouts get.
            None: the walls are read from the ``SimParams`` (a robust study's courses differ).
    """

    cpu: bool = False
    unrolled_cast: bool = False
    walls: tuple | None = None

    def kept(self, t, fn):
        """``fn`` computed so that XLA keeps its results in memory, in a step whose index ``t``
        (a traced integer, so ``t >= 0`` is a traced True) is known; ``fn`` itself unless ``cpu``.

        XLA's CPU backend keeps a conditional's results in memory; without one, each fused loop
        that reads a value recomputes it (the Gauss nodes' cosines and sines were computed
        twice per step, once for the new x and once for the new y). The same operations, so
        the same bits; the fallback branch never runs. (``lax.optimization_barrier`` keeps them
        too, but stopped XLA's loop optimisations: 3x slower per generation, JAX 0.10.2.)
        """
        if not self.cpu:
            return fn

        def in_memory(*operands):
            computed, shapes = traced_once(fn, *operands)
            fallback = lambda *_: zeros_like(shapes)  # noqa: E731
            return jax.lax.cond(t >= 0, computed, fallback, *operands)

        return in_memory


def traced_once(fn, *args):
    """``fn`` traced once at ``args``: (a function that replays its operations on arguments of
    the same shapes, the shapes of its result). For a construct that needs the result's shapes
    before it traces ``fn`` (a conditional's fallback, a loop's initial state): ``jax.eval_shape``
    then the construct's own trace would trace ``fn`` twice (a rollout's, 0.3-0.5 s). The
    operations are the same, so is the compiled program."""
    jaxpr, shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
    flat, tree = jaxpr_as_fun(jaxpr), jax.tree_util.tree_structure(shapes)
    return (lambda *a: jax.tree_util.tree_unflatten(tree, flat(*jax.tree_util.tree_leaves(a)))), shapes


def zeros_like(shapes):
    """Zeros of the shapes and dtypes of a pytree of ``jax.ShapeDtypeStruct``."""
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def sim_params(cfg, dtype=jnp.float32) -> tuple[SimParams, RolloutStatic]:
    """Build the traced parameters and static sizes of a ``TuneConfig``.

    Cached on the simulator's sections, so that the optimiser fields (seed, ...) do not
    rebuild them and repeated ``evaluate`` calls cost no host work. The arrays live on the
    default device; ``wfjax.objective`` replicates them over all devices.
    """
    return _sim_params(
        cfg.course, cfg.robot, cfg.sensor, cfg.controller, cfg.simulation, jnp.dtype(dtype).name
    )


def wall_arrays(geo) -> dict:
    """NumPy float64 per-wall constants of a CourseGeometry: ``start`` (W, 2), ``vec`` (W, 2),
    ``length`` (W,), ``followed`` (W,) 0/1, ``arc`` (W,) arc length of the followed wall at
    each wall's start, and ``loop``, the length of a closed followed wall (0 if open), cm."""
    walls = np.asarray(geo.walls, dtype=np.float64)
    vec = walls[:, 1] - walls[:, 0]
    length = np.linalg.norm(vec, axis=-1)
    followed = np.zeros(len(walls))
    followed[geo.followed] = 1.0
    arc = np.zeros(len(walls))
    arc[geo.followed] = np.concatenate([[0.0], np.cumsum(length[geo.followed])[:-1]])
    loop = float(length[geo.followed].sum()) if geo.closed else 0.0
    return {
        "start": walls[:, 0],
        "vec": vec,
        "length": length,
        "followed": followed,
        "arc": arc,
        "loop": loop,
    }


@functools.lru_cache(maxsize=32)
def _sim_params(course, robot, sensor, controller, simulation, dtype):
    geo = course.geometry(controller.setpoint)
    w = wall_arrays(geo)
    r, s, c, m = robot, sensor, controller, simulation
    substeps = plant_substeps(r, m)
    lag = _robot.lag_coefficients(r.motor_tau, m.dt / substeps)

    def arr(v):  # NumPy, then one transfer: jnp.asarray would compile a conversion per shape
        return jax.device_put(np.asarray(v, dtype=dtype))

    params = SimParams(
        wall_start=arr(w["start"]),
        wall_vec=arr(w["vec"]),
        wall_inv_len2=arr(1.0 / w["length"] ** 2),
        followed=arr(w["followed"]),
        wall_arc=arr(w["arc"]),
        wall_len=arr(w["length"]),
        loop_length=arr(w["loop"]),
        start=arr(geo.start),
        ray_angles=arr(s.angles),
        max_range=arr(s.max_range),
        noise_std=arr(s.noise_std),
        speed=arr(r.speed),
        wheel_base=arr(r.wheel_base),
        wheel_radius=arr(r.wheel_radius),
        max_wheel_speed=arr(r.max_wheel_speed),
        wheel_decay=arr(lag[0]),
        wheel_mean=arr(lag[1]),
        lag_nodes=arr(_robot.lag_nodes(r.motor_tau, m.dt / substeps)),
        body_radius=arr(r.body_radius),
        setpoint=arr(c.setpoint),
        output_limit=arr(c.output_limit),
        integral_limit=arr(c.integral_limit),
        derivative_filter=arr(c.derivative_filter),
        dt=arr(m.dt),
        crash_weight=arr(m.crash_weight),
        effort_weight=arr(m.effort_weight),
        stall_weight=arr(m.stall_weight),
        min_progress=arr(m.min_progress),
        sensor_origin=arr(s.origin),
        wheel_scale=arr((1.0 + 0.5 * r.wheel_radius_mismatch, 1.0 - 0.5 * r.wheel_radius_mismatch)),
        delay_skip=jax.device_put(np.asarray(0, np.int32)),
    )
    # The fastest turn the clamped wheels allow bounds every heading change of a sub-step.
    max_turn = 2.0 * r.wheel_radius * r.max_wheel_speed / r.wheel_base * (m.dt / substeps)
    static = RolloutStatic(
        m.steps,
        m.objective,
        s.noise_std > 0,
        m.integrator,
        substeps,
        r.motor_tau > 0,
        m.effort_weight > 0,
        r.motor_tau > 0 and m.integrator == "exact" and max_turn <= _robot.SMALL_TURN,
        delay=latency_periods(c.latency, m.dt),
        offset_sensor=any(v != 0.0 for v in s.origin),
        mismatched=r.wheel_radius_mismatch != 0.0,
    )
    return params, static


def plant_substeps(robot, simulation) -> int:
    """Plant sub-steps per control period: at least ``simulation.substeps``, and enough that
    none moves the robot farther than half its body radius (so no wall is passed through:
    a segment crossed in a sub-step of length l leaves an end point within l / 2 of it)."""
    travel = robot.speed * simulation.dt
    return max(simulation.substeps, math.ceil(travel / (0.5 * robot.body_radius) - 1e-9))
