"""Results do not depend on the device count; many colonies in one call equal single runs."""

import dataclasses
import queue
import threading
from pathlib import Path

import chex
import numpy as np
import pytest
from children import run_json

import wfjax
from wfjax import devices, xla

HELPER = Path(__file__).with_name("device_run.py")
THREADS = Path(__file__).with_name("threads_run.py")


def run_with_devices(*counts: int) -> list[dict]:
    """The helper's results with each device count, the processes run side by side."""
    return run_json(*[([str(HELPER), str(c)], {}) for c in counts])


@pytest.mark.slow
def test_identical_results_on_one_and_two_devices():
    one, two = run_with_devices(1, 2)
    assert (one.pop("devices"), two.pop("devices")) == (1, 2)
    # set by use_cpu_cores (wfjax.xla), unless the suite runs plain JAX (WFJAX_XLA=off)
    assert (one.pop("ynn_fusion_off"), two.pop("ynn_fusion_off")) == (xla.active(), xla.active())
    # a batch below devices.CROSSOVER runs on one device; a larger one is split over all
    assert (one.pop("placement"), two.pop("placement")) == ([1, 1], [1, 2])
    assert one.pop("one_function_same_bits") == two.pop("one_function_same_bits") == [True, True]
    # gains and a key committed to the last device: placed where the call runs
    assert one.pop("committed_inputs") == two.pop("committed_inputs") == [True, True, True]
    required = one.pop("required"), two.pop("required")
    assert [r["gains"] for r in required[0]] == [r["gains"] for r in required[1]]
    worst = 19200.0  # the default course's worst fitness (sim.worst_fitness): penalties lie above
    a, b = (np.array([r["best"] for r in runs]) for runs in required)  # (colonies, generations)
    assert (a <= worst).any() and (a > worst).any()  # both kinds are compared
    np.testing.assert_array_equal(a[a <= worst], b[a <= worst])
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert one == two  # evaluate, 30 colonies of 4 optimisers (gains, best and mean), robust, minimize


def test_many_threads_calling_at_once_neither_abort_nor_hang():
    # 48 threads evaluating and 4 tuning (each evaluating in its progress callback) on 2 devices:
    # without devices.admitted XLA aborted such a process after 40 s (SIGABRT)
    (out,) = run_json(([str(THREADS)], {}), timeout=300)
    assert out == {"calls": 52, "as_alone": 52}


def one_slot() -> queue.SimpleQueue:
    slots = queue.SimpleQueue()
    slots.put(None)
    return slots


def test_entry_points_are_admitted_a_few_at_a_time(monkeypatch):
    monkeypatch.setattr(devices, "_slots", one_slot())
    started, release, order = threading.Event(), threading.Event(), []

    @xla.entry
    def inner():
        order.append("inner")

    @xla.entry
    def holder():
        inner()  # a call from inside a call on the same thread passes
        started.set()
        release.wait(30)
        order.append("holder done")

    @xla.entry
    def other():
        order.append("other")

    first = threading.Thread(target=holder)
    first.start()
    assert started.wait(30)
    second = threading.Thread(target=other)
    second.start()
    second.join(0.5)
    assert second.is_alive() and order == ["inner"]  # the one slot is held: other waits
    release.set()
    first.join(30)
    second.join(30)
    assert order == ["inner", "holder done", "other"]


def test_a_helper_carried_from_inside_a_call_takes_no_slot(monkeypatch):
    monkeypatch.setattr(devices, "_slots", one_slot())
    seen = []

    @xla.entry
    def helper_work():
        seen.append("helper")

    @xla.entry
    def caller():
        thread = threading.Thread(target=devices.carried(helper_work))
        thread.start()
        thread.join(10)  # with the slot held here, an uncarried helper would wait forever
        seen.append("joined" if not thread.is_alive() else "helper still waiting")

    caller()
    assert seen == ["helper", "joined"]
    uncarried = threading.Thread(target=helper_work)

    def hold():  # holding the one slot, as a caller
        uncarried.start()
        uncarried.join(0.5)
        return uncarried.is_alive()

    assert devices.admitted(hold)  # the helper of an uncarried call waits for a slot
    uncarried.join(10)
    assert seen == ["helper", "joined", "helper"]


def test_tune_seeds_equals_tune_for_each_seed():
    cfg = wfjax.TuneConfig(generations=15)
    many = wfjax.tune_seeds(cfg, [3, 8, 21])
    assert [r.seed for r in many] == [3, 8, 21]
    for result in many:
        single = wfjax.tune(dataclasses.replace(cfg, seed=result.seed))
        assert result.gains == single.gains and result.fitness == single.fitness
        chex.assert_trees_all_equal(result.history, single.history)
    assert len({r.gains for r in many}) == 3


def test_tune_seeds_checks_its_seeds():
    with pytest.raises(ValueError, match=r"seeds=\[\] is invalid"):
        wfjax.tune_seeds(wfjax.TuneConfig(), [])
    with pytest.raises(ValueError, match="seed=-1 is invalid"):
        wfjax.tune_seeds(wfjax.TuneConfig(), [-1])


def test_use_cpu_cores_after_start_warns_and_keeps_devices():
    wfjax.evaluate(np.zeros(3), wfjax.TuneConfig())  # JAX has started
    # a count other than the one in force (asking again for that one changes nothing and is
    # silent: an earlier test in this worker may have asked for 2)
    other = wfjax.device_count() + 1
    with pytest.warns(UserWarning, match="already started"):
        assert wfjax.use_cpu_cores(other) == wfjax.device_count()


def test_tune_many_runs_different_aca_settings_in_one_program():
    base = wfjax.TuneConfig(generations=12)
    configs = [
        dataclasses.replace(base, seed=1),
        dataclasses.replace(base, seed=2, aca=wfjax.ACAConfig(beta=1.0, evaporation=0.5)),
        dataclasses.replace(base, seed=1, aca=wfjax.ACAConfig(alpha=2.0, q=2.0)),
    ]
    many = wfjax.tune_many(configs)
    for cfg, result in zip(configs, many, strict=True):
        single = wfjax.tune(cfg)
        assert result.config == cfg
        assert result.gains == single.gains and result.fitness == single.fitness
        chex.assert_trees_all_equal(result.history, single.history)
    assert many[0].gains != many[2].gains  # same seed, other hyperparameters: another run


def test_tune_many_rejects_configs_that_differ_elsewhere():
    base = wfjax.TuneConfig(generations=5)
    with pytest.raises(ValueError, match=r"configs\[1\].population differs from configs\[0\].population"):
        wfjax.tune_many([base, dataclasses.replace(base, population=20)])
    with pytest.raises(ValueError, match=r"configs=\[\] is invalid"):
        wfjax.tune_many([])


@pytest.mark.slow
@pytest.mark.xla  # plain JAX (YNNPACK on) rounds a big batch otherwise: see wfjax.xla
def test_a_colony_does_not_depend_on_how_many_share_the_call():
    # 24 colonies x 50 ants: 1200 candidates per call, far past the batch size at which XLA's
    # YNNPACK fusion would reorder reductions (wfjax turns it off); with it on, seeds 3 and 5
    # of such a batch ended elsewhere than alone.
    cfg = wfjax.TuneConfig(generations=120, chunk=60)
    together = wfjax.tune_seeds(cfg, range(24))
    for seed in (3, 5):
        alone = wfjax.tune(dataclasses.replace(cfg, seed=seed))
        assert alone.gains == together[seed].gains, seed
        chex.assert_trees_all_equal(alone.history, together[seed].history)
