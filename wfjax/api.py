"""The public entry points: score, simulate and differentiate gains, and tune them.

Every call builds its Objective once (``wfjax.objective``), in the configured precision, and
returns NumPy arrays at this edge only; the traceable core is ``wfjax.sim``. Each entry point
turns wfjax's XLA settings on first (``wfjax.xla.entry``: ``xla.apply``, once per process, and
only before JAX has started); so do ``study.run_study``, ``validate.validate`` and
``report.reproduce``.

(About 420 lines: the ten public calls, each a short wrapper with its docstring, and the one
place that turns a run's final carry into TuneResults; the run itself is ``wfjax.driver``.)
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from wfjax import devices, diagnostics, driver, margins, native, objective, optimizers, xla
from wfjax.config import TuneConfig
from wfjax.driver import Progress
from wfjax.plan import Plan, plan
from wfjax.results import TuneResult, versions


class Trajectory(NamedTuple):
    """One simulated run, NumPy arrays of length T = simulation.steps.

    Attributes:
        t: (T,) time of each sample, s.
        x, y: (T,) position, cm. theta: (T,) heading, rad.
        ranges: (T, num_rays) ranges read at pose t, cm.
        error: (T,) sensed wall distance - setpoint, cm.
        turn_rate: (T,) the body's angular velocity, mean over the control period from t,
            rad/s, + is counter-clockwise (REP 103).
        u: (T,) the controller's output, clamped to +-output_limit, rad/s; the turn-rate
            command is -u, so u > 0 turns the robot right, toward the followed wall.
        wall_distance: (T,) true distance from the robot centre to the nearest wall, cm.
        crashed: (T,) whether the body has touched a wall at or before t.
        progress: (T,) distance travelled along the followed wall, cm.
        walls: (num_walls, 2, 2) the course, cm.
        summary: dict of the run's scalar results (fitness, objective, true_mse, ...).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    ranges: np.ndarray
    error: np.ndarray
    turn_rate: np.ndarray
    u: np.ndarray
    wall_distance: np.ndarray
    crashed: np.ndarray
    progress: np.ndarray
    walls: np.ndarray
    summary: dict


def _score(cfg: TuneConfig, gains, key, compute, nominal: bool = False, unrolled_cast: bool = False):
    """Run ``compute(objective, args, batch)`` on a (N, 3) batch in the configured precision
    (``unrolled_cast``: as in ``objective.nominal``)."""
    cfg = _check_config(cfg)
    with objective.precision_scope(cfg):
        batch = objective.as_gain_batch(gains, cfg.simulation.precision)
        n = batch.shape[0]
        if n == 0:  # no rows, no results: score one placeholder row and return none of it
            empty = _score(cfg, jnp.zeros((1, 3), batch.dtype), key, compute, nominal, unrolled_cast)
            return jax.tree_util.tree_map(lambda a: a[:0], empty)
        built = _built(cfg, key, n, nominal, unrolled_cast)
        batch = devices.placed_like(batch, built[1])  # a user's jax.Array committed elsewhere
        # np.asarray, not jax.device_get: the same read-only arrays, 10-15 us sooner (an
        # evaluate of 50 gain sets 0.985x, median of 8 rounds; docs/performance-log.md)
        return jax.tree_util.tree_map(np.asarray, compute(*built, batch))


# The last call's Objective and args: a loop of calls with one TuneConfig object (frozen) and
# batch size gets the very same objects again instead of rebuilding equal ones (15 us on an
# idle core, 65-100 us just after the previous call, while XLA's threads wind down), and the
# jit then finds its static Objective by identity. An evaluate of 50 gain sets 0.96x (median
# of 8 interleaved rounds, 7 faster). Keyed on the object itself; the default key only.
_LAST: list = [None]  # (cfg, form, built)


def _built(cfg: TuneConfig, key, n: int, nominal: bool, unrolled_cast: bool):
    """``objective.nominal`` (``nominal``) or ``objective.from_config`` of a batch of ``n``;
    call inside ``objective.precision_scope(cfg)``."""
    form = (n, nominal, unrolled_cast)
    last = _LAST[0]  # one tuple, replaced whole: a thread never sees half of another's entry
    if key is None and last is not None and last[0] is cfg and last[1] == form:
        return last[2]
    build = objective.nominal if nominal else objective.from_config
    built = build(cfg, key, n, unrolled_cast)
    if key is None:
        _LAST[0] = (cfg, form, built)
    return built


@xla.entry
def summarize(gains, cfg: TuneConfig, key=None):
    """Per-candidate results of the nominal course's fitness path.

    Args:
        gains: (N, 3) or (3,) PID gains (Kp, Ki, Kd).
        cfg: the configuration (course, robot, sensor, controller, simulation).
        key: PRNG key for sensor noise; default ``jax.random.key(cfg.sensor.noise_seed)``. All
            candidates see the same noise (common random numbers).

    Returns:
        ``wfjax.sim.Summary`` of (N,) NumPy arrays (in the configured precision).
    """

    def compute(obj, args, batch):
        return objective.compiled_summaries(batch, args[0], obj.static, args[1], obj.layout)

    out = _score(cfg, gains, key, compute, nominal=True)
    chex.assert_rank(out.fitness, 1)
    return out


def _fitness_call(obj, args, batch):
    return objective.fitness(obj, batch, args)


def _one_call_fitness(obj, args, batch):
    return objective.fitness(obj._replace(one_call=True), batch, args)


@xla.entry
def evaluate(gains, cfg: TuneConfig, key=None) -> np.ndarray:
    """Fitness of a batch of gains in one compiled, vmapped call.

    Args:
        gains: (N, 3) or (3,) PID gains (Kp, Ki, Kd): NumPy, a list, or a jax.Array on any
            device (placed where the call runs).
        cfg: TuneConfig.
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        (N,) NumPy fitness, lower is better, never NaN. With ``cfg.robust.samples`` > 0 it is
        the robust aggregate over the scenarios (``key`` is then unused: each scenario has
        its own noise draw).
    """
    # The optimisers' form of the ray cast (the same bits): a call of 50 gain sets takes
    # 1.3-1.8x a generation of tune where the reduction took 1.5-1.9x; its first call compiles
    # about 0.4 s longer. One-shot scoring inside wfjax (_final_scores) keeps the reduction.
    # Each device's rollouts as one function (Objective.one_call): 0.74-0.92x, the same bits.
    out = _score(cfg, gains, key, _one_call_fitness, unrolled_cast=True)
    chex.assert_rank(out, 1)
    return out


@xla.entry
def value_and_gradient(gains, cfg: TuneConfig, key=None):
    """Fitness and its gradient for a batch of gains, of the same objective as ``evaluate``
    (the robust aggregate with ``[robust]``).

    Args:
        gains: (N, 3) or (3,) PID gains.
        cfg: TuneConfig.
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        ((N,) fitness, (N, 3) gradient) as NumPy arrays; non-finite gradients are 0. See
        ``wfjax.objective`` for how kinks (min, clamps, collision) are differentiated.
    """
    fitness, grad = _score(
        cfg, gains, key, lambda obj, args, batch: objective.value_and_gradient(obj, batch, args)
    )
    return np.asarray(fitness), np.asarray(grad)


@xla.entry
def gradient(gains, cfg: TuneConfig, key=None) -> np.ndarray:
    """d fitness / d (Kp, Ki, Kd) at one gain set: (3,) -> (3,)."""
    arr = np.asarray(gains)
    if arr.shape != (3,):
        raise ValueError(f"gains has shape {arr.shape}: gradient takes one gain set (3,)")
    return value_and_gradient(arr, cfg, key)[1][0]


def lap_length(cfg: TuneConfig) -> float | None:
    """Length of the followed wall of a closed course (one lap, cm); None for an open one."""
    geo = cfg.geometry
    if not geo.closed:
        return None
    walls = geo.walls[geo.followed]
    return float(np.linalg.norm(walls[:, 1] - walls[:, 0], axis=-1).sum())


@xla.entry
def simulate(gains, cfg: TuneConfig | None = None, key=None) -> Trajectory:
    """Simulate one run of the nominal course with the trajectory path.

    Args:
        gains: (3,) PID gains (Kp, Ki, Kd).
        cfg: TuneConfig (default ``TuneConfig()``).
        key: PRNG key for sensor noise (default from ``cfg.sensor.noise_seed``).

    Returns:
        Trajectory of NumPy arrays.
    """
    cfg = TuneConfig() if cfg is None else cfg

    def compute(obj, args, batch):
        if batch.shape[0] != 1:
            raise ValueError(f"gains has shape {tuple(batch.shape)}: simulate takes one gain set (3,)")
        return objective.trace(batch[0], args[0], obj.static, args[1], obj.layout)

    summary, trace = _score(cfg, gains, key, compute, nominal=True)
    return Trajectory(
        t=np.arange(cfg.simulation.steps) * cfg.simulation.dt,
        walls=np.asarray(cfg.geometry.walls),
        summary={k: np.asarray(v).item() for k, v in summary._asdict().items()},
        **{k: np.asarray(v) for k, v in trace._asdict().items()},
    )


# --------------------------------------------------------------------------- tuning
def _check_seeds(seeds) -> list[int]:
    seeds = list(seeds)
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed={seed!r} is invalid: must be an integer in [0, 2**32)")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds=[] is invalid: must hold at least one seed")
    for seed in seeds:
        if not 0 <= seed < 2**32:
            raise ValueError(f"seed={seed} is invalid: must be an integer in [0, 2**32)")
    return seeds


def _check_config(cfg) -> TuneConfig:
    if not isinstance(cfg, TuneConfig):
        raise ValueError(f"cfg={cfg!r} is invalid: must be a TuneConfig (wfjax.TuneConfig())")
    return cfg


def _check_function(fn, n: int) -> None:
    """Trace ``fn`` once on (n, 3) float32 gains: its output must be (n,) real numbers."""
    if not callable(fn):
        raise ValueError(f"fn={fn!r} is invalid: must be a function (N, 3) -> (N,)")
    try:
        out = jax.eval_shape(fn, jax.ShapeDtypeStruct((n, 3), jnp.float32))
    except Exception as err:  # noqa: BLE001 - any tracing failure of the user's function
        raise ValueError(f"fn could not be traced on gains of shape ({n}, 3) float32: {err}") from err
    shape = getattr(out, "shape", None)
    dtype = getattr(out, "dtype", None)
    if (
        shape != (n,)
        or dtype is None
        or not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer))
    ):
        got = f"{shape} {dtype}" if shape is not None else repr(out)
        raise ValueError(
            f"fn returned {got} for gains of shape ({n}, 3): must return shape ({n},) of real numbers"
        )


@xla.entry
def minimize_seeds(
    fn: Callable, cfg: TuneConfig, seeds, progress: Progress | None = None
) -> list[TuneResult]:
    """``minimize`` for many seeds at once: all colonies in one compiled program."""
    seeds = _check_seeds(seeds)
    cfg = _check_config(cfg)
    _check_function(fn, cfg.population * len(seeds))
    obj, args = objective.from_function(fn, batch=len(seeds) * cfg.population)
    configs = [dataclasses.replace(cfg, seed=seed) for seed in seeds]
    run = plan(cfg)
    carry, histories, timing = driver.run(configs, run, _with_spin_gather(obj, run), args, progress)
    best = np.asarray(carry.best_gains)
    # the best value fn returned during the run (the history's last entry): a second call of fn
    # could differ (noise, a batch-dependent fn) and contradict the history
    fitness = np.asarray(carry.best_fitness)
    never = [seeds[k] for k in range(len(seeds)) if not np.isfinite(carry.best_fitness[k])]
    if never:
        raise ValueError(
            f"fn returned no finite value in {cfg.generations} generations (seeds {never}): "
            "nothing to return; check that it is finite somewhere in the gain box"
        )
    return [
        TuneResult(
            tuple(float(g) for g in best[s]), float(fitness[s]), histories[s], timing, c, {}, versions()
        )
        for s, c in enumerate(configs)
    ]


@xla.entry
def minimize(fn: Callable, cfg: TuneConfig | None = None, progress: Progress | None = None) -> TuneResult:
    """Minimise any jax-traceable ``fn: (N, 3) -> (N,)`` with ``cfg.optimizer``.

    The optimiser searches the gain bounds of ``cfg.encoding``; population, generations,
    seed and hyperparameters come from ``cfg``. The simulator sections are not used.

    Args:
        fn: batched objective, lower is better; NaN counts as +inf.
        cfg: TuneConfig (default ``TuneConfig()``).
        progress: called after each chunk as ``progress(done, total, best, mean)``.
    """
    cfg = TuneConfig() if cfg is None else _check_config(cfg)
    return minimize_seeds(fn, cfg, [cfg.seed], progress)[0]


@xla.entry
def tune_seeds(
    cfg: TuneConfig | None = None, seeds=(0,), progress: Progress | None = None
) -> list[TuneResult]:
    """Tune one colony per seed, all vmapped (and sharded) in one compiled program.

    ``tune_seeds(cfg, [s])[0]`` equals ``tune(replace(cfg, seed=s))``: ``tune`` is this
    with one seed. The timing of each result is that of the whole batch.

    Args:
        cfg: TuneConfig; its ``seed`` is replaced by each of ``seeds``.
        seeds: integers in [0, 2**32).
        progress: called after each chunk as ``progress(done, total, best, mean)``.
    """
    cfg = TuneConfig() if cfg is None else cfg
    seeds = _check_seeds(seeds)
    cfg = _check_config(cfg)
    return tune_many([dataclasses.replace(cfg, seed=seed) for seed in seeds], progress)


def _check_many(configs) -> tuple[list[TuneConfig], Plan]:
    """Configurations that can share one program: equal but for ``seed`` and the numbers in
    the sections of their optimisers (the same structure: population, digits, sizes); and
    their ``Plan``."""
    configs = list(configs)
    if not configs:
        raise ValueError("configs=[] is invalid: must hold at least one TuneConfig")
    first = configs[0]
    for k, c in enumerate(configs):
        if not isinstance(c, TuneConfig):
            raise ValueError(f"configs[{k}]={c!r} is invalid: must be a TuneConfig")
    names = optimizers.stages(first.optimizer)
    ours = plan(first)
    for k, c in enumerate(configs):
        _check_seeds([c.seed])
        for f in dataclasses.fields(TuneConfig):
            if f.name not in ("seed", *names) and getattr(c, f.name) != getattr(first, f.name):
                raise ValueError(
                    f"configs[{k}].{f.name} differs from configs[0].{f.name}: colonies run together "
                    f"may differ only in seed and in the numbers of {' and '.join(names)}"
                )
        theirs = plan(c) if k else ours
        for name, a, b in zip(names, ours.stages, theirs.stages, strict=True):
            if a.key != b.key:
                raise ValueError(
                    f"configs[{k}].{name} differs from configs[0].{name} in structure (a size or a "
                    "choice, not a number): such colonies need separate programs"
                )
    return configs, ours


@xla.entry
def tune_many(configs, progress: Progress | None = None) -> list[TuneResult]:
    """Tune one colony per configuration, all in one compiled program.

    The configurations may differ in ``seed`` and in the numbers of their optimiser's section
    (alpha, beta, evaporation, Q of the ACA; rates of the GA; ...), which are traced params:
    a sensitivity study over many seeds of many settings is one call. They may not differ in
    structure (population, encoding, archive size, schedule). ``tune_many([cfg])[0]`` equals
    ``tune(cfg)``.

    Args:
        configs: TuneConfigs equal but for ``seed`` and their optimiser's numbers.
        progress: called after each chunk as ``progress(done, total, best, mean)``.
    """
    configs, run = _check_many(configs)
    cfg = configs[0]
    shapes = np.zeros((len(configs), 3), np.float32)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        # Compile the final scoring program on the other core while the run compiles and runs;
        # its result (or its exception) is collected below.
        warm_up = pool.submit(devices.carried(_final_scores), shapes, cfg)  # admitted as this call is
        with objective.precision_scope(cfg):
            obj, args = objective.from_config(
                cfg, batch=len(configs) * cfg.population, unrolled_cast=run.unrolled_cast
            )
            obj = _with_spin_gather(obj, run)
            carry, histories, timing = driver.run(configs, run, obj, args, progress)
        warm_up.result()
    best_gains = np.asarray(carry.best_gains)
    summaries, fitness, draws = _final_scores(best_gains, cfg)
    loops = margins.margins_numpy(best_gains, margins.loop_model(cfg))
    results = []
    for s, config in enumerate(configs):
        summary = {k: np.asarray(v)[s].item() for k, v in summaries._asdict().items()}
        if cfg.robust.samples or cfg.requirements.active:  # fitness: robust or penalised; summary nominal
            summary["nominal_fitness"] = summary["fitness"]
            summary["fitness"] = float(fitness[s])
        gains = tuple(float(g) for g in best_gains[s])
        loop = type(loops)(*(v[s] for v in loops))
        checks = diagnostics.diagnose(gains, summary["fitness"], draws[s], summary, config, loop)
        flat = diagnostics.flat_landscape(histories[s], draws[s], summary["fitness"], summary, config)
        checks["flat_landscape"] = flat is not None
        if flat is not None:
            checks["warnings"].insert(0, flat)
        results.append(
            TuneResult(gains, summary["fitness"], histories[s], timing, config, summary, versions(), checks)
        )
    return results


def _with_spin_gather(obj: objective.Objective, run: Plan) -> objective.Objective:
    """``obj`` gathering its devices' fitness with the spinning gather (``wfjax.native``) where
    it is split over several devices, each on a core of its own (``native.suits``), built
    already, wfjax's XLA settings are on (``xla.active``) and the run's optimisers do not use
    the gradient (the gather has no derivative); else as it was (XLA's all-gather, the same bits)."""
    split = obj.devices or devices.device_count()
    spin = xla.active() and not run.uses_gradient and native.suits(split) and native.available(wait=False)
    return obj._replace(spin_gather=spin)


def _final_scores(gains, cfg):
    """Of the final (S, 3) gains: the nominal Summary, the objective's fitness and the fitness
    of each one's perturbed draws (S, DRAWS), in one call with the gains themselves; with
    ``[requirements]`` a second program penalises the summaries' fitness (the margins alone,
    ``objective.penalised``), with ``cfg.robust`` a second call scores the scenarios."""
    draws = diagnostics.perturbed_gains(gains).reshape(-1, 3)
    batch = np.concatenate([gains, draws])
    summaries = summarize(batch, cfg)
    if cfg.robust.samples:  # evaluate's fitness, compiled with the ray cast's reduction (one call)
        fitness = _score(cfg, batch, None, _fitness_call)
    elif cfg.requirements.active:  # the summaries' fitness, penalised: its rollouts are run already
        nominal = summaries.fitness
        fitness = _score(
            cfg, batch, None, lambda obj, args, b: objective.penalised(obj, b, nominal, args), nominal=True
        )
    else:
        fitness = summaries.fitness
    n = gains.shape[0]
    summaries = jax.tree_util.tree_map(lambda a: a[:n], summaries)
    return summaries, fitness[:n], fitness[n:].reshape(n, -1)


@xla.entry
def tune(cfg: TuneConfig | None = None, progress: Progress | None = None) -> TuneResult:
    """Tune the PID gains on the simulator: ``minimize`` of the fitness that ``evaluate`` computes.

    Args:
        cfg: TuneConfig (default: the paper's ACA settings on the default course).
        progress: called after each chunk as ``progress(done, total, best, mean)``.

    Returns:
        TuneResult; ``result.fitness == evaluate(result.gains, cfg)[0]``.
    """
    cfg = TuneConfig() if cfg is None else _check_config(cfg)
    return tune_seeds(cfg, [cfg.seed], progress)[0]
