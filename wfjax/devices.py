"""Spreading candidates over the local devices (``jax.shard_map``).

On a CPU, XLA runs a fused loop on one core; exposing the cores as host devices
(``use_cpu_cores``, before JAX starts) and splitting the candidate axis over them uses
them all (``map_candidates``: one block per device, one gather back). A batch below
``CROSSOVER`` candidates stays on one device. On a GPU the same code splits over the GPUs.
Each candidate is computed on its own, so results do not depend on the device count. The
public entry points run a few at a time per process (``admitted``), which XLA's CPU client
needs when many threads call them at once.
"""

from __future__ import annotations

import functools
import os
import queue
import threading
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from wfjax import xla

AXIS = "candidates"


def use_cpu_cores(count: int | None = None, warn: bool = True) -> int:
    """Expose ``count`` CPU cores (default: all) as JAX host devices, and turn wfjax's XLA
    settings on (``wfjax.xla.apply``).

    Must run before JAX executes anything; afterwards it changes nothing (and warns,
    unless ``warn=False``).
    Ignored when JAX's default backend is not the CPU.

    Returns:
        The number of local devices JAX will use (asking starts JAX's backend).
    """
    request_cpu_cores(count, warn)
    return jax.local_device_count()


def request_cpu_cores(count: int | None = None, warn: bool = True) -> None:
    """``use_cpu_cores`` without starting JAX's backend: a later call (or
    ``jax.distributed.initialize``) can still change the setting."""
    count = count or os.cpu_count() or 1
    xla.apply()
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError:
        if warn:
            warnings.warn(
                "wfjax.use_cpu_cores: JAX has already started; keeping its devices",
                stacklevel=3,
            )


def device_count() -> int:
    return jax.local_device_count()


# Below this many candidates a call runs on one device: splitting it costs more in padding,
# collectives and compile time than the second core saves (the ACA per generation at 20
# candidates: 2.1 ms on one device, 3.9 ms on two; at 50: 4.5 vs 3.9 ms; 2-core Xeon).
CROSSOVER = 32


# XLA's CPU client admits 32 computations in flight per device; the launch of one more blocks
# a thread of the two-thread pool that launches split calls (one program over several devices,
# its blocks gathered at the end) until one finishes. When the other device's half of a split
# call waits behind that launch, the gather never completes and XLA aborts the process after
# 40 s: 36 or more threads calling ``wfjax.evaluate`` at once did so on 2 CPU devices (32 did
# not; tests/test_devices.py). So wfjax's entry points (``wfjax.xla.entry``) run ENTRY_SLOTS at
# a time per process; one keeps at most about five computations in flight (a run's two
# pipelined chunks, its initial carry and final scoring prepared beside them), 20 in all. A
# call from inside another on the same thread (a progress callback that evaluates) passes, as
# does the work an entry point hands to a helper thread and waits for (``carried``).
ENTRY_SLOTS = 4


class _Admission(threading.local):
    inside = False  # whether this thread runs inside an admitted call


_admission = _Admission()
_slots = queue.SimpleQueue()  # a token per free slot: 0.5 us a call (a BoundedSemaphore took 4.7)
for _ in range(ENTRY_SLOTS):
    _slots.put(None)


def admitted(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` once one of ``ENTRY_SLOTS`` is free (at once inside an admitted
    call of this thread, or of the thread that handed it over with ``carried``)."""
    if _admission.inside:
        return fn(*args, **kwargs)
    token = _slots.get()
    try:
        _admission.inside = True
        return fn(*args, **kwargs)
    finally:
        _admission.inside = False
        _slots.put(token)


def carried(fn):
    """``fn`` for a helper thread to run on behalf of this one, admitted as this thread is: a
    helper of an admitted call takes no slot of its own (its caller holds one and waits for
    it, so with every slot held so, a helper that waited for one would never get it)."""
    if not _admission.inside:
        return fn

    @functools.wraps(fn)
    def run(*args, **kwargs):
        before = _admission.inside
        _admission.inside = True
        try:
            return fn(*args, **kwargs)
        finally:
            _admission.inside = before

    return run


def batch_devices(n: int | None) -> int:
    """How many devices a batch of ``n`` candidates is split over: one below ``CROSSOVER``,
    every local device from it on (and for an unknown size, None). Results do not depend on
    it (each candidate is computed on its own; tests/test_devices.py)."""
    return 1 if n is not None and n < CROSSOVER else device_count()


def _used(count: int | None) -> list:
    devices = jax.local_devices()
    return devices if count is None else devices[: max(1, count)]


def padded_size(n: int, count: int | None = None) -> int:
    """Smallest multiple of (2 x devices) >= n, over ``count`` devices (default all): every
    device gets the same number of candidates, and never a batch of one (XLA compiles that
    as scalar code, whose last-bit rounding differs from the vectorised code used for larger
    batches)."""
    quantum = 2 * len(_used(count))
    return -(-n // quantum) * quantum


def pad_candidates(x: jax.Array, n_padded: int) -> jax.Array:
    """Pad the leading axis to ``n_padded`` by repeating the last candidate."""
    n = x.shape[0]
    if n == n_padded:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (n_padded - n, *x.shape[1:]))])


def placed_like(x: jax.Array, tree) -> jax.Array:
    """``x`` on the devices of ``tree``'s arrays where it is committed to others (a user's gains
    or key put on one device, which a compiled call over other devices refuses); as it is
    where it is uncommitted or there already."""
    if not isinstance(x, jax.Array) or not x.committed:
        return x
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves or x.sharding.device_set == leaves[0].sharding.device_set:
        return x
    return jax.device_put(x, leaves[0].sharding)


def replicate(tree, count: int | None = None):
    """Place a pytree of arrays on ``count`` local devices (default all; one: the first), once,
    so that compiled calls that take it do not copy it between devices on every call."""
    devices = _used(count)
    if len(devices) == 1:
        return jax.device_put(tree, devices[0]) if count is not None else tree
    sharding = NamedSharding(Mesh(np.asarray(devices), (AXIS,)), PartitionSpec())
    return jax.device_put(tree, sharding)


def map_candidates(fn, gains: jax.Array, args, count: int | None = None, spin: bool = False):
    """``fn(gains, args)`` with the (padded) candidate axis split over ``count`` local devices
    (default all): each device runs ``fn`` on its block (``jax.shard_map``; ``args``
    replicated), and the per-candidate results are gathered back, replicated, in one
    collective. What comes before and after (the optimiser's ask and tell) then runs whole on
    every device, with no collectives of its own (left to the partitioner, the ACA's tell
    needed ten per generation).

    Args:
        fn: ``(gains (M, ...), args) -> pytree of (M, ...) arrays``, candidates independent.
        gains: (N, ...) with N a multiple of the device count (``padded_size``).
        spin: gather with ``wfjax.native.gather`` (a barrier that spins) instead of XLA's
            all-gather: the same bytes; only where ``native.available()``, and only in a
            program run under ``native.running``.
    """
    devices = _used(count)
    if len(devices) == 1:
        return fn(gains, args)
    mesh = Mesh(np.asarray(devices), (AXIS,))
    spec, whole = PartitionSpec(AXIS), PartitionSpec()
    if spin:
        from wfjax import native

        def block(g, a):
            return jax.tree_util.tree_map(lambda x: native.gather(x, AXIS, len(devices)), fn(g, a))

        out_spec = whole  # gathered already: the constraint below is then a no-op
    else:
        block, out_spec = fn, spec  # XLA's all-gather, at the constraint below
    # check_vma off: the rollout's scan starts from replicated constants (the start pose)
    split = jax.shard_map(block, mesh=mesh, in_specs=(spec, whole), out_specs=out_spec, check_vma=False)
    replicated = NamedSharding(mesh, whole)
    # Whole on every device going in (each takes its block locally) and coming out.
    out = split(jax.lax.with_sharding_constraint(gains, replicated), args)
    return jax.tree_util.tree_map(lambda a: jax.lax.with_sharding_constraint(a, replicated), out)


def enable_compilation_cache(directory) -> None:
    """Opt in to JAX's persistent compilation cache in ``directory``.

    Later processes that compile the same programs (same config shapes, same JAX) load
    them from disk instead of compiling: ``TuneResult.timing.compile_s`` shows the saving.
    The command line does this when ``WFJAX_COMPILATION_CACHE`` names a folder.
    """
    os.makedirs(directory, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
