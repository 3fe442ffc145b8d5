"""The spinning gather between CPU devices (wfjax.native): the bytes of XLA's all-gather, the
same tuned results, and a clear way out where it cannot be built."""

import jax
import numpy as np
import pytest
from children import run_json

import wfjax
import wfjax.plan
from wfjax import native

HAS_COMPILER = native._compiler() is not None

TWO_DEVICES = """
import json, os, sys
import wfjax
wfjax.use_cpu_cores(2)
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, PartitionSpec as P
from wfjax import native
out = {"status": native.status()}
mesh = Mesh(np.asarray(jax.devices()), ("c",))
if native.available():
    for dtype in ("float32", "float64", "int32"):
        with jax.enable_x64(dtype == "float64"):
            x = jnp.asarray(np.arange(24).reshape(8, 3), dtype)
            def both(block):
                return native.gather(block, "c", 2), jax.lax.all_gather(block, "c", tiled=True)
            spin, xla = jax.jit(jax.shard_map(both, mesh=mesh, in_specs=P("c"), out_specs=P(),
                                              check_vma=False))(x)
            out[dtype] = [np.asarray(spin).tolist(), np.asarray(xla).tolist(), str(spin.dtype)]
cfg = wfjax.TuneConfig(generations=40, chunk=20)
def fail(done, total, best, mean):  # a progress callback that fails while chunk 2 runs (and meets)
    out["failed_at"] = done
    raise RuntimeError("progress failed")
try:
    wfjax.tune_seeds(cfg, [4, 9], progress=fail)
except RuntimeError:
    pass
results = wfjax.tune_seeds(cfg, [4, 9]) + [wfjax.minimize(lambda g: jnp.sum((g - 0.3) ** 2, axis=1), cfg)]
out["tuned"] = [[r.gains, r.fitness, np.asarray(r.history.best_fitness).tolist()] for r in results]
print(json.dumps(out))
"""


def run_two_devices(*envs: dict) -> list[dict]:
    """The child's output under each environment, the processes run side by side."""
    return run_json(*[(["-c", TWO_DEVICES], env) for env in envs])


@pytest.mark.slow
@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler: wfjax uses XLA's all-gather")
def test_spin_gather_gives_the_bytes_and_the_runs_of_xlas_all_gather():
    spin, xla = run_two_devices({}, {native.ENV_SWITCH: "off"})
    assert spin["status"] == "on" and xla["status"] == f"off ({native.ENV_SWITCH})"
    for dtype in ("float32", "float64", "int32"):
        gathered, reference, kind = spin[dtype]
        assert gathered == reference == np.arange(24).reshape(8, 3).tolist() and kind == dtype
    # two colonies, and minimize, on two devices, bit for bit, after a run that failed while its
    # next chunk was running (the barrier restarts only once that chunk is done)
    assert spin["failed_at"] == xla["failed_at"] == 20
    assert spin["tuned"] == xla["tuned"]


def test_switched_off_or_unbuildable_it_says_why(monkeypatch, tmp_path):
    monkeypatch.setenv(native.ENV_SWITCH, "off")
    assert not native.available() and native.status() == f"off ({native.ENV_SWITCH})"
    monkeypatch.delenv(native.ENV_SWITCH)
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setattr(native, "_compiler", lambda: None)
    monkeypatch.setenv(native.ENV_CACHE, str(tmp_path))
    assert not native.available()
    assert native.status() == "off (no C++ compiler (set CXX, or install c++ / g++))"


def test_a_failed_build_is_reported_with_the_compilers_message(monkeypatch, tmp_path):
    if not HAS_COMPILER:
        pytest.skip("no C++ compiler")
    broken = tmp_path / "broken.cc"
    broken.write_text("this is not C++\n")
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setattr(native, "SOURCE", broken)
    monkeypatch.setenv(native.ENV_CACHE, str(tmp_path / "cache"))
    assert not native.available()
    assert native.status().startswith("off (") and "failed" in native.status()
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-built is left to load


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_a_wrong_rank_is_an_error_not_a_wait():
    assert native.available()
    with pytest.raises(Exception, match="rank 5 of 2"):
        jax.block_until_ready(native._call(np.ones(4, np.float32), np.asarray([5], np.int32), 2))


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_a_device_that_never_comes_is_an_error_after_the_timeout_and_the_barrier_restarts():
    assert native.available()
    block, rank = np.arange(4, dtype=np.float32), np.asarray([0], np.int32)
    with pytest.raises(Exception, match="the devices did not all arrive"):
        with native.running(True):  # which restarts the barrier's count after the failure
            jax.block_until_ready(native._call(block, rank, 2, timeout=0.2))
    # alone, the one device meets itself at once: the count is back at zero
    whole = jax.block_until_ready(native._call(block, rank, 1, timeout=0.2))
    assert np.asarray(whole).tolist() == block.tolist()


def test_running_restarts_the_barrier_after_a_failure(monkeypatch):
    class Library:
        resets = 0

        def WfjaxSpinGatherReset(self):  # noqa: N802 (the C symbol's name)
            Library.resets += 1

    monkeypatch.setattr(native, "_state", {"library": Library()})
    with pytest.raises(RuntimeError, match="a device failed"):
        with native.running(True):
            raise RuntimeError("a device failed")
    assert Library.resets == 1
    with native.running(True):
        pass
    with native.running(False):  # a program without the gather takes no lock and resets nothing
        pass
    assert Library.resets == 1


def test_the_cached_library_is_keyed_by_its_source_and_built_once(monkeypatch, tmp_path):
    monkeypatch.setenv(native.ENV_CACHE, str(tmp_path))
    monkeypatch.setattr(native, "_compiler", lambda: "/usr/bin/c++")
    cached = native._library_path("/usr/bin/c++")
    assert cached.parent == tmp_path and cached != native._library_path("/usr/bin/clang++")
    cached.write_bytes(b"")  # there already: _build returns it and compiles nothing
    monkeypatch.setattr(native.subprocess, "run", lambda *a, **k: pytest.fail("compiled again"))
    assert native._build() == cached
    edited = tmp_path / "spin_gather.cc"
    edited.write_text(native.SOURCE.read_text() + "\n// edited\n")
    monkeypatch.setattr(native, "SOURCE", edited)
    assert native._library_path("/usr/bin/c++") != cached


def test_tune_does_not_wait_for_the_first_build(monkeypatch, tmp_path):
    # Not in the cache yet: available(wait=False) starts the build on a thread and answers at
    # once (tune gathers with XLA meanwhile); once built, it answers True.
    import threading
    import time

    monkeypatch.setenv(native.ENV_CACHE, str(tmp_path))
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setattr(native, "_builder", None)
    monkeypatch.setattr(native, "_compiler", lambda: "/usr/bin/c++")
    release = threading.Event()

    def slow_load():
        release.wait(10)
        native._state["library"] = object()

    monkeypatch.setattr(native, "_load", slow_load)
    start = time.perf_counter()
    assert not native.available(wait=False) and not native.available(wait=False)
    assert time.perf_counter() - start < 1.0 and native._builder.is_alive()
    release.set()
    assert native.available()  # waits for the build it started
    assert native.available(wait=False) and not native._builder.is_alive()


def test_a_missing_source_is_reported_not_raised(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setattr(native, "_builder", None)
    monkeypatch.setattr(native, "_compiler", lambda: "/usr/bin/c++")
    monkeypatch.setattr(native, "SOURCE", tmp_path / "spin_gather.cc")  # not there
    assert not native.available(wait=False)
    native._builder.join()
    assert native.status() == f"off ([Errno 2] No such file or directory: '{tmp_path / 'spin_gather.cc'}')"


def test_it_spins_only_where_each_device_has_a_core_of_its_own(monkeypatch):
    # A spinning device without its own core would hold the core of the one it waits for.
    assert native.usable_cores() >= 1
    monkeypatch.setattr(native, "usable_cores", lambda: 2)
    assert [native.suits(d) for d in (1, 2, 3)] == [False, True, False]
    monkeypatch.setattr(native, "available", lambda wait=True: True)
    monkeypatch.setattr(wfjax.xla, "active", lambda: True)
    cfg = wfjax.TuneConfig()
    obj, _ = wfjax.objective.from_config(cfg, batch=cfg.population)
    run = wfjax.plan.plan(cfg)
    two = obj._replace(devices=2)
    assert wfjax.api._with_spin_gather(two, run).spin_gather
    assert not wfjax.api._with_spin_gather(obj._replace(devices=1), run).spin_gather
    monkeypatch.setattr(native, "usable_cores", lambda: 1)  # two devices on one core: XLA's sleep
    assert not wfjax.api._with_spin_gather(two, run).spin_gather
