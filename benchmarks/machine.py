"""What the benchmarks say about the machine they ran on."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_rows(path, rows: list, **fields) -> None:
    """A benchmark's rows as JSON at ``path``, with the CPU, the JAX device count and ``fields``."""
    import json

    import jax

    payload = {"cpu": cpu_name(), "devices": jax.device_count(), **fields, "rows": rows}
    Path(path).write_text(json.dumps(payload, indent=1) + "\n")
