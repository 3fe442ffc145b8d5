"""What the benchmarks say about the machine they ran on."""

from __future__ import annotations

import platform
from pathlib import Path


def _cpuinfo(field: str) -> str | None:
    """The first ``field`` of /proc/cpuinfo (None where there is no such file or field)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def write_rows(path, rows: list, **fields) -> None:
    """A benchmark's rows as JSON at ``path``, with the CPU, the JAX device count and ``fields``."""
    import json

    import jax

    payload = {"cpu": cpu_name(), "devices": jax.device_count(), **fields, "rows": rows}
    Path(path).write_text(json.dumps(payload, indent=1) + "\n")


def cpu_flags() -> set:
    """The CPU's feature flags (from /proc/cpuinfo; empty where there is none)."""
    return set((_cpuinfo("flags") or "").split())


def float32_lanes() -> int:
    """float32 lanes of the widest vector the CPU has: 16 with AVX-512, 8 with AVX2, else 4."""
    flags = cpu_flags()
    return 16 if "avx512f" in flags else 8 if "avx2" in flags else 4


def cpu_ghz() -> float:
    """The clock /proc/cpuinfo reports (a VM's nominal one; NaN where there is none), GHz."""
    try:
        return float(_cpuinfo("cpu MHz")) / 1000.0
    except (TypeError, ValueError):
        return float("nan")


def ops_per_cycle() -> int:
    """Vector operations a core can start per cycle on the peers' kind of work: 4 on AMD's Zen
    (CPU family 23 and later: two FMA and two add pipes, which also take the minima, compares
    and selects), 2 elsewhere (Intel's two vector ports at full width)."""
    vendor, family = _cpuinfo("vendor_id"), _cpuinfo("cpu family")
    return 4 if vendor == "AuthenticAMD" and family and int(family) >= 23 else 2


def floor_ms(operations: int, candidates: int, steps: int, cores: int, dtype_bytes: int = 4) -> float:
    """The time ``operations`` per candidate-step would take at the machine's peak: every
    core starting ``ops_per_cycle`` vector operations a cycle on full vectors
    (``float32_lanes``, half as many lanes in float64) at ``cpu_ghz``. A division counts as one
    operation and the clock is the one /proc/cpuinfo reports (a VM's nominal clock, where the
    CPU may boost above it), so the floor is a model, not a bound: a kernel can beat it."""
    lanes = float32_lanes() * 4 // dtype_bytes
    per_second = cores * ops_per_cycle() * lanes * cpu_ghz() * 1e9
    return 1000.0 * operations * candidates * steps / per_second
