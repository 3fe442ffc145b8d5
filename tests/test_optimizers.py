"""Conformance: every registered optimiser passes the same checks (optax's alias_test habit).

Shapes and bounds of what it asks, one colony per seed vmapped in one program equal to that
seed run alone, no recompile when only its numbers change, a NaN fitness never the best,
and progress on a parabola.
"""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax import optimizers
from wfjax.plan import plan

NAMES = optimizers.registered()
TARGET = jnp.array([0.2, 0.4, 0.6])


def parabola(g):
    return jnp.sum((g - TARGET) ** 2, axis=1)


def config(name, **kwargs):
    # the unconstrained problem: these checks are of the optimiser interface (test_requirements
    # has the requirements'), and adam's gradient through the margins compiles for minutes
    kwargs.setdefault("requirements", wfjax.RequirementsConfig.none())
    return wfjax.TuneConfig(optimizer=name, population=8, generations=6, chunk=3, **kwargs)


def changed_numbers(cfg, name):
    """cfg with every float field of the optimiser's section halved (where still valid)."""
    section = getattr(cfg, name)
    changes = {}
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if isinstance(value, float) and value > 0:
            try:
                dataclasses.replace(section, **{f.name: value * 0.5})
            except ValueError:
                continue
            changes[f.name] = value * 0.5
    assert changes, f"{name} has no number to change"
    return dataclasses.replace(cfg, **{name: dataclasses.replace(section, **changes)})


def test_every_optimiser_has_its_section_in_tune_config():
    assert set(NAMES) >= {"aca", "ga", "acor", "adam"}
    for name in NAMES:
        entry = optimizers.base.entry(name)
        assert isinstance(getattr(wfjax.TuneConfig(), name), entry.section)


@pytest.mark.parametrize("name", NAMES)
def test_ask_shapes_and_bounds(name):
    cfg = config(name)
    opt, params = optimizers.make(cfg), optimizers.params(cfg)
    state = jax.jit(opt.init)(jax.random.key(0), params)
    gains, _ = jax.jit(opt.ask)(jax.random.key(1), state, params)
    n = 1 if opt.uses_gradient else cfg.population
    chex.assert_shape(gains, (n, 3))
    chex.assert_type(gains, jnp.float32)
    assert np.all(np.asarray(gains) >= cfg.encoding.lower - 1e-7)
    assert np.all(np.asarray(gains) <= cfg.encoding.upper + 1e-6)


# evosax's strategies reduce over the population in ways plain XLA (YNNPACK on) rounds by batch
@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.xla) if n == "evosax" else n for n in NAMES]
)
def test_seeds_vmapped_together_equal_each_seed_alone(name):
    cfg = config(name)
    together = wfjax.minimize_seeds(parabola, cfg, [0, 1, 2])
    for seed, result in zip([0, 1, 2], together, strict=True):
        alone = wfjax.minimize(parabola, dataclasses.replace(cfg, seed=seed))
        assert alone.gains == result.gains
        chex.assert_trees_all_equal(alone.history, result.history)
    if name != "adam":  # adam ignores the seed: it starts at adam.start
        assert together[0].gains != together[1].gains


@pytest.mark.parametrize("name", NAMES)
def test_new_numbers_do_not_recompile_and_share_a_program(name):
    cfg = config(name)
    other = changed_numbers(cfg, name)
    assert plan(other).key == plan(cfg).key  # structure only
    wfjax.minimize(parabola, cfg)
    again = wfjax.minimize(parabola, other)
    assert again.timing.compile_s == 0.0
    assert again.gains != wfjax.minimize(parabola, cfg).gains or name == "adam"  # the numbers count
    # colonies with different numbers in one program on the simulator: each as if run alone
    short = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, steps=100))
    alone = wfjax.tune(changed_numbers(short, name))
    # 30 colonies in one program (29 seeds of the defaults, then the changed numbers): the last
    # is still the run alone, bit for bit (evosax only to rounding: see tests/test_evosax.py);
    # 2 and 3 colonies: test_seeds_vmapped_together_equal_each_seed_alone
    many = wfjax.tune_many(
        [dataclasses.replace(short, seed=s) for s in range(1, 30)] + [changed_numbers(short, name)]
    )
    if name != "evosax":
        assert many[-1].gains == alone.gains and many[-1].fitness == alone.fitness
        chex.assert_trees_all_equal(many[-1].history, alone.history)


@pytest.mark.parametrize("name", NAMES)
def test_a_second_run_with_other_numbers_traces_nothing_new(name):
    # minimize traces fn once to check its output (eval_shape) and once more when it compiles:
    # two runs that share the program trace it three times; a recompile would make it four.
    chex.clear_trace_counter()

    @chex.assert_max_traces(n=3)
    def counted(g):
        return jnp.sum((g - TARGET) ** 2, axis=1)

    cfg = config(name)
    wfjax.minimize(counted, cfg)
    wfjax.minimize(counted, changed_numbers(cfg, name))


@pytest.mark.parametrize("name", NAMES)
def test_nan_fitness_never_becomes_the_best(name):
    # Lower is better towards Kp = 1, but every candidate with Kp > 0.5 scores NaN.
    def trap(g):
        return jnp.where(g[:, 0] > 0.5, jnp.nan, 1.0 - g[:, 0])

    result = wfjax.minimize(trap, config(name))
    assert np.isfinite(result.fitness)
    assert result.gains[0] <= 0.5
    assert not np.any(np.isnan(result.history.best_fitness))  # +inf until a finite one is seen


@pytest.mark.parametrize("name", NAMES)
def test_progress_on_a_parabola(name):
    cfg = dataclasses.replace(config(name), generations=40)  # the program of the short runs above
    result = wfjax.minimize(parabola, cfg)
    assert result.fitness < 0.25 * result.history.best_fitness[0] or result.fitness < 1e-4
    # (near the minimum the value is a few float32 roundings of the gains: an absolute floor)
    at_gains = float(parabola(jnp.asarray([result.gains]))[0])
    assert result.fitness == pytest.approx(at_gains, rel=1e-6, abs=1e-9)


def test_tune_many_refuses_colonies_of_different_structure():
    cfg = config("aca")
    with pytest.raises(ValueError, match=r"configs\[1\].population differs"):
        wfjax.tune_many([cfg, dataclasses.replace(cfg, population=10)])
    ga = config("ga")
    with pytest.raises(ValueError, match=r"configs\[1\].ga differs from configs\[0\].ga in structure"):
        wfjax.tune_many([ga, dataclasses.replace(ga, ga=wfjax.GAConfig(elitism=1))])


def test_chain_checks_its_stages():
    assert optimizers.stages("aca+adam") == ("aca", "adam")
    with pytest.raises(ValueError, match="'aca' cannot follow another optimiser"):
        wfjax.TuneConfig(optimizer="ga+aca")
    with pytest.raises(ValueError, match=r"optimizer='aca\+pso' is invalid"):
        wfjax.TuneConfig(optimizer="aca+pso")
    with pytest.raises(ValueError, match=r"optimizer='aca\+adam' is a chain: make each stage"):
        optimizers.make(wfjax.TuneConfig(optimizer="aca+adam"))


def test_evosax_missing_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)  # import fails as if absent
    wfjax.TuneConfig()  # its section alone needs no evosax
    with pytest.raises(
        ValueError, match=r"optimizer='evosax' needs the optional evosax package: pip install"
    ):
        wfjax.TuneConfig(optimizer="evosax")
