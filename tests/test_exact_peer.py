"""The benchmark's exact peer (benchmarks/exact_peer.py) gives the bits of ``wfjax.evaluate``,
and the profile's operation count (benchmarks/profile.py) reads a compiled loop.

Its plain-Python form (the numba kernel's own code, run without numba, with an exact fused
multiply-add) on a short run from a start where the controller works from the first step, in
float32 and float64; with numba (the ``bench`` extra) also the compiled kernel on the whole
default run. The timings of the benchmark rest on this: the peer computes the same numbers.
"""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

import wfjax
from wfjax.report.reproduce import euler_model

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
import exact_peer  # noqa: E402


def short(precision="float64", steps=60, start=(50.0, 32.0, 0.3), euler=False):
    """The default course from a start 12 cm off the setpoint, turned 0.3 rad away from the
    wall (on the default start the controller has nothing to do before the first corner);
    ``euler``: the Euler model (report.reproduce.euler_model)."""
    cfg = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none())
    if euler:
        cfg = euler_model(cfg)
    simulation = dataclasses.replace(cfg.simulation, precision=precision, steps=steps)
    course = dataclasses.replace(cfg.course, start=start)
    return dataclasses.replace(cfg, simulation=simulation, course=course)


def gain_sets(n=12):
    gains = np.random.default_rng(3).uniform([0.0, 0.0, 0.0], [3.0, 1.0, 1.0], (n, 3))
    gains[4] = (np.nan, 0.2, 0.2)  # invalid: the worst fitness
    gains[5] = (0.0, 0.0, 0.0)  # no control: drives on into the wall
    return gains


@pytest.mark.parametrize("precision, n", [("float64", 12), ("float32", 8)])  # float32's FMA is slower
def test_the_peers_code_gives_the_bits_of_evaluate(precision, n):
    cfg = short(precision)
    gains = gain_sets()[:n]
    want = wfjax.evaluate(gains, cfg)
    assert np.all(want[np.arange(n) != 4] > 1.0) and want[4] == want.max()  # every run works
    got = exact_peer.exact_fitness(gains, exact_peer.exact_params(cfg), compiled=False)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("precision, n", [("float64", 12), ("float32", 8)])
def test_the_peers_code_gives_the_bits_of_evaluate_on_the_euler_model(precision, n):
    # forward Euler, ideal wheels: the heading's cosine and sine every step, which XLA takes
    # from the C library (the code run by Python calls the same functions through ctypes)
    cfg = short(precision, euler=True)
    gains = gain_sets()[:n]
    want = wfjax.evaluate(gains, cfg)
    assert np.all(want[np.arange(n) != 4] > 1.0) and want[4] == want.max()
    assert not np.array_equal(want, wfjax.evaluate(gains, short(precision)))  # another model
    got = exact_peer.exact_fitness(gains, exact_peer.exact_params(cfg), compiled=False)
    np.testing.assert_array_equal(got, want)


def test_the_peers_code_gives_the_bits_of_evaluate_in_a_slanted_room():
    # No wall parallel to another: every ray-wall pair has its own division.
    cfg = short(steps=40)
    polygon = ((0.0, 0.0), (230.0, 10.0), (260.0, 140.0), (120.0, 210.0), (-20.0, 120.0))
    course = dataclasses.replace(cfg.course, preset="custom", polygon=polygon, start=(60.0, 30.0, 0.05))
    cfg = dataclasses.replace(cfg, course=course)
    params = exact_peer.exact_params(cfg)
    gains = gain_sets(8)
    got = exact_peer.exact_fitness(gains, params, compiled=False)
    np.testing.assert_array_equal(got, wfjax.evaluate(gains, cfg))


def test_walls_share_a_division_only_where_it_is_exact():
    ratio = exact_peer._power_of_two_ratio
    f = np.float32
    assert ratio(f([200.0, 0.0]), f([-100.0, 0.0])) == -2.0
    assert ratio(f([25.0, 50.0]), f([100.0, 200.0])) == 0.25
    assert ratio(f([150.0, 0.0]), f([100.0, 0.0])) is None  # 1.5: not a power of two
    assert ratio(f([100.0, 50.0]), f([50.0, 50.0])) is None  # not parallel
    assert ratio(f([0.0, 50.0]), f([50.0, 0.0])) is None
    # the L room: its 6 walls in two directions, so each ray divides twice
    writer = exact_peer._Writer(np.float32, {})
    exact_peer._observe(writer, "x", "y", "ch", "sh", exact_peer.exact_params(short("float32")))
    rays = len(wfjax.TuneConfig().sensor.angles)
    assert sum(" / " in line for line in writer.lines) == 2 * rays


def test_a_changed_constant_is_seen():
    # The check can fail: the filter's time constant 0.1% off changes the fitness.
    cfg = short()
    params = exact_peer.exact_params(cfg)
    params["scalars"][exact_peer.FILTER] *= 1.001
    got = exact_peer.exact_fitness(gain_sets(), params, compiled=False)
    assert np.sum(got != wfjax.evaluate(gain_sets(), cfg)) >= 6  # of 12: those the filter touches


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba is in the bench extra")
def test_the_compiled_peer_gives_the_bits_of_evaluate_on_the_default_and_euler_runs():
    rng = np.random.default_rng(0)
    in_box = rng.uniform([0.0, 0.0, 0.0], [3.0, 1.0, 1.0], (40, 3))
    gains = np.concatenate([in_box, rng.uniform(0.0, 10.0, (10, 3))])  # chaotic ones too
    default = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none())
    # each model and each precision once (numba takes 15-25 s a kernel): the code run by
    # Python above checks all four pairs; this one numba's compilation of it
    for model, precision in ((default, "float32"), (euler_model(default), "float64")):
        simulation = dataclasses.replace(model.simulation, precision=precision)
        cfg = dataclasses.replace(model, simulation=simulation)
        got = exact_peer.exact_fitness(gains, exact_peer.exact_params(cfg))
        np.testing.assert_array_equal(got, wfjax.evaluate(gains, cfg))


def test_the_peer_refuses_what_it_does_not_model():
    euler = dataclasses.replace(short().simulation, integrator="euler")  # with the lagging wheels
    with pytest.raises(ValueError, match="default model .* and the Euler model"):
        exact_peer.exact_params(dataclasses.replace(short(), simulation=euler))
    assert exact_peer.supported(short(euler=True)) is None
    assert "unconstrained" in exact_peer.supported(wfjax.TuneConfig())  # the margins are a penalty
    assert exact_peer.supported(short()) is None


def test_the_profiles_operation_count_reads_a_compiled_loop():
    # benchmarks/profile.py counts what one trip of the rollout's loop computes per element:
    # here a multiply, an add and a minimum (XLA turns the division by 2 into a multiply), and
    # not the loop counter's add
    import jax
    import jax.numpy as jnp

    path = Path(__file__).parent.parent / "benchmarks" / "profile.py"  # not the standard library's
    spec = importlib.util.spec_from_file_location("wfjax_profile", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    step_operations = module.step_operations

    step = jax.jit(lambda x: jax.lax.fori_loop(0, 7, lambda i, x: jnp.minimum(x * 3.0 + 1.0, x / 2.0), x))
    ops = step_operations(step.lower(jnp.ones(64)).compile().as_text(), 7)
    assert ops["by_kind"] == {"multiply": 2, "add": 1, "minimum": 1} and ops["total"] == 4
