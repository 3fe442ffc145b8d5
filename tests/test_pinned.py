"""Results pinned before refactors: the paper's default run must stay bit-identical.

The numbers were produced by main at commit 085c72c (before the objective-layer refactor) on
one CPU device with JAX 0.10.2, with the Euler model (forward Euler, ideal wheels); a
change that moves them changes what users get for the same config and seed and must say so.
"""

import dataclasses

import pytest

import wfjax

# The Euler model and objective (report.reproduce.euler_model): forward Euler, ideal wheels, the plain MSE.
EULER = wfjax.TuneConfig(
    robot=wfjax.RobotConfig(motor_tau=0.0),
    simulation=wfjax.SimulationConfig(integrator="euler", effort_weight=0.0),
    requirements=wfjax.RequirementsConfig.none(),  # the paper's unconstrained problem
)
PINNED = {
    "aca": ((0.920769989490509, 0.08600999414920807, 0.6758900284767151), 2.1745498180389404),
}
SHORT_PINNED = {  # 30 generations, chunk 10
    "ga": ((0.9995400309562683, 0.05662999674677849, 0.6469500064849854), 1.8975619077682495),
    # Re-pinned twice: after the watertight-ray fix (a ray through a shared vertex used to miss
    # both walls), and after XLA's YNNPACK fusion was turned off at import (it rounded ACOR's
    # archive reductions differently); each moved this chaotic 30-generation ACOR run, not the
    # ACA or GA runs.
    "acor": ((0.9987999200820923, 0.08647315204143524, 0.6484085321426392), 1.9800658226013184),
}


def test_paper_default_run_is_pinned():
    result = wfjax.tune(EULER)
    gains, fitness = PINNED["aca"]
    assert result.gains == gains
    assert result.fitness == fitness


# ACOR's pin is of its archive reductions as XLA rounds them with YNNPACK off (wfjax.xla)
@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.xla) if n == "acor" else n for n in SHORT_PINNED]
)
def test_short_runs_of_other_optimisers_are_pinned(name):
    gains, fitness = SHORT_PINNED[name]
    cfg = dataclasses.replace(EULER, optimizer=name, generations=30, chunk=10)
    if name == "acor":  # pinned with q = 1e-4 (the default is now another)
        cfg = dataclasses.replace(cfg, acor=wfjax.ACORConfig(q=1e-4, xi=0.85))
    result = wfjax.tune(cfg)
    assert result.gains == gains
    assert result.fitness == fitness
