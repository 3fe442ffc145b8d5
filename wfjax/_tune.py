"""Running an optimiser: ``minimize`` on any batched function, ``tune`` on the simulator.

A run is a ``lax.scan`` over generations, compiled once per chunk length and called
chunk by chunk so that progress can be reported; the key of generation g is
``fold_in(key(seed), g)``, so chunking does not change results. Each generation is
ask -> score all candidates in one vmapped call -> tell, inside the compiled scan.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import json
import platform
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import _devices, _evaluate, _io, _rollout, optimizers
from wfjax._config import TuneConfig


class History(NamedTuple):
    """Per-generation records, NumPy arrays of length G = generations.

    Attributes:
        best_fitness: (G,) best-so-far fitness.
        mean_fitness: (G,) mean of the generation's finite fitness values.
        generation_best: (G,) best fitness within the generation.
        best_gains: (G, 3) best-so-far gains.
    """

    best_fitness: np.ndarray
    mean_fitness: np.ndarray
    generation_best: np.ndarray
    best_gains: np.ndarray


class Timing(NamedTuple):
    """Wall-clock seconds: ``compile_s`` (0 when the program was already compiled),
    ``run_s`` (all generations, compile excluded) and ``ms_per_generation``."""

    compile_s: float
    run_s: float
    ms_per_generation: float


class _Carry(NamedTuple):
    opt_state: Any
    best_gains: jax.Array  # (3,)
    best_fitness: jax.Array  # ()
    key: jax.Array


class _SimFitness(NamedTuple):
    """The simulator's fitness as a hashable callable ``(gains (N, 3), params) -> (N,)``."""

    static: _rollout.RolloutStatic

    def __call__(self, gains, args):
        params, key = args
        return _evaluate.batch_summaries(gains, params, self.static, key).fitness


class _RobustFitness(NamedTuple):
    """The robust aggregate over stacked scenarios, ``(gains (N, 3), (stacked, keys)) -> (N,)``."""

    static: _rollout.RolloutStatic
    how: str
    alpha: float

    def __call__(self, gains, args):
        from wfjax import _robust

        stacked, keys = args
        return _robust.robust_fitness_batch(gains, stacked, self.static, keys, self.how, self.alpha)


class _UserFitness(NamedTuple):
    fn: Callable

    def __call__(self, gains, args):
        del args
        n = gains.shape[0]
        padded = _devices.shard_candidates(_devices.pad_candidates(gains, _devices.padded_size(n)))
        return self.fn(padded)[:n]


def _generation(optimizer, fitness_fn, fitness_args, carry: _Carry, generation):
    """One generation of S colonies (carry batched over seeds): ask, score all S x N
    candidates in one call, tell."""
    keys = jax.vmap(jax.random.fold_in, (0, None))(carry.key, generation)
    gains, population = jax.vmap(optimizer.ask)(keys, carry.opt_state)  # (S, N, 3)
    seeds, n = gains.shape[0], gains.shape[1]
    flat_gains = gains.reshape(seeds * n, 3)
    if optimizer.uses_gradient:
        flat, pullback = jax.vjp(lambda g: jnp.asarray(fitness_fn(g, fitness_args), jnp.float32), flat_gains)
        (grad,) = pullback(jnp.ones_like(flat))
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0).reshape(seeds, n, 3)
    else:
        flat = jnp.asarray(fitness_fn(flat_gains, fitness_args), jnp.float32)
    fitness = optimizers.base.sanitize(flat.reshape(seeds, n))
    if optimizer.uses_gradient:
        opt_state = jax.vmap(optimizer.tell)(carry.opt_state, population, fitness, grad)
    else:
        opt_state = jax.vmap(optimizer.tell)(carry.opt_state, population, fitness)
    k = jnp.argmin(fitness, axis=1)
    generation_best = jnp.take_along_axis(fitness, k[:, None], axis=1)[:, 0]
    candidate = jnp.take_along_axis(gains, k[:, None, None], axis=1)[:, 0]
    improved = generation_best < carry.best_fitness
    best_gains = jnp.where(improved[:, None], candidate, carry.best_gains)
    best_fitness = jnp.where(improved, generation_best, carry.best_fitness)
    # The whole generation's fitness goes back to the host, which takes its mean: a sum
    # inside would be split over devices and its rounding would depend on their number.
    record = (best_fitness, fitness, best_gains)
    return _Carry(opt_state, best_gains, best_fitness, carry.key), record


def _chunk(carry, first, fitness_args, optimizer, fitness_fn, length):
    step = lambda c, g: _generation(optimizer, fitness_fn, fitness_args, c, g)  # noqa: E731
    return jax.lax.scan(step, carry, first + jnp.arange(length))


_chunk_jit = jax.jit(_chunk, static_argnames=("optimizer", "fitness_fn", "length"))
_COMPILED: collections.OrderedDict = collections.OrderedDict()  # LRU of compiled chunks
_COMPILED_MAX = 32


def _compiled_chunk(carry, first, fitness_args, optimizer, fitness_fn, length):
    """AOT-compile (and cache) a chunk; return (executable, compile seconds)."""
    signature = jax.tree_util.tree_map(
        lambda a: (jnp.shape(a), jnp.result_type(a)), (carry, first, fitness_args)
    )
    cache_key = (optimizer, fitness_fn, length, str(signature), jax.config.jax_enable_x64)
    if cache_key in _COMPILED:
        _COMPILED.move_to_end(cache_key)
        return _COMPILED[cache_key], 0.0
    start = time.perf_counter()
    executable = _chunk_jit.lower(
        carry, first, fitness_args, optimizer=optimizer, fitness_fn=fitness_fn, length=length
    ).compile()
    _COMPILED[cache_key] = executable
    while len(_COMPILED) > _COMPILED_MAX:  # user functions passed to minimize are new keys each time
        _COMPILED.popitem(last=False)
    return executable, time.perf_counter() - start


@functools.partial(jax.jit, static_argnames=("optimizer",))
def _init_carry(optimizer, seeds):
    """Carry of S colonies, one per seed; colony s depends on seeds[s] only (one compiled call)."""

    def one(seed):
        init_key, key = jax.random.split(jax.random.key(seed))
        return _Carry(
            opt_state=optimizer.init(init_key),
            best_gains=jnp.zeros(3, jnp.float32),
            best_fitness=jnp.asarray(jnp.inf, jnp.float32),
            key=key,
        )

    return jax.vmap(one)(seeds)


Progress = Callable[[int, int, float, float], None]


def _init_colonies(configs) -> _Carry:
    """Initial carry of one colony per configuration (stacked); colonies whose configurations
    share an optimiser factory are initialised together in one call."""
    parts = []
    start = 0
    while start < len(configs):
        optimizer = optimizers.make(configs[start])
        end = start
        while end < len(configs) and optimizers.make(configs[end]) is optimizer:
            end += 1
        seeds = np.asarray([c.seed for c in configs[start:end]], np.uint32)
        parts.append(_init_carry(optimizer, seeds))
        start = end
    return jax.tree_util.tree_map(lambda *leaves: jnp.concatenate(leaves), *parts)


def _run(cfg: TuneConfig, seeds, fitness_fn, fitness_args, progress: Progress | None, configs=None):
    """Run S colonies in one compiled program; return carry and per-seed histories.

    ``aca+adam`` runs the ACA for ``generations``, then projected Adam for ``adam.steps``
    from each seed's ACA best, continuing its best-so-far (so it is never worse than the
    ACA alone on the same seed); the histories are concatenated.
    """
    configs = configs or [dataclasses.replace(cfg, seed=seed) for seed in seeds]
    if cfg.optimizer != "aca+adam":
        optimizer = optimizers.make(cfg)
        carry = _init_colonies(configs)
        return _run_chunks(cfg, optimizer, carry, len(seeds), fitness_fn, fitness_args, progress)
    aca_cfg = dataclasses.replace(cfg, optimizer="aca")
    aca = optimizers.make(aca_cfg)
    carry = _init_colonies([dataclasses.replace(c, optimizer="aca") for c in configs])
    carry, first, t1 = _run_chunks(aca_cfg, aca, carry, len(seeds), fitness_fn, fitness_args, progress)
    adam, init_at = optimizers.adam.make_adam(cfg.adam, cfg.encoding, cfg.adam.steps)
    polish = carry._replace(opt_state=jax.vmap(init_at)(jnp.asarray(carry.best_gains)))
    adam_cfg = dataclasses.replace(cfg, optimizer="adam", generations=cfg.adam.steps)
    carry, second, t2 = _run_chunks(adam_cfg, adam, polish, len(seeds), fitness_fn, fitness_args, progress)
    histories = [
        History(*(np.concatenate(parts) for parts in zip(a, b, strict=True)))
        for a, b in zip(first, second, strict=True)
    ]
    generations = cfg.generations + cfg.adam.steps
    run_s = t1.run_s + t2.run_s
    return carry, histories, Timing(t1.compile_s + t2.compile_s, run_s, 1000.0 * run_s / generations)


def _run_chunks(cfg, optimizer, carry, num_seeds, fitness_fn, fitness_args, progress):
    records = []
    compile_s = run_s = 0.0
    done = 0
    while done < cfg.generations:
        length = min(cfg.chunk, cfg.generations - done)
        first = jnp.asarray(done, jnp.int32)
        executable, seconds = _compiled_chunk(carry, first, fitness_args, optimizer, fitness_fn, length)
        compile_s += seconds
        start = time.perf_counter()
        carry, record = executable(carry, first, fitness_args)
        record = jax.device_get(record)
        run_s += time.perf_counter() - start
        records.append(record)
        done += length
        if progress is not None:
            best_now = float(np.min(record[0][-1]))
            progress(done, cfg.generations, best_now, float(_finite_mean(record[1][-1])[0]))
    best, fitness, gains = (np.concatenate(parts) for parts in zip(*records, strict=True))
    histories = [
        History(best[:, s], _finite_mean(fitness[:, s]), fitness[:, s].min(axis=1), gains[:, s])
        for s in range(num_seeds)
    ]
    timing = Timing(compile_s, run_s, 1000.0 * run_s / cfg.generations)
    return jax.device_get(carry), histories, timing


def _finite_mean(fitness: np.ndarray) -> np.ndarray:
    """(G, N) -> (G,) mean of each generation's finite values (float64; inf if none)."""
    finite = np.isfinite(fitness)
    total = np.where(finite, fitness, 0.0).astype(np.float64).sum(axis=1)
    count = finite.sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def _versions() -> dict:
    from wfjax import __version__

    return {
        "wfjax": __version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of a run.

    Attributes:
        gains: (Kp, Ki, Kd) best gains found (the float32 values that were scored).
        fitness: fitness of ``gains``, equal to ``evaluate(gains, config)`` (or ``fn``).
        history: per-generation History.
        timing: Timing.
        config: the TuneConfig of the run (its ``seed`` and ``optimizer`` included).
        summary: scalar results of the best run (objective, true_mse, crashed, progress, ...);
            empty for ``minimize``.
        versions: package versions that produced it.
    """

    gains: tuple
    fitness: float
    history: History
    timing: Timing
    config: TuneConfig
    summary: dict
    versions: dict

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def optimizer(self) -> str:
        return self.config.optimizer

    def to_dict(self) -> dict:
        return {
            "format": "wfjax.TuneResult/1",
            "gains": list(self.gains),
            "fitness": self.fitness,
            "history": {k: np.asarray(v).tolist() for k, v in self.history._asdict().items()},
            "timing": self.timing._asdict(),
            "config": self.config.to_dict(),
            "summary": self.summary,
            "versions": self.versions,
        }

    def to_json(self, path) -> None:
        """Write the result (config, seed and versions included) to ``path``, whole."""
        _io.write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=True))

    @classmethod
    def from_dict(cls, data: dict) -> TuneResult:
        if data.get("format") != "wfjax.TuneResult/1":
            raise ValueError(f"not a wfjax result: format={data.get('format')!r}")
        history = History(**{k: np.asarray(v, dtype=np.float64) for k, v in data["history"].items()})
        return cls(
            gains=tuple(float(g) for g in data["gains"]),
            fitness=float(data["fitness"]),
            history=history,
            timing=Timing(**data["timing"]),
            config=TuneConfig.from_dict(data["config"]),
            summary=dict(data["summary"]),
            versions=dict(data["versions"]),
        )

    @classmethod
    def from_json(cls, path) -> TuneResult:
        """Read a result written by ``to_json``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"result file not found: {path}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON: {err}") from None
        return cls.from_dict(data)


def _check_seeds(seeds) -> list[int]:
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds=[] is invalid: must hold at least one seed")
    for seed in seeds:
        if not 0 <= seed < 2**32:
            raise ValueError(f"seed={seed} is invalid: must be an integer in [0, 2**32)")
    return seeds


def minimize_seeds(
    fn: Callable, cfg: TuneConfig, seeds, progress: Progress | None = None
) -> list[TuneResult]:
    """``minimize`` for many seeds at once: all colonies in one compiled program."""
    seeds = _check_seeds(seeds)
    fitness_fn = _UserFitness(fn)
    carry, histories, timing = _run(cfg, seeds, fitness_fn, (), progress)
    best = jnp.asarray(carry.best_gains)
    fitness = np.asarray(optimizers.base.sanitize(fitness_fn(best, ())))
    return [
        TuneResult(
            tuple(float(g) for g in best[s]),
            float(fitness[s]),
            histories[s],
            timing,
            dataclasses.replace(cfg, seed=seed),
            {},
            _versions(),
        )
        for s, seed in enumerate(seeds)
    ]


def minimize(fn: Callable, cfg: TuneConfig | None = None, progress: Progress | None = None) -> TuneResult:
    """Minimise any jax-traceable ``fn: (N, 3) -> (N,)`` with ``cfg.optimizer``.

    The optimiser searches the gain bounds of ``cfg.encoding``; population, generations,
    seed and hyperparameters come from ``cfg``. The simulator sections are not used.

    Args:
        fn: batched objective, lower is better; NaN counts as +inf.
        cfg: TuneConfig (default ``TuneConfig()``).
        progress: called after each chunk as ``progress(done, total, best, mean)``.
    """
    cfg = TuneConfig() if cfg is None else cfg
    return minimize_seeds(fn, cfg, [cfg.seed], progress)[0]


def _warm_summaries(cfg, count):
    with contextlib.suppress(Exception):  # any real error resurfaces in the main thread
        _evaluate.summarize(np.zeros((count, 3), np.float32), cfg)
        if cfg.robust.samples:
            _evaluate.evaluate(np.zeros((count, 3), np.float32), cfg)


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
    return tune_many([dataclasses.replace(cfg, seed=seed) for seed in seeds], progress)


def _check_many(configs) -> list[TuneConfig]:
    configs = list(configs)
    if not configs:
        raise ValueError("configs=[] is invalid: must hold at least one TuneConfig")
    first = configs[0]
    for k, c in enumerate(configs):
        if not isinstance(c, TuneConfig):
            raise ValueError(f"configs[{k}]={c!r} is invalid: must be a TuneConfig")
        _check_seeds([c.seed])
        for f in dataclasses.fields(TuneConfig):
            if f.name not in ("seed", "aca") and getattr(c, f.name) != getattr(first, f.name):
                raise ValueError(
                    f"configs[{k}].{f.name} differs from configs[0].{f.name}: colonies run together "
                    "may differ only in seed and aca (its hyperparameters are traced state)"
                )
    return configs


def tune_many(configs, progress: Progress | None = None) -> list[TuneResult]:
    """Tune one colony per configuration, all in one compiled program.

    The configurations may differ in ``seed`` and in the ``aca`` section (the ACA keeps
    alpha, beta, evaporation and Q in its state): a sensitivity study or many seeds of
    many settings is one call. ``tune_many([cfg])[0]`` equals ``tune(cfg)``.

    Args:
        configs: TuneConfigs equal but for ``seed`` and ``aca``.
        progress: called after each chunk as ``progress(done, total, best, mean)``.
    """
    configs = _check_many(configs)
    cfg = configs[0]
    seeds = [c.seed for c in configs]
    # Compile the final summary's program on the other core while the run compiles and runs.
    warm_up = threading.Thread(target=_warm_summaries, args=(cfg, len(seeds)), daemon=True)
    warm_up.start()
    with _evaluate.precision_scope(cfg):
        if cfg.robust.samples:
            from wfjax import _robust

            stacked, static, keys = _robust.stacked_params(cfg)
            fitness_fn = _RobustFitness(static, cfg.robust.aggregate, float(cfg.robust.cvar_alpha))
            fitness_args = (stacked, keys)
        else:
            params, static = _rollout.sim_params(cfg, dtype=cfg.simulation.precision)
            key = jax.random.key(cfg.sensor.noise_seed)  # common to all seeds and candidates
            fitness_fn, fitness_args = _SimFitness(static), (params, key)
        carry, histories, timing = _run(cfg, seeds, fitness_fn, fitness_args, progress, configs)
    warm_up.join()
    best_gains = np.asarray(carry.best_gains)
    summaries = _evaluate.summarize(best_gains, cfg)
    robust_fitness = _evaluate.evaluate(best_gains, cfg) if cfg.robust.samples else None
    results = []
    for s, config in enumerate(configs):
        summary = {k: np.asarray(v)[s].item() for k, v in summaries._asdict().items()}
        if robust_fitness is not None:  # fitness is the robust aggregate; summary the nominal run
            summary["nominal_fitness"] = summary["fitness"]
            summary["fitness"] = float(robust_fitness[s])
        gains = tuple(float(g) for g in np.asarray(carry.best_gains[s]))
        results.append(
            TuneResult(gains, summary["fitness"], histories[s], timing, config, summary, _versions())
        )
    return results


def tune(cfg: TuneConfig | None = None, progress: Progress | None = None) -> TuneResult:
    """Tune the PID gains on the simulator: ``minimize`` of the fitness that ``evaluate`` computes.

    Args:
        cfg: TuneConfig (default: the paper's ACA settings on the default course).
        progress: called after each chunk as ``progress(done, total, best, mean)``.

    Returns:
        TuneResult; ``result.fitness == evaluate(result.gains, cfg)[0]``.
    """
    cfg = TuneConfig() if cfg is None else cfg
    return tune_seeds(cfg, [cfg.seed], progress)[0]
