"""The objective: what a call scores, in one place for every entry point.

``evaluate``, ``summarize``, ``value_and_gradient``, ``gradient``, ``tune``, ``minimize`` and the
robust mode all score gains through an ``Objective`` (a hashable description, static under
jit) and its ``args`` (a pytree of arrays, traced):

- ``nominal``: the configured course; args ``(SimParams, noise key)``;
- ``robust``: the aggregate over ``cfg.robust``'s stacked scenarios; args ``(stacked
  SimParams, (S,) noise keys)``;
- ``user``: any jax-traceable ``fn: (N, 3) -> (N,)`` (``minimize``); args ``()``.

The candidate axis is padded to a whole number of candidates per device and sharded over
all local devices here, once, for all of them (``wfjax.devices``).

How the gradient is taken where the simulation is not smooth (a documented choice): it is
the exact derivative of the branch that the simulation takes, computed on the very fitness
that ``evaluate`` returns (the robust aggregate included); nothing is smoothed.

- ``min`` over rays and walls: the derivative flows to the ray/wall that is the minimum;
- clamps (output, integral, wheel speeds, the shortfall): zero where a clamp is active;
- the collision switch and ``where`` masks: the derivative of the branch taken;
- rounding in the lap unwrapping: zero; ``worst`` and ``cvar``: the selected scenarios.

So in a smooth region it agrees with central finite differences; at a kink it is one of
the one-sided derivatives. Through long chaotic runs (a robot that chatters at corners)
gradients can be large and uninformative: polish a good solution (``aca+adam``) with them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import devices, margins, robust, sim, xla


class Objective(NamedTuple):
    """What is scored (hashable; static under jit).

    Attributes:
        kind: ``nominal``, ``robust`` or ``user``.
        static: the rollout's RolloutStatic (nominal, robust).
        layout: how its rollouts are computed (``wfjax.sim.layout.choose``; nominal, robust).
        aggregate, cvar_alpha: how scenarios are combined (robust).
        fn: the user's batched function (user).
        devices: how many devices the args are placed on and the candidates split over
            (``wfjax.devices.batch_devices`` of the batch it was built for); 0: all.
        spin_gather: gather the devices' fitness with ``wfjax.native.gather`` (the optimisers'
            calls, set by ``api.tune_many`` and ``api.minimize_seeds``; the program must run
            under ``native.running``).
        requirements: ``(LoopModel, RequirementsConfig)`` when ``[requirements]`` is active:
            the fitness is then ``wfjax.margins.penalized`` (nominal, robust); else None.
        one_call: a program called once per batch (``evaluate``): where the batch is split
            over devices, each device's rollouts and the margins' first stage (real
            arithmetic) run as one compiled function (``wfjax.xla.one_function``; nominal),
            whose device programs XLA's runtime then runs in order instead of handing their
            small kernels (and the margins' one split kernel) to other threads: an evaluate
            of 50 0.88x with the margins inside, 0.74-0.92x for the rollouts alone (on one
            device it measured no faster). The same bits; not for gradients (a while loop).
    """

    kind: str
    static: sim.RolloutStatic | None = None
    layout: sim.Layout = sim.Layout()
    aggregate: str = "mean"
    cvar_alpha: float = 0.2
    fn: Callable | None = None
    devices: int = 0
    spin_gather: bool = False
    requirements: tuple | None = None
    one_call: bool = False

    def fitness(self, gains: jax.Array, args) -> jax.Array:
        """(N, 3) gains -> (N,) fitness, lower is better; traceable."""
        n = gains.shape[0]
        count = self.devices or None
        padded = devices.pad_candidates(gains, devices.padded_size(n, count))
        return devices.map_candidates(self._block_fitness, padded, args, count, self.spin_gather)[:n]

    def _block_fitness(self, gains, args):
        """Fitness of one device's block of candidates, penalised where ``requirements`` are
        missed. The margins are computed with the block's rollouts, on its device (a
        candidate's margins are the same bits in any batch: tests/test_margins.py), so the
        devices share that work too (a fifth of a default generation at 50 candidates)."""
        if self.one_call and self.devices != 1 and self.kind == "nominal":
            # the rollouts and the margins' first stage as one function (wfjax.xla.one_function)
            scores, brackets = xla.one_function(self._scores_and_brackets, gains, args)
            return self.penalise(scores, gains, args, brackets)
        return self.penalise(self._block_scores(gains, args), gains, args)

    def _scores_and_brackets(self, gains, args):
        """The unpenalised nominal fitness and, with ``requirements``, the margins' first stage
        (``wfjax.margins.crossing_brackets``; else None)."""
        scores = self._block_scores(gains, args)
        if self.requirements is None:
            return scores, None
        return scores, margins.crossing_brackets(gains, self.requirements[0])

    def penalise(self, fitness, gains, args, brackets: tuple | None = None):
        """(N,) unpenalised ``fitness`` of (N, 3) ``gains`` -> the fitness where ``requirements``
        are met, else the dominating penalty (``wfjax.margins.penalized``; ``brackets``: its
        first stage, computed already); as it is without requirements."""
        if self.requirements is None:
            return fitness
        model, requirements = self.requirements
        if self.kind == "nominal":
            worst = sim.worst_fitness(args[0], self.static)
        else:  # the largest over the scenarios
            worst = jnp.max(jax.vmap(lambda p: sim.worst_fitness(p, self.static))(args[0]))
        return margins.penalized(fitness, gains, model, requirements, worst, brackets)

    def _block_scores(self, gains, args):
        """The unpenalised fitness of one device's block of candidates."""
        if self.kind == "user":
            return self.fn(gains)
        if self.kind == "nominal":
            params, key = args
            return sim.rollouts(gains, params, self.static, key, self.layout).fitness
        stacked, keys = args
        # One scenario at a time (lax.map), not vmapped: each scenario then runs the very
        # program of a nominal call, so its result does not depend on the scenario count or
        # on the device count (vmapped, scenario-dependent numbers became vector lanes and
        # rounded differently; a robot that grazes a corner turns a last-bit difference into
        # a different path).
        per_scenario = jax.lax.map(
            lambda pk: sim.rollouts(gains, pk[0], self.static, pk[1], self.layout).fitness, (stacked, keys)
        )
        return robust.aggregate(per_scenario, self.aggregate, self.cvar_alpha)

    def value_and_gradient(self, gains: jax.Array, args):
        """(N, 3) -> ((N,) fitness, (N, 3) d fitness / d gains, non-finite entries 0); traceable.

        Candidates are independent, so each one's gradient is the vector-Jacobian product of
        the batch with a vector of ones.
        """
        # the walls as runtime arguments: the constant-wall cast has the same values, but its
        # shared divisions would compute the derivative in another order
        plain = self._replace(layout=self.layout._replace(walls=None), one_call=False)  # no while loop
        value, pullback = jax.vjp(lambda g: plain.fitness(g, args), gains)
        (grad,) = pullback(jnp.ones_like(value))
        return value, jnp.where(jnp.isfinite(grad), grad, 0.0)


def summaries(gains, params, static, key, layout=None) -> sim.Summary:
    """Nominal per-candidate Summary of a (N, 3) batch, sharded like ``Objective.fitness``
    (``layout``: default ``sim.layout.choose()``)."""
    n = gains.shape[0]
    count = devices.batch_devices(n)
    padded = devices.pad_candidates(gains, devices.padded_size(n, count))
    out = devices.map_candidates(
        lambda g, a: sim.rollouts(g, a[0], static, a[1], layout), padded, (params, key), count
    )
    return jax.tree_util.tree_map(lambda a: a[:n], out)


def precision_scope(cfg):
    """Context in which arrays of the configured precision can be built and traced."""
    return jax.enable_x64(cfg.simulation.precision == "float64")


@functools.lru_cache(maxsize=32)
def _nominal_args(course, robot, sensor, controller, simulation, dtype, num_devices, count):
    """(params placed on ``count`` devices, static, the walls as the cast's constants
    (``sim.sensor.constant_walls``, read once here, not per call))."""
    del num_devices  # part of the key: arrays are placed on ``count`` of them
    params, static = sim.sim_params(_SimView(course, robot, sensor, controller, simulation), dtype)
    walls = sim.sensor.constant_walls(params.wall_start, params.wall_vec)
    return devices.replicate(params, count), static, walls


@functools.lru_cache(maxsize=16)
def _default_key(seed: int, x64: bool, num_devices: int, count: int):
    del x64, num_devices  # part of the key
    return devices.replicate(host_key(seed), count)


def host_key(seed: int) -> jax.Array:
    """``jax.random.key(seed)`` built on the host: for the default threefry PRNG a seed in
    [0, 2^32) is the key data (0, seed), which needs no compiled call (``key`` compiles one)."""
    if jax.config.jax_default_prng_impl == "threefry2x32" and 0 <= seed < 2**32:
        return jax.random.wrap_key_data(np.asarray([0, seed], np.uint32), impl="threefry2x32")
    return jax.random.key(seed)


_ROBUST: dict = {}  # scenario stacks, keyed on the sections they depend on
_ROBUST_MAX = 8


def _robust_args(cfg, count):
    key = (cfg.robust, cfg.course, cfg.robot, cfg.sensor, cfg.controller, cfg.simulation)
    key = (*key, devices.device_count(), count)
    if key not in _ROBUST:
        stacked, static, keys = robust.stacked_params(cfg)
        _ROBUST[key] = (devices.replicate(stacked, count), static, devices.replicate(keys, count))
        while len(_ROBUST) > _ROBUST_MAX:
            _ROBUST.pop(next(iter(_ROBUST)))
    return _ROBUST[key]


class _SimView(NamedTuple):
    """The simulator's sections of a TuneConfig (what ``sim.sim_params`` reads)."""

    course: object
    robot: object
    sensor: object
    controller: object
    simulation: object


def nominal(cfg, key=None, batch: int | None = None, unrolled_cast: bool = False) -> tuple[Objective, tuple]:
    """The nominal course's Objective and args ``(SimParams, key)``; call inside
    ``precision_scope(cfg)``. ``key`` defaults to ``jax.random.key(cfg.sensor.noise_seed)``.
    ``batch``: the number of candidates per call, which sets the devices used
    (``wfjax.devices.batch_devices``; default: all).

    ``unrolled_cast``: the rollouts' ray cast unrolled pair by pair in every batch
    (``sim.Layout.unrolled_cast``; larger batches, in blocks, always unroll it). In a batch
    of one block per device it runs each step faster (a generation of the default 50
    candidates about 0.6x as long, its rollouts) and compiles about 0.1-0.2 s longer: the
    optimisers' calls and ``evaluate`` take it; a result's final summaries and scores keep the
    reduction (one call each: unrolled they compiled 0.3-0.4 s longer). The two
    forms give the same fitness bits (tests/test_rollout.py), but at an exact tie of two walls
    they share the minimum's derivative out differently: ``tune`` leaves it off for optimisers
    that use the gradient."""
    count = devices.batch_devices(batch)
    params, static, walls = _nominal_args(
        cfg.course,
        cfg.robot,
        cfg.sensor,
        cfg.controller,
        cfg.simulation,
        cfg.simulation.precision,
        devices.device_count(),
        count,
    )
    if key is None:
        x64 = jax.config.jax_enable_x64
        key = _default_key(cfg.sensor.noise_seed, x64, devices.device_count(), count)
    else:  # a user's key, maybe committed to another device than the params'
        key = devices.placed_like(key, params)
    layout = sim.layout.choose(unrolled_cast, walls)  # one course: its walls as the cast's constants
    objective = Objective("nominal", static, layout, devices=count, requirements=_requirements(cfg))
    return objective, (params, key)


def _requirements(cfg) -> tuple | None:
    """``Objective.requirements`` of a TuneConfig: None unless ``[requirements]`` is active."""
    if not cfg.requirements.active:
        return None
    return margins.loop_model(cfg), cfg.requirements


def from_config(
    cfg, key=None, batch: int | None = None, unrolled_cast: bool = False
) -> tuple[Objective, tuple]:
    """The Objective a TuneConfig asks for, and its args: the robust aggregate when
    ``cfg.robust.samples`` > 0 (``key`` is then unused: each scenario has its own noise
    draw), else the nominal course. ``batch`` and ``unrolled_cast`` as in ``nominal``. Call inside
    ``precision_scope(cfg)``."""
    if not cfg.robust.samples:
        return nominal(cfg, key, batch, unrolled_cast)
    count = devices.batch_devices(batch)
    stacked, static, keys = _robust_args(cfg, count)
    aggregate, alpha = cfg.robust.aggregate, float(cfg.robust.cvar_alpha)
    layout = sim.layout.choose(unrolled_cast)
    objective = Objective(
        "robust", static, layout, aggregate, alpha, devices=count, requirements=_requirements(cfg)
    )
    return objective, (stacked, keys)


def from_function(fn: Callable, batch: int | None = None) -> tuple[Objective, tuple]:
    """A user's batched ``fn: (N, 3) -> (N,)`` as an Objective (args ``()``); ``batch`` as in
    ``nominal``."""
    return Objective("user", fn=fn, devices=devices.batch_devices(batch) if batch else 0), ()


def as_gain_batch(gains, dtype):
    """(N, 3) or (3,) real gains -> (N, 3) array of ``dtype`` (a NumPy array for host gains,
    a jax.Array for a jax.Array); a ValueError for any other shape and for bool, complex or
    non-numeric gains (which a cast would silently change)."""
    dtype_in = np.asarray(gains).dtype if not isinstance(gains, jax.Array) else gains.dtype
    if dtype_in.kind not in "fiu" and not jnp.issubdtype(dtype_in, jnp.floating):  # bfloat16: kind V
        raise ValueError(f"gains of dtype {dtype_in} are invalid: must be real numbers (float or int)")
    # Host gains are cast and shaped in NumPy (the same rounding as XLA's convert) and stay on
    # the host: the compiled call copies them to every device it runs on in its own dispatch.
    # Put on the default device first (jnp.asarray), they cost a transfer there and another to
    # the second device: about 0.1 ms of an evaluate of 50 gain sets on two CPU devices (and
    # jnp's cast and reshape were two compiled calls, about 90 us more).
    xp = jnp if isinstance(gains, jax.Array) else np
    arr = xp.asarray(gains, dtype=jnp.dtype(dtype))
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"gains has shape {tuple(arr.shape)}: must be (N, 3) or (3,) (Kp, Ki, Kd)")
    return arr


@functools.partial(jax.jit, static_argnames=("objective",))
def fitness(objective: Objective, gains, args):
    """Compiled ``objective.fitness``."""
    return objective.fitness(gains, args)


@functools.partial(jax.jit, static_argnames=("objective",))
def penalised(objective: Objective, gains, nominal_fitness, args):
    """A nominal ``objective``'s fitness of (N, 3) ``gains`` from their (N,) unpenalised
    ``nominal_fitness`` (computed already: a result's summaries): the ``[requirements]``'
    penalty alone, the bits of ``fitness`` without its rollouts (a candidate's margins are the
    same bits in any program: tests/test_margins.py). A tune's final scoring: a program of the
    margins, not of the margins and the rollouts again (its compile 1.2 against 2.2 s)."""
    if objective.kind != "nominal" or objective.requirements is None:
        state = "on" if objective.requirements else "off"
        raise ValueError(
            f"objective.kind={objective.kind!r} with requirements {state} is invalid: penalised is "
            "for a nominal objective with requirements"
        )
    return objective.penalise(nominal_fitness, gains, args)


@functools.partial(jax.jit, static_argnames=("objective",))
def value_and_gradient(objective: Objective, gains, args):
    """Compiled ``objective.value_and_gradient``."""
    return objective.value_and_gradient(gains, args)


@functools.cache
def _one_shot(fn, static_argnames: tuple):
    # Built on first use: the backend (and so the options) is known only once JAX has started.
    return jax.jit(fn, static_argnames=static_argnames, compiler_options=xla.one_shot_options())


def compiled_summaries(gains, params, static, key, layout=None) -> sim.Summary:
    """Compiled ``summaries`` (with ``wfjax.xla.one_shot_options``)."""
    layout = sim.layout.choose() if layout is None else layout
    return _one_shot(summaries, ("static", "layout"))(gains, params, static, key, layout)


@functools.partial(jax.jit, static_argnames=("static", "layout"))
def trace(gains, params, static, key, layout=None):
    """Compiled trajectory path of one (3,) gain set: (Summary, Trace).

    The robot runs as a batch of ``sim.LANES`` copies, as the scoring calls run it: XLA's
    scalar code for one unbatched robot rounds differently in the last bit (in the compiled
    loop of ``wfjax.xla.SMALL_LOOP_BYTES``, and with ``wfjax.xla.one_shot_options``), which a
    corner can turn into another path. ``layout``: default ``sim.layout.choose()``."""
    layout = sim.layout.choose() if layout is None else layout
    copies = jnp.broadcast_to(gains, (sim.LANES, *jnp.shape(gains)))
    summary, path = jax.vmap(lambda g: sim.rollout(g, params, static, key, True, layout))(copies)
    return jax.tree_util.tree_map(lambda a: a[0], (summary, path))
