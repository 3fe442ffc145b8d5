"""The CPU layout of a batch of rollouts: how ``rollouts`` arranges N robots for XLA's CPU.

The physics is ``wfjax.sim.rollout`` (one robot: ``rollout``, its step and its summary); this
module decides how a batch of them is computed, which changes no result: padding to whole
vectors of ``LANES`` candidates, blocks of at most ``SEQUENTIAL_BYTES`` per carried value run
one after another, and the ray cast unrolled pair by pair over the batch, and every wall's
distance and arc position, each in an always-taken conditional (whose result XLA keeps in
memory). A GPU gets the batch whole. Every choice is
tested bit for bit against the plain ``vmap(rollout)`` (tests/test_rollout.py).

The choice is a ``Layout`` (``wfjax.sim.params``), made once by ``choose`` when an objective is
built (``wfjax.objective``) from the backend, the plan's ``unrolled_cast`` and, for one course,
its walls; the physics sees it only through ``Layout.kept`` and the cast's constant walls
(``Layout.walls``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from wfjax.sim.params import Layout, RolloutStatic, SimParams
from wfjax.sim.rollout import Observation, Summary, _heading_cs, _parts

# XLA's CPU runtime runs the kernels of a loop body one after another only when every buffer
# they touch holds at most this many bytes (or there are at most 8 kernels); otherwise it hands
# each ready kernel to a thread pool, which cost 3-4 us per step of the rollout's 15 kernels
# (JAX 0.10.2; the threshold is fixed in XLA, not a flag). ``rollouts`` scores a larger batch
# in blocks whose carried values fit it. Since wfjax has each rollout loop compiled as one
# function (``wfjax.xla.SMALL_LOOP_BYTES``) the rule applies only where that hoisting does
# not happen; the blocks still bound each loop, and their unrolled ray cast is what makes large
# batches faster (1.4x at 1000 candidates against the reduction form).
SEQUENTIAL_BYTES = 512
# Blocks unroll the ray cast pair by pair (``sensor.nearest_hit_unrolled``) up to this many
# ray-wall pairs: its code, and its compile time, grow with the pairs.
UNROLLED_PAIRS = 64
# Candidates per vector of the step's loops: every batch is padded to a whole number of them,
# and the trajectory program runs its one robot as this many copies (``objective.trace``), so
# that every candidate is computed by the same vector code: in the compiled loop of
# ``wfjax.xla.SMALL_LOOP_BYTES`` a scalar remainder (or one robot alone) rounds otherwise,
# and a corner turns that last bit into another path.
LANES = 8


def choose(unrolled_cast: bool = False, walls: tuple | None = None) -> Layout:
    """The layout for the backend JAX runs on (read here, in Python, once per objective): the
    CPU one there, else the plain one. ``unrolled_cast``: ``Layout.unrolled_cast`` (on a CPU).
    ``walls``: ``sensor.constant_walls`` of the one course every rollout of the objective
    runs, the cast's constants on a CPU (``Layout.walls``)."""
    cpu = jax.default_backend() == "cpu"  # a GPU would read each conditional's predicate back
    return Layout(cpu=cpu, unrolled_cast=cpu and unrolled_cast, walls=walls if cpu else None)


def block_size(n: int, dtype) -> int:
    """Candidates per block of a batch of ``n`` (``rollouts``), a multiple of ``LANES``: ``n``
    rounded up to one while one carried value of them fits ``SEQUENTIAL_BYTES`` (128 in
    float32, 64 in float64), else the fewest blocks that fit, of equal size."""
    most = SEQUENTIAL_BYTES // jnp.dtype(dtype).itemsize
    blocks = -(-n // most)
    per_block = -(-n // blocks)
    return -(-per_block // LANES) * LANES


def rollouts(gains, p: SimParams, static: RolloutStatic, key=None, layout: Layout | None = None) -> Summary:
    """``vmap(rollout)`` of (N, 3) gains: the Summary of each, (N,) arrays.

    The same arithmetic, with the scan outside and the vmap inside it: the step is traced
    once as a batched function, where a vmapped scan re-batches its body until it finds
    which carried values depend on the candidate (three passes here), a third of the
    tracing time of the programs that call it. All candidates see the same noise (``key``).

    On a CPU the batch is padded (with copies of its last candidate) to whole vectors of
    ``LANES`` candidates, so that every candidate is computed by the same vector code (XLA's
    scalar code for a remainder rounds otherwise), and one larger than ``block_size`` runs as
    equal blocks, one after another (``lax.map``; see ``SEQUENTIAL_BYTES``); the blocks of a
    small course compute the ray cast once per step over the
    candidates (``sensor.nearest_hit_unrolled`` in a ``lax.cond``, whose result XLA keeps in
    memory instead of recomputing it in each consumer); so does a batch of one block with
    ``layout.unrolled_cast`` (the optimisers' calls). XLA compiles each rollout loop as one
    function (``wfjax.xla.SMALL_LOOP_BYTES``). Results are the same bit for bit whatever
    the batch and the layout (tests/test_rollout.py); gradients too, but where two walls give
    a ray exactly the same range, which the two forms of the minimum share out differently.
    ``layout``: default ``choose()``.
    """
    n = gains.shape[0]
    layout = choose() if layout is None else layout
    # The blocks serve XLA's CPU runtime; a GPU wants the whole batch at once.
    if not layout.cpu:
        return _rollouts(gains, p, static, key, layout, unrolled=False)
    block = block_size(n, p.dt.dtype)
    blocks = -(-n // block)
    padded = jnp.concatenate([gains, jnp.broadcast_to(gains[-1:], (blocks * block - n, 3))])
    unrolled = not static.noisy and p.ray_angles.shape[0] * p.wall_start.shape[0] <= UNROLLED_PAIRS
    if blocks == 1:
        out = _rollouts(padded, p, static, key, layout, unrolled=unrolled and layout.unrolled_cast)
    else:
        run = lambda g: _rollouts(g, p, static, key, layout, unrolled)  # noqa: E731
        out = jax.lax.map(run, padded.reshape(blocks, block, 3))
    return jax.tree_util.tree_map(lambda a: a.reshape(blocks * block)[:n], out)


def _rollouts(gains, p: SimParams, static: RolloutStatic, key, layout: Layout, unrolled: bool) -> Summary:
    parts = _parts(p, static, key, False, layout)
    gains, valid, carry0 = jax.vmap(parts.init)(gains)
    # The gains as three (N,) columns and the step count in the carry: an (N, 3) array or
    # the scanned (steps,) indices would be buffers past SEQUENTIAL_BYTES in every step.
    columns = (gains[:, 0], gains[:, 1], gains[:, 2])
    # the observation's wall terms are (num_walls, N): their candidates on axis 1
    batched_step = jax.vmap(parts.step, in_axes=(0, 0, None, Observation(0, 0, 0, 1)))

    def body(state, _):
        carry, t = state
        if unrolled:
            # The shortest range pair by pair over the whole batch, kept in memory instead of
            # recomputed in each consumer; outside the vmap, so that JAX traces it once and
            # need not batch it. Without small turns the heading's cosine and sine are kept
            # too, and the step takes them from the observation: left to XLA, each fused
            # loop that reads them would call the library for them again.
            if static.small_turns:
                heading = _heading_cs(carry, static)
            else:
                heading = layout.kept(t, lambda theta: (jnp.cos(theta), jnp.sin(theta)))(carry.theta)
            shortest = layout.kept(t, parts.nearest_range)(carry.x, carry.y, *heading)
            # The distance and arc position of every wall, kept too: the step's geometry reads
            # them in four fused loops (nearest wall, followed wall, its direction, progress),
            # each of which would otherwise compute them again.
            walls = None if parts.wall_terms is None else layout.kept(t, parts.wall_terms)(carry.x, carry.y)
            observation = Observation(None, shortest, heading, walls)
        else:
            observation = jax.vmap(parts.observe, in_axes=(0, None))(carry, t)
        carry, _ = batched_step(columns, carry, t, observation)
        return (carry, t + 1), None

    (final, _), _ = jax.lax.scan(body, (carry0, jnp.zeros((), jnp.int32)), None, length=static.steps)
    return jax.vmap(parts.finish)(valid, final)
