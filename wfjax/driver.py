"""The generation loop: S colonies, one compiled loop over generations.

A run's structure is compiled once (AOT, kept in a bounded cache: a second run with the same
structure, of any length, does not recompile; the chunk's trip count is an argument) and
called chunk by chunk so that progress can be reported; the key of generation g is
``fold_in(key(seed), g)``, so chunking never changes results. Each generation is ask -> score
all S x N candidates through the Objective in one call -> tell, inside the loop; the
colonies' optimiser params are traced and vmapped, so colonies that differ only in numbers
share the program. A chain ("aca+adam") runs its stages one after another, each later stage
starting from the best gains so far.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax import native, optimizers
from wfjax.optimizers.base import sanitize
from wfjax.results import History, Timing
from wfjax.sim.params import traced_once, zeros_like

Progress = Callable[[int, int, float, float], None]


class Carry(NamedTuple):
    """The generation loop's carry for S colonies (every leaf has a leading S axis)."""

    opt_state: Any
    best_gains: jax.Array  # (S, 3) float32
    best_fitness: jax.Array  # (S,) float32
    key: jax.Array  # (S,) PRNG keys


TELL_STREAM = 1  # a tell's key: its generation's ask key folded with this


def _generation(optimizer, objective, args, opt_params, carry: Carry, generation):
    """One generation of S colonies: ask, score all S x N candidates in one call, tell."""
    keys = jax.vmap(jax.random.fold_in, (0, None))(carry.key, generation)
    gains, population = jax.vmap(optimizer.ask)(keys, carry.opt_state, opt_params)  # (S, N, 3)
    seeds, n = gains.shape[0], gains.shape[1]
    flat_gains = gains.reshape(seeds * n, 3)
    grad = None
    if optimizer.uses_gradient:
        flat, grad = objective.value_and_gradient(flat_gains, args)
        grad = grad.reshape(seeds, n, 3)
    else:
        flat = objective.fitness(flat_gains, args)
    fitness = sanitize(jnp.asarray(flat, jnp.float32).reshape(seeds, n))
    tell_keys = jax.vmap(jax.random.fold_in, (0, None))(keys, TELL_STREAM)  # each colony's own
    opt_state = jax.vmap(optimizer.tell)(tell_keys, carry.opt_state, population, fitness, opt_params, grad)
    # The optimiser's state keeps its own dtypes (float32) when the simulation runs in float64:
    # under x64 an update such as ``eta + (10 - d) / 10`` is promoted, which a scan refuses.
    opt_state = jax.tree_util.tree_map(_keep_dtype, opt_state, carry.opt_state)
    gains = gains.astype(carry.best_gains.dtype)
    k = jnp.argmin(fitness, axis=1)
    generation_best = jnp.take_along_axis(fitness, k[:, None], axis=1)[:, 0]
    candidate = jnp.take_along_axis(gains, k[:, None, None], axis=1)[:, 0]
    improved = generation_best < carry.best_fitness
    best_gains = jnp.where(improved[:, None], candidate, carry.best_gains)
    best_fitness = jnp.where(improved, generation_best, carry.best_fitness)
    # The whole generation's fitness goes back to the host, which takes its mean: a sum
    # inside would be split over devices and its rounding would depend on their number.
    record = (best_fitness, fitness, best_gains)
    return Carry(opt_state, best_gains, best_fitness, carry.key), record


def _keep_dtype(new, old):
    return new if new.dtype == old.dtype else new.astype(old.dtype)


def chunk_lengths(generations: int, chunk: int) -> list[int]:
    """The generations of each call of a run: ``chunk`` each and what is left in the last (61
    in chunks of 50: 50 and 11). Every call runs the same program (``_chunk``'s trip count is
    an argument), and chunking never changes results (tests/test_tune.py)."""
    return [min(chunk, generations - done) for done in range(0, generations, chunk)]


def _chunk(carry, first, count, args, opt_params, optimizer, objective, capacity):
    """``count`` generations (a traced int, 1 to ``capacity``) from generation ``first``: the
    carry after them and their records, in buffers of ``capacity`` rows (the rows past
    ``count`` zeros). The loop's trip count is an argument, so every chunk length of a run's
    structure is one program (the last 11 of 61 generations in chunks of 50, runs of other
    lengths), each generation the very operations a scan over them would compile."""
    step = lambda c, g: _generation(optimizer, objective, args, opt_params, c, g)  # noqa: E731
    generation, (_, shapes) = traced_once(step, carry, first)
    rows = jax.tree_util.tree_map(lambda s: jax.ShapeDtypeStruct((capacity, *s.shape), s.dtype), shapes)

    def body(state):
        done, carry, records = state
        carry, record = generation(carry, first + done)
        put = lambda rows, row: jax.lax.dynamic_update_index_in_dim(rows, row, done, 0)  # noqa: E731
        return done + 1, carry, jax.tree_util.tree_map(put, records, record)

    start = (jnp.zeros((), jnp.int32), carry, zeros_like(rows))
    _, carry, records = jax.lax.while_loop(lambda state: state[0] < count, body, start)
    return carry, records


_chunk_jit = jax.jit(_chunk, static_argnames=("optimizer", "objective", "capacity"))
_COMPILED: collections.OrderedDict = collections.OrderedDict()  # LRU of compiled chunks
_COMPILED_MAX = 32


def _compiled_chunk(carry, args, opt_params, optimizer, objective, capacity):
    """AOT-compile (and cache) a chunk of at most ``capacity`` generations; return (executable,
    compile seconds). The executable takes ``(carry, first, count, args, opt_params)``."""
    signature = jax.tree_util.tree_map(
        lambda a: (jnp.shape(a), jnp.result_type(a)), (carry, args, opt_params)
    )
    cache_key = (optimizer, objective, capacity, str(signature), jax.config.jax_enable_x64)
    if cache_key in _COMPILED:
        _COMPILED.move_to_end(cache_key)
        return _COMPILED[cache_key], 0.0
    start = time.perf_counter()
    number = np.int32(0)
    executable = _chunk_jit.lower(
        carry, number, number, args, opt_params, optimizer=optimizer, objective=objective, capacity=capacity
    ).compile()
    check_memory(executable, carry.best_fitness.shape[0])
    _COMPILED[cache_key] = executable
    while len(_COMPILED) > _COMPILED_MAX:  # user functions passed to minimize are new keys each time
        _COMPILED.popitem(last=False)
    return executable, time.perf_counter() - start


def _read_number(path: str) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def _status_bytes(key: str) -> int | None:
    """A ``/proc/self/status`` size (``VmSize``, ``VmData``) in bytes."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def memory_limits() -> list[tuple[int, str]]:
    """(bytes this process can still get, what limits it) for every limit that applies: the
    machine's MemAvailable, the container's cgroup (v2 or v1) limit less its usage, and the
    process's address-space and data limits (``ulimit -v``, ``-d``) less what it holds."""
    limits = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    limits.append((int(line.split()[1]) * 1024, "the machine's available memory"))
    except OSError:
        try:
            limits.append(
                (os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the machine's free memory")
            )
        except (ValueError, OSError, AttributeError):
            pass
    for limit_path, usage_path in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        limit, usage = _read_number(limit_path), _read_number(usage_path)
        if limit is not None and usage is not None and limit < 1 << 60:
            limits.append((max(limit - usage, 0), "the container's memory limit (cgroup)"))
            break
    try:
        import resource

        for which, key, name in (
            (resource.RLIMIT_AS, "VmSize", "the process's address-space limit (ulimit -v)"),
            (resource.RLIMIT_DATA, "VmData", "the process's data limit (ulimit -d)"),
        ):
            soft = resource.getrlimit(which)[0]
            held = _status_bytes(key)
            if soft != resource.RLIM_INFINITY and held is not None:
                limits.append((max(soft - held, 0), name))
    except (ImportError, OSError, ValueError):
        pass
    return limits


def available_memory() -> int | None:
    """Bytes this process can still get: the tightest of ``memory_limits``, None where unknown."""
    limits = memory_limits()
    return min(limits)[0] if limits else None


# Resident memory per candidate of a generation chunk, measured (float32, default model): a
# population of 1e7 peaked at 14.4 GB (1.44 KiB per candidate); robust scenarios run one
# after another and add none. An optimiser's own state (an ACOR archive) comes on top, at
# STATE_COPIES times its size (the state, the next state, a sort's temporaries).
CANDIDATE_BYTES = 1536
STATE_COPIES = 3


def _refuse_if_short(need: float, how: str, knobs: str) -> None:
    """A ValueError when ``need`` bytes are more than 80% of the tightest memory limit."""
    limits = memory_limits()
    if not limits:
        return
    have, what = min(limits)
    if need > 0.8 * have:
        gib = 2.0**30
        raise ValueError(
            f"this run needs about {need / gib:.2f} GiB ({how}) but {have / gib:.2f} GiB is available "
            f"({what}): reduce {knobs}"
        )


def check_memory_estimate(candidates: int, colonies: int, state_bytes: int = 0, optimizer: str = "") -> None:
    """Refuse, before compiling, a run whose candidates (``CANDIDATE_BYTES`` each) and
    optimiser state (``STATE_COPIES`` x ``state_bytes``) would need more than 80% of the
    memory this process can get; ``check_memory`` checks XLA's own account once compiled."""
    state = (
        f" + the {optimizer} state {STATE_COPIES} x {state_bytes / 2.0**30:.2f} GiB" if state_bytes else ""
    )
    knobs = f"population x colonies ({colonies} colonies now)"
    if state_bytes:
        knobs += (
            f" or the {optimizer} state (acor.archive_size)"
            if optimizer == "acor"
            else " or the state's size"
        )
    _refuse_if_short(
        candidates * CANDIDATE_BYTES + STATE_COPIES * state_bytes,
        f"estimated before compiling: {candidates} candidates x about {CANDIDATE_BYTES} bytes{state}",
        knobs,
    )


def check_memory(executable, colonies: int) -> None:
    """Refuse, before it runs, a compiled chunk that needs more memory than the machine has:
    XLA's own account of its arguments, outputs and temporaries (the ACA's per-ant one-hot
    visits, the candidates x scenarios rollouts) against ``available_memory``."""
    try:
        stats = executable.memory_analysis()
        need = stats.temp_size_in_bytes + stats.argument_size_in_bytes + stats.output_size_in_bytes
    except (AttributeError, NotImplementedError, RuntimeError):
        return
    _refuse_if_short(
        need,
        f"XLA: {stats.temp_size_in_bytes / 2.0**30:.2f} GiB of temporaries",
        f"population x colonies ({colonies} colonies now) or robust.samples",
    )


# The rollout's cost per candidate-step on one device, ns: a fixed part (plant, controller,
# bookkeeping) and one per ray-wall pair, measured on this project's 2-core Xeon (default model,
# float32: 13.3 ms per generation of 1000 candidates x 800 steps on 2 devices, in blocks of 128);
# plus a fixed cost per generation (ask, tell, dispatch, the history): 2.5 ms, fitted so that the
# default run (3.7 ms per generation of 50, measured quiet) is estimated 4% high and 1000
# candidates 20% high (0.7 ms, the ask and tell alone, made the default run's estimate 0.41 s
# for a 1.11-1.21 s run).
STEP_NS, PAIR_NS, GENERATION_S = 6.5, 0.65, 2.5e-3
# [requirements]: each candidate's margins per generation, s, measured the same way (default
# ACA: 5.4 ms per generation of 50 against 4.7 ms without, medians of 5 interleaved runs)
MARGINS_S = 15e-6


def estimated_run_seconds(cfg, colonies: int = 1) -> float:
    """A rough estimate (within a factor of about 2 on the machine it was measured on, more
    elsewhere) of the run time of ``colonies`` colonies of ``cfg``, compile excluded: the
    candidate-steps of every generation (every robust scenario counted) times ``STEP_NS`` +
    ``PAIR_NS`` x rays x walls, over the devices used, plus ``GENERATION_S`` per generation and,
    with ``[requirements]``, ``MARGINS_S`` per candidate."""
    from wfjax import devices

    walls = len(cfg.geometry.walls)
    rays = len(cfg.sensor.angles)
    candidates = colonies * cfg.population
    steps = cfg.simulation.steps  # plant sub-steps cast no rays: left out
    per_step = (STEP_NS + PAIR_NS * rays * walls) * 1e-9
    scenarios = max(1, cfg.robust.samples)
    spread = devices.batch_devices(candidates)
    per_generation = candidates * scenarios * steps * per_step / spread + GENERATION_S
    if cfg.requirements.active:
        per_generation += candidates * MARGINS_S
    return cfg.generations * per_generation


@functools.partial(jax.jit, static_argnames=("optimizer",))
def _init_carry(optimizer, seeds, opt_params):
    """Carry of S colonies; colony s depends on seeds[s] and its own params only."""

    def one(seed, params):
        init_key, key = jax.random.split(jax.random.key(seed))
        return Carry(
            opt_state=optimizer.init(init_key, params),
            best_gains=jnp.zeros(3, jnp.float32),
            best_fitness=jnp.asarray(jnp.inf, jnp.float32),
            key=key,
        )

    return jax.vmap(one)(seeds, opt_params)


def stacked_params(configs, name: str):
    """Optimiser ``name``'s params of each configuration, stacked on a leading colony axis."""
    parts = [optimizers.params(c, name) for c in configs]
    return jax.tree_util.tree_map(lambda *leaves: jax.device_put(np.stack(leaves)), *parts)


def run(configs, plan, objective, args, progress: Progress | None = None):
    """Run one colony per configuration (equal but for seeds and optimiser numbers), by their
    ``wfjax.plan.Plan``.

    Returns:
        (final Carry (NumPy), [History per colony], Timing); the stages of a chain are
        concatenated in the histories and summed in the timing.
    """
    carry = None
    histories = None
    compile_s = run_s = 0.0
    generations = 0
    for planned in plan.stages:
        stage = [planned.config(c) for c in configs]
        optimizer = planned.optimizer
        opt_params = stacked_params(stage, planned.name)
        if carry is None:
            seeds = np.asarray([c.seed for c in stage], np.uint32)
            carry, compile_s = _first_carry(stage[0], optimizer, seeds, opt_params, objective, args)
        else:  # start from the best so far, keeping its record (never worse than before)
            start = jax.vmap(optimizer.init_at)(jnp.asarray(carry.best_gains), opt_params)
            carry = carry._replace(opt_state=start)
        carry, parts, timing = _run_chunks(stage[0], optimizer, opt_params, carry, objective, args, progress)
        histories = (
            parts if histories is None else [_concat(a, b) for a, b in zip(histories, parts, strict=True)]
        )
        compile_s += timing.compile_s
        run_s += timing.run_s
        generations += stage[0].generations
    return carry, histories, Timing(compile_s, run_s, 1000.0 * run_s / generations)


def _first_carry(cfg, optimizer, seeds, opt_params, objective, args):
    """The colonies' initial Carry, computed (and its small program compiled) on another
    thread while the first chunk compiles here from the carry's shapes; returns (carry, the
    chunk's compile seconds). The chunk is then in the cache for ``_run_chunks``."""
    shapes = jax.eval_shape(_init_carry, optimizer, seeds, opt_params)
    state_bytes = sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree_util.tree_leaves(shapes.opt_state))
    check_memory_estimate(len(seeds) * cfg.population, len(seeds), state_bytes, cfg.optimizer.split("+")[0])
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        init = pool.submit(_init_carry, optimizer, seeds, opt_params)
        _, seconds = _compiled_chunk(shapes, args, opt_params, optimizer, objective, cfg.chunk)
        return init.result(), seconds


def _concat(a: History, b: History) -> History:
    return History(*(np.concatenate(parts) for parts in zip(a, b, strict=True)))


def _run_chunks(cfg, optimizer, opt_params, carry, objective, args, progress):
    """The stage's generations in chunks (``chunk_lengths``), each a call of the one compiled
    program, which is compiled first; then each chunk is dispatched before the previous one's
    record is read back (JAX runs the call on its own threads), so the host's work between
    chunks (the call's launch and argument checks, the record's copy, ``progress``) runs while
    the devices compute: on two CPU devices that work is about 1.4 ms a chunk. The programs and
    their inputs are the same as one chunk at a time: so are the results."""
    lengths = chunk_lengths(cfg.generations, cfg.chunk)
    executable, compile_s = _compiled_chunk(carry, args, opt_params, optimizer, objective, cfg.chunk)
    records = []
    in_flight = None  # (carry, record, length, generations done) of the chunk the devices are running

    def collect(chunk):
        chunk_carry, record, length, done = chunk
        record = tuple(rows[:length] for rows in jax.device_get(record))
        records.append(record)
        if progress is not None:
            best_now = float(np.min(record[0][-1]))
            progress(done, cfg.generations, best_now, float(finite_mean(record[1][-1])[0]))
        return chunk_carry

    start = time.perf_counter()
    with native.running(objective.spin_gather):
        done = 0
        try:
            for length in lengths:
                carry, record = executable(carry, np.int32(done), np.int32(length), args, opt_params)
                done += length
                previous, in_flight = in_flight, (carry, record, length, done)
                if previous is not None:
                    collect(previous)
            last, in_flight = in_flight, None
            carry = jax.block_until_ready(collect(last))
        finally:
            if in_flight is not None:  # interrupted: let the running chunk finish first
                jax.block_until_ready(in_flight[0])
    run_s = time.perf_counter() - start
    best, fitness, gains = (np.concatenate(parts) for parts in zip(*records, strict=True))
    num_colonies = best.shape[1]
    histories = [
        History(best[:, s], finite_mean(fitness[:, s]), fitness[:, s].min(axis=1), gains[:, s])
        for s in range(num_colonies)
    ]
    timing = Timing(compile_s, run_s, 1000.0 * run_s / cfg.generations)
    return jax.device_get(carry), histories, timing


def finite_mean(fitness: np.ndarray) -> np.ndarray:
    """(G, N) -> (G,) mean of each generation's finite values (float64; inf if none)."""
    finite = np.isfinite(fitness)
    total = np.where(finite, fitness, 0.0).astype(np.float64).sum(axis=1)
    count = finite.sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)
