"""Running an optimiser: ``minimize`` on any batched function, ``tune`` on the simulator.

A run is a ``lax.scan`` over generations, compiled once per chunk length and called
chunk by chunk so that progress can be reported; the key of generation g is
``fold_in(key(seed), g)``, so chunking does not change results. Each generation is
ask -> score all candidates in one vmapped call -> tell, inside the compiled scan.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import _evaluate, _io, _rollout, optimizers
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
        return jax.vmap(lambda g: _rollout.rollout(g, params, self.static, key).fitness)(gains)


class _UserFitness(NamedTuple):
    fn: Callable

    def __call__(self, gains, args):
        del args
        return self.fn(gains)


def _generation(optimizer, fitness_fn, fitness_args, carry: _Carry, generation):
    key = jax.random.fold_in(carry.key, generation)
    gains, population = optimizer.ask(key, carry.opt_state)
    fitness = optimizers.base.sanitize(jnp.asarray(fitness_fn(gains, fitness_args), jnp.float32))
    opt_state = optimizer.tell(carry.opt_state, population, fitness)
    k = jnp.argmin(fitness)
    improved = fitness[k] < carry.best_fitness
    best_gains = jnp.where(improved, gains[k], carry.best_gains)
    best_fitness = jnp.where(improved, fitness[k], carry.best_fitness)
    finite = jnp.isfinite(fitness)
    mean = jnp.sum(jnp.where(finite, fitness, 0.0)) / jnp.maximum(jnp.sum(finite), 1)
    record = (best_fitness, mean, fitness[k], best_gains)
    return _Carry(opt_state, best_gains, best_fitness, carry.key), record


def _chunk(carry, first, fitness_args, optimizer, fitness_fn, length):
    step = lambda c, g: _generation(optimizer, fitness_fn, fitness_args, c, g)  # noqa: E731
    return jax.lax.scan(step, carry, first + jnp.arange(length))


_chunk_jit = jax.jit(_chunk, static_argnames=("optimizer", "fitness_fn", "length"))
_COMPILED: dict = {}


def _compiled_chunk(carry, first, fitness_args, optimizer, fitness_fn, length):
    """AOT-compile (and cache) a chunk; return (executable, compile seconds)."""
    signature = jax.tree_util.tree_map(
        lambda a: (jnp.shape(a), jnp.result_type(a)), (carry, first, fitness_args)
    )
    cache_key = (optimizer, fitness_fn, length, str(signature), jax.config.jax_enable_x64)
    if cache_key in _COMPILED:
        return _COMPILED[cache_key], 0.0
    start = time.perf_counter()
    executable = _chunk_jit.lower(
        carry, first, fitness_args, optimizer=optimizer, fitness_fn=fitness_fn, length=length
    ).compile()
    _COMPILED[cache_key] = executable
    return executable, time.perf_counter() - start


def _init_carry(optimizer, seed):
    init_key, key = jax.random.split(jax.random.key(seed))
    return _Carry(
        opt_state=optimizer.init(init_key),
        best_gains=jnp.zeros(3, jnp.float32),
        best_fitness=jnp.asarray(jnp.inf, jnp.float32),
        key=key,
    )


Progress = Callable[[int, int, float, float], None]


def _run(cfg: TuneConfig, fitness_fn, fitness_args, progress: Progress | None):
    optimizer = optimizers.make(cfg)
    carry = _init_carry(optimizer, cfg.seed)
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
            progress(done, cfg.generations, float(record[0][-1]), float(record[1][-1]))
    best, mean, gen_best, gains = (np.concatenate(parts) for parts in zip(*records, strict=True))
    history = History(best, mean, gen_best, gains)
    timing = Timing(compile_s, run_s, 1000.0 * run_s / cfg.generations)
    return carry, history, timing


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


def _result(cfg, carry, history, timing, fitness, summary) -> TuneResult:
    gains = tuple(float(g) for g in np.asarray(carry.best_gains))
    return TuneResult(gains, fitness, history, timing, cfg, summary, _versions())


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
    fitness_fn = _UserFitness(fn)
    carry, history, timing = _run(cfg, fitness_fn, (), progress)
    best = jnp.asarray(carry.best_gains)[None, :]
    fitness = float(optimizers.base.sanitize(jnp.asarray(fn(jnp.concatenate([best, best])))[0]))
    return _result(cfg, carry, history, timing, fitness, {})


def tune(cfg: TuneConfig | None = None, progress: Progress | None = None) -> TuneResult:
    """Tune the PID gains on the simulator: ``minimize`` of the fitness that ``evaluate`` computes.

    Args:
        cfg: TuneConfig (default: the paper's ACA settings on the default course).
        progress: called after each chunk as ``progress(done, total, best, mean)``.

    Returns:
        TuneResult; ``result.fitness == evaluate(result.gains, cfg)[0]``.
    """
    cfg = TuneConfig() if cfg is None else cfg
    with _evaluate.precision_scope(cfg):
        params, static = _rollout.sim_params(cfg, dtype=cfg.simulation.precision)
        key = jax.random.key(cfg.seed)
        carry, history, timing = _run(cfg, _SimFitness(static), (params, key), progress)
    summary = _evaluate.summarize(np.asarray(carry.best_gains), cfg)
    summary = {k: np.asarray(v)[0].item() for k, v in summary._asdict().items()}
    return _result(cfg, carry, history, timing, summary["fitness"], summary)
