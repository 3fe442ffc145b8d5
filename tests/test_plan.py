"""wfjax.plan: a configuration's run resolved once; its program key compares structure, not objects."""

import dataclasses

import pytest

import wfjax
from wfjax.optimizers import aca
from wfjax.plan import plan, stage_generations

DEFAULT = wfjax.TuneConfig()


def test_a_single_optimiser_is_one_stage_of_the_configured_generations():
    p = plan(DEFAULT)
    assert [(s.name, s.generations) for s in p.stages] == [("aca", DEFAULT.generations)]
    assert not p.uses_gradient and p.unrolled_cast
    assert p.history_length == DEFAULT.generations
    assert p.stages[0].config(DEFAULT).optimizer == "aca"


def test_a_chain_adds_its_later_stages_steps_and_its_gradient():
    cfg = dataclasses.replace(DEFAULT, optimizer="aca+adam", generations=40)
    p = plan(cfg)
    assert [(s.name, s.generations) for s in p.stages] == [("aca", 40), ("adam", cfg.adam.steps)]
    assert p.uses_gradient and not p.unrolled_cast  # the cast's two forms differ in derivative at ties
    assert p.history_length == 40 + cfg.adam.steps == sum(n for _, n in stage_generations(cfg))
    later = p.stages[1].config(cfg)
    assert (later.optimizer, later.generations) == ("adam", cfg.adam.steps)


def test_the_key_ignores_seed_and_numbers_and_sees_structure():
    numbers = dataclasses.replace(DEFAULT, seed=7, aca=dataclasses.replace(DEFAULT.aca, beta=2.5, q=3.0))
    assert plan(numbers).key == plan(DEFAULT).key
    for other in (
        dataclasses.replace(DEFAULT, population=20),
        dataclasses.replace(DEFAULT, optimizer="mmas"),
        dataclasses.replace(DEFAULT, generations=299),
        dataclasses.replace(DEFAULT, simulation=dataclasses.replace(DEFAULT.simulation, steps=400)),
    ):
        assert plan(other).key != plan(DEFAULT).key
    hash(plan(DEFAULT).key)


def test_the_key_survives_the_factory_cache_being_emptied():
    # "same program" used to be the identity of cached factory objects: after an eviction the
    # same structure compared unequal and a study split its groups
    before = plan(DEFAULT).key
    aca.make_aca.cache_clear()
    assert plan(DEFAULT).key == before
    assert plan(DEFAULT).stages[0].optimizer.structure[-2] == (
        tuple(map(tuple, DEFAULT.encoding.place_values.tolist())),
        DEFAULT.population,
    )


def test_tune_many_refuses_colonies_of_another_structure():
    ga = dataclasses.replace(DEFAULT, optimizer="ga", generations=2)
    numbers = dataclasses.replace(ga, seed=1, ga=dataclasses.replace(ga.ga, mutation_rate=0.2))
    sized = dataclasses.replace(ga, seed=1, ga=dataclasses.replace(ga.ga, tournament_size=4))
    assert plan(numbers).key == plan(ga).key != plan(sized).key
    with pytest.raises(ValueError, match=r"configs\[1\]\.ga differs from configs\[0\]\.ga in structure"):
        wfjax.tune_many([ga, sized])
