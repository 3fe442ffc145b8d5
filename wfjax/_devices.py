"""Spreading candidates over every local device with ``jax.sharding``.

On a CPU, XLA runs a fused loop on one core; exposing the cores as host devices
(``use_cpu_cores``, before JAX starts) and sharding the candidate axis over them uses
them all. On a GPU the same code shards over the GPUs. With one device nothing changes.
Each candidate is computed on its own, so results do not depend on the device count.
"""

from __future__ import annotations

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "candidates"


def use_cpu_cores(count: int | None = None, warn: bool = True) -> int:
    """Expose ``count`` CPU cores (default: all) as JAX host devices.

    Must run before JAX executes anything; afterwards it changes nothing (and warns,
    unless ``warn=False``).
    Ignored when JAX's default backend is not the CPU.

    Returns:
        The number of local devices JAX will use.
    """
    count = count or os.cpu_count() or 1
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError:
        if warn:
            warnings.warn(
                "wfjax.use_cpu_cores: JAX has already started; keeping its devices",
                stacklevel=2,
            )
    return jax.local_device_count()


def device_count() -> int:
    return jax.local_device_count()


def padded_size(n: int) -> int:
    """Smallest multiple of (2 x devices) >= n: every device gets the same number of
    candidates, and never a batch of one (XLA compiles that as scalar code, whose last-bit
    rounding differs from the vectorised code used for larger batches)."""
    quantum = 2 * device_count()
    return -(-n // quantum) * quantum


def pad_candidates(x: jax.Array, n_padded: int) -> jax.Array:
    """Pad the leading axis to ``n_padded`` by repeating the last candidate."""
    n = x.shape[0]
    if n == n_padded:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (n_padded - n, *x.shape[1:]))])


def shard_candidates(x: jax.Array) -> jax.Array:
    """Constrain the leading (candidate) axis to be split over all local devices."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return x
    mesh = Mesh(np.asarray(devices), (AXIS,))
    spec = PartitionSpec(AXIS, *([None] * (x.ndim - 1)))
    return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))
