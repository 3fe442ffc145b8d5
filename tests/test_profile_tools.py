"""The profiling helpers of benchmarks/profile.py read XLA's compiled HLO text: its source
tables must still name the Python function whose code each fused kernel holds."""

import importlib.util
import time
from pathlib import Path

import jax
import jax.numpy as jnp

# by path: the name "profile" is also a standard-library module
_spec = importlib.util.spec_from_file_location(
    "wfjax_bench_profile", Path(__file__).parent.parent / "benchmarks" / "profile.py"
)
bench_profile = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_profile)


def _scaled_sine(x):
    return jnp.sin(x) * 2.0 + 1.0


def _clipped_square(x):
    return jnp.clip(x * x, 0.0, 3.0)


def test_fused_kernels_name_the_functions_they_hold():
    def both(x):
        return _scaled_sine(x), jnp.sum(_clipped_square(x))

    text = jax.jit(both).lower(jnp.ones((64,), jnp.float32)).compile().as_text()
    fused = bench_profile._fused_functions(text, bench_profile._hlo_tables(text))
    names = [functions for _, functions in fused.values()]
    assert any("_scaled_sine" in f for f in names), fused
    assert any("_clipped_square" in f for f in names), fused
    # the two computations are independent: no kernel holds both
    assert not any("_scaled_sine" in f and "_clipped_square" in f for f in names), fused


def test_evaluate_anatomy_reads_each_devices_kernels_from_the_trace():
    # XLA's trace must still name the jitted call, and each kernel's device and HLO op: the
    # anatomy is built from those names alone
    import dataclasses

    import wfjax

    cfg = wfjax.TuneConfig()
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, steps=40))
    out = bench_profile.evaluate_anatomy(cfg, n=50, calls=3)
    assert out["calls"] == 3
    devices = sorted({k.split("_")[1] for k in out if k.startswith("device_")})
    assert devices == [str(d) for d in range(len(devices))] and devices, out
    for d in devices:
        name = f"device_{d}_"
        assert 0 < out[name + "rollout"] <= out[name + "kernels"], out
        assert out[name + "start"] < out[name + "end"] <= out["call"], out
    assert out["return"] >= 0 and out["start_skew"] >= 0, out
    # the devices meet in an all-gather, which waits for the slower one
    assert all(out[f"device_{d}_gather_wait"] > 0 for d in devices) == (len(devices) > 1), out


def test_the_compile_census_records_each_compile_and_cache_load(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location(
        "wfjax_bench_census", Path(__file__).parent.parent / "benchmarks" / "compile_census.py"
    )
    census = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(census)
    monkeypatch.setenv("WFJAX_COMPILE_CENSUS", str(tmp_path))
    census.listen()

    unique = float(time.time_ns() % 999_983)  # a program no other test, nor an earlier run, compiled

    def function():  # a new function each time, of one name
        def odd_polynomial(x):
            return x * x * x - unique * x

        return odd_polynomial

    x = jnp.linspace(0.0, 1.0, 37)
    census._state["test"] = "tests/x.py::t"
    try:
        jax.jit(function())(x)
        jax.jit(function())(x)  # the same program: loaded from the suite's persistent cache
    finally:
        census._state["test"] = None
        census._state["out"].close()
        census._state["out"] = None
    records = census.read(str(tmp_path))
    assert [(r["fun"], r["hit"], r["test"]) for r in records] == [
        ("jit(odd_polynomial)", False, "tests/x.py::t"),
        ("jit(odd_polynomial)", True, "tests/x.py::t"),
    ]
    assert all(r["s"] > 0 for r in records)
    text = census.tables(records)
    assert text.startswith("1 compiles") and "1 loaded from the persistent cache" in text
    assert "jit(odd_polynomial)" in text and "tests/x.py" in text
