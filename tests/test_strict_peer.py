"""The strict-IEEE peer of the benchmark (benchmarks/strict_peer.py) computes wfjax's model.

Its plain-Python form (the numba kernel's own code, run without numba) on a short run, where a
last-bit difference has no time to grow, against ``wfjax.evaluate`` in float64: a check of the
transcription that the benchmark's timings rely on.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import wfjax

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
import strict_peer  # noqa: E402


def short(precision="float64", steps=60):
    """The default course from a start 12 cm off the setpoint, turned 0.3 rad away from the
    wall: the controller works from the first step (on the default start it has nothing to do
    before the first corner)."""
    cfg = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none())
    simulation = dataclasses.replace(cfg.simulation, precision=precision, steps=steps)
    course = dataclasses.replace(cfg.course, start=(50.0, 32.0, 0.3))
    return dataclasses.replace(cfg, simulation=simulation, course=course)


def test_the_peer_computes_wfjaxs_fitness_on_a_short_run():
    cfg = short()
    gains = np.random.default_rng(3).uniform([0.0, 0.0, 0.0], [3.0, 1.0, 1.0], (12, 3))
    gains[4] = (np.nan, 0.2, 0.2)  # invalid: the worst fitness
    gains[5] = (0.0, 0.0, 0.0)  # no control: drives on into the wall
    want = wfjax.evaluate(gains, cfg)
    got = strict_peer.strict_fitness(gains, strict_peer.strict_params(cfg), compiled=False)
    assert got[4] == want[4] == want.max()
    assert np.all(want[np.arange(12) != 4] > 1.0)  # every run has work to do
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_the_peer_refuses_what_it_does_not_model():
    euler = dataclasses.replace(short().simulation, integrator="euler")
    with pytest.raises(ValueError, match="default model"):
        strict_peer.strict_params(dataclasses.replace(short(), simulation=euler))
    assert "unconstrained" in strict_peer.supported(wfjax.TuneConfig())  # the margins are a penalty
    assert strict_peer.supported(short()) is None
