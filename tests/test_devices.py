"""Results do not depend on the device count; many colonies in one call equal single runs."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import chex
import numpy as np
import pytest
from children import run_json

import wfjax

HELPER = Path(__file__).with_name("device_run.py")


def run_with_devices(*counts: int) -> list[dict]:
    """The helper's results with each device count, the processes run side by side."""
    return run_json(*[([str(HELPER), str(c)], {}) for c in counts])


def test_identical_results_on_one_and_two_devices():
    one, two = run_with_devices(1, 2)
    assert (one.pop("devices"), two.pop("devices")) == (1, 2)
    assert (one.pop("ynn_fusion_off"), two.pop("ynn_fusion_off")) == (True, True)  # set by import
    # a batch below devices.CROSSOVER runs on one device; a larger one is split over all
    assert (one.pop("placement"), two.pop("placement")) == ([1, 1], [1, 2])
    required = one.pop("required"), two.pop("required")
    assert [r["gains"] for r in required[0]] == [r["gains"] for r in required[1]]
    worst = 19200.0  # the default course's worst fitness (sim.worst_fitness): penalties lie above
    a, b = (np.array([r["best"] for r in runs]) for runs in required)  # (colonies, generations)
    assert (a <= worst).any() and (a > worst).any()  # both kinds are compared
    np.testing.assert_array_equal(a[a <= worst], b[a <= worst])
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert one == two  # evaluate, 30 colonies of 4 optimisers (gains, best and mean), robust, minimize


def test_tune_seeds_equals_tune_for_each_seed():
    cfg = wfjax.TuneConfig(generations=15, chunk=5)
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
    with pytest.warns(UserWarning, match="already started"):
        assert wfjax.use_cpu_cores(2) == wfjax.device_count()


def test_tune_many_runs_different_aca_settings_in_one_program():
    base = wfjax.TuneConfig(generations=12, chunk=6)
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


def test_importing_wfjax_after_jax_started_warns_about_the_flags():
    # (import wfjax alone loads nothing: the flags go in when its computing modules load)
    code = "import jax.numpy as jnp; jnp.ones(1).block_until_ready(); import wfjax; wfjax.evaluate"
    env = {k: v for k, v in __import__("os").environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert "JAX started before wfjax loaded" in proc.stderr
    assert "use wfjax before using JAX" in proc.stderr


def test_cpu_flags_join_the_users_xla_flags_without_overriding_them():
    from wfjax.devices import SMALL_LOOP_BYTES, SMALL_LOOP_OPTION, WIDE_VECTORS, _with_cpu_flags

    ours = f"--xla_backend_extra_options={SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"
    assert _with_cpu_flags("", wide=False).split() == ["--xla_cpu_experimental_ynn_fusion_type=", ours]
    wide = _with_cpu_flags("", wide=True).split()
    assert wide[:2] == ["--xla_cpu_experimental_ynn_fusion_type=", WIDE_VECTORS]
    # a vector width the user chose wins
    assert _with_cpu_flags("--xla_cpu_prefer_vector_width=256", wide=True).count("vector_width") == 1
    # the user's own extra options keep theirs and gain ours; their own threshold wins
    joined = _with_cpu_flags("--xla_backend_extra_options=a,b=2").split()
    assert joined[0] == f"--xla_backend_extra_options=a,b=2,{SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"
    theirs = f"--xla_backend_extra_options={SMALL_LOOP_OPTION}=1024 --xla_cpu_experimental_ynn_fusion_type=x"
    assert _with_cpu_flags(theirs, wide=False) == theirs
    assert _with_cpu_flags(_with_cpu_flags("--foo=1")) == _with_cpu_flags("--foo=1")  # idempotent


def test_wide_vectors_give_the_same_bits():
    # devices.WIDE_VECTORS (512-bit vectors where the CPU has AVX-512) must not change a result:
    # one batch of one block (the reduction form of the ray cast) and one in blocks (unrolled).
    code = (
        "import numpy as np, wfjax; g = np.random.default_rng(3).uniform(0, 1.2, (300, 3)); "
        "c = wfjax.TuneConfig(); "
        "print(*(np.asarray(wfjax.evaluate(b, c)).tobytes().hex() for b in (g[:40], g)))"
    )
    out = []
    for width in (256, 512):
        flags = f"--xla_cpu_prefer_vector_width={width}"
        env = {**__import__("os").environ, "XLA_FLAGS": flags}
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        assert run.returncode == 0, run.stderr
        out.append(run.stdout.split())
    assert out[0] == out[1] and len(out[0]) == 2


def test_threefry_is_unrolled_on_the_cpu_with_the_same_bits():
    # import wfjax lowers the hash as straight-line code (devices.unroll_threefry_on_cpu): no
    # while loop for XLA to hoist, and the same numbers as JAX's rolled loop.
    import jax
    from jax._src.random import threefry2x32 as T

    key = np.array([0x12345678, 0x9ABCDEF0], np.uint32)
    count = np.arange(4096, dtype=np.uint32).reshape(2, 2048)
    hashed = jax.jit(lambda k, c: T.threefry2x32_p.bind(k[0], k[1], c[0], c[1]))
    rolled = jax.jit(lambda k, c: T._threefry2x32_lowering(k[0], k[1], c[0], c[1], use_rolled_loops=True))
    assert " while(" not in hashed.lower(key, count).compile().as_text()
    chex.assert_trees_all_equal(tuple(hashed(key, count)), tuple(rolled(key, count)))


def test_threefry_unrolling_does_nothing_where_jax_internals_are_missing(monkeypatch):
    from jax._src.random import threefry2x32 as T

    from wfjax.devices import unroll_threefry_on_cpu

    monkeypatch.delattr(T, "_threefry2x32_lowering_rule")
    assert unroll_threefry_on_cpu() is False
    monkeypatch.undo()
    assert unroll_threefry_on_cpu() is True
