"""``plan(cfg)``: a configuration's run resolved once, for the API, the driver, results and studies.

A ``TuneConfig`` names its optimiser as a chain ("aca", "aca+adam"); what a run needs from that
(each stage's optimiser and generations, whether any stage needs the fitness gradient, the
simulator's static choices, how long its history is, and which colonies can share a compiled
program) is read here and nowhere else, as optax resolves a ``chain`` once.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

from wfjax import optimizers
from wfjax.optimizers.base import Optimizer


class Stage(NamedTuple):
    """One optimiser of a chain.

    Attributes:
        name: the optimiser's registered name (its config section).
        generations: how many generations the stage runs (the first: ``cfg.generations``;
            a later one: its section's steps).
        optimizer: its pure functions (``wfjax.optimizers.base.Optimizer``).
    """

    name: str
    generations: int
    optimizer: Optimizer

    def config(self, cfg):
        """``cfg`` as this stage sees it: ``optimizer`` the stage, ``generations`` its own."""
        return dataclasses.replace(cfg, optimizer=self.name, generations=self.generations)

    @property
    def key(self) -> tuple:
        """The stage's part of ``Plan.key``: its name, generations and the structure its
        factory recorded (``optimizers.base.factory``); an optimiser built otherwise is its own."""
        return (self.name, self.generations, self.optimizer.structure or id(self.optimizer))


class Plan(NamedTuple):
    """What a configuration's run is, resolved once.

    Attributes:
        stages: the chain's ``Stage`` in order.
        uses_gradient: whether any stage's ``tell`` takes the fitness gradient.
        unrolled_cast: the rollouts' ray cast unrolled (``RolloutStatic.unrolled_cast``): the
            optimisers' calls take it, except with gradients (at an exact tie of two walls
            the two forms share the minimum's derivative out differently).
        history_length: generations the run records (all stages).
        key: hashable; equal for configurations whose colonies run in one compiled program
            (equal but for ``seed`` and their optimisers' numbers).
    """

    stages: tuple[Stage, ...]
    uses_gradient: bool
    unrolled_cast: bool
    history_length: int
    key: tuple


def stage_generations(cfg) -> tuple[tuple[str, int], ...]:
    """(name, generations) of each stage of ``cfg.optimizer``, without building the optimisers
    (a result file's history length, checked when it is read)."""
    names = optimizers.stages(cfg.optimizer)
    return tuple(
        (name, cfg.generations if index == 0 else optimizers.base.entry(name).stage_steps(cfg))
        for index, name in enumerate(names)
    )


def plan(cfg) -> Plan:
    """Resolve ``cfg`` (a ``TuneConfig``) into its ``Plan``."""
    stages = tuple(
        Stage(name, steps, optimizers.make(dataclasses.replace(cfg, optimizer=name, generations=steps)))
        for name, steps in stage_generations(cfg)
    )
    names = tuple(s.name for s in stages)
    uses_gradient = any(s.optimizer.uses_gradient for s in stages)
    rest = tuple(
        (f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name not in ("seed", *names)
    )
    return Plan(
        stages=stages,
        uses_gradient=uses_gradient,
        unrolled_cast=not uses_gradient,
        history_length=sum(s.generations for s in stages),
        key=rest + tuple(s.key for s in stages),
    )
