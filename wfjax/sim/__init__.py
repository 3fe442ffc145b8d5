"""The simulator's traceable core: pure functions of arrays, composable under jit, vmap, grad.

``sim_params(cfg)`` turns a configuration into ``SimParams`` (a pytree of arrays, vmappable
over scenarios) and ``RolloutStatic`` (Python sizes, static under jit); ``rollout(gains,
params, static, key)`` runs one robot as a single ``lax.scan`` and returns its ``Summary``
(or also its per-step ``Trace``). Modules: ``course`` (walls, presets), ``sensor`` (ray
casting), ``robot`` (differential drive), ``controller`` (PID), ``rollout`` (the loop),
``layout`` (how ``rollouts`` arranges a batch for XLA's CPU: lanes, blocks, the unrolled
cast, chosen as a ``Layout``; no result depends on it), ``params`` (SimParams from a
configuration), ``config`` (their configuration sections),
``occupancy`` (courses from ROS occupancy maps; NumPy and scikit-image, host side only).

Example::

    params, static = wfjax.sim.sim_params(wfjax.TuneConfig())
    fitness = jax.jit(jax.vmap(lambda g: wfjax.sim.rollout(g, params, static).fitness))(gains)
"""

from wfjax.sim.layout import LANES, rollouts
from wfjax.sim.params import Layout, RolloutStatic, SimParams, plant_substeps, sim_params, wall_arrays
from wfjax.sim.rollout import Summary, Trace, rollout, worst_fitness

__all__ = [
    "LANES",
    "Layout",
    "RolloutStatic",
    "SimParams",
    "Summary",
    "Trace",
    "plant_substeps",
    "rollout",
    "rollouts",
    "sim_params",
    "wall_arrays",
    "worst_fitness",
]
