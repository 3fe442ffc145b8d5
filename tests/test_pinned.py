"""Results pinned before refactors: the paper's default run must stay bit-identical.

The numbers were produced by main at commit 085c72c (before the objective-layer refactor) on
one CPU device with JAX 0.10.2; a change that moves them changes what users get for the same
config and seed and must say so.
"""

import dataclasses

import wfjax

# Forward-Euler model: the pinned numbers belong to the model the first round shipped.
PINNED = {
    "aca": ((0.920769989490509, 0.08600999414920807, 0.6758900284767151), 2.1745498180389404),
}
SHORT_PINNED = {  # 30 generations, chunk 10
    "ga": ((0.9995400309562683, 0.05662999674677849, 0.6469500064849854), 1.8975619077682495),
    "acor": ((0.9981477856636047, 0.11414743214845657, 0.6480004787445068), 1.9871625900268555),
}


def test_paper_default_run_is_pinned():
    result = wfjax.tune(wfjax.TuneConfig())
    gains, fitness = PINNED["aca"]
    assert result.gains == gains
    assert result.fitness == fitness


def test_short_runs_of_other_optimisers_are_pinned():
    for name, (gains, fitness) in SHORT_PINNED.items():
        cfg = dataclasses.replace(wfjax.TuneConfig(), optimizer=name, generations=30, chunk=10)
        result = wfjax.tune(cfg)
        assert result.gains == gains, name
        assert result.fitness == fitness, name
