"""Where the suite's time goes: every XLA compile, with the test that asked for it.

As a pytest plugin (each test process, xdist workers included, appends a JSON line per
compile to ``FOLDER/<pid>.jsonl``)::

    rm -rf /tmp/wfjax-compile-census
    PYTHONPATH=benchmarks python -m pytest -p compile_census -p no:cacheprovider
    python benchmarks/compile_census.py [FOLDER]        # the tables

``FOLDER``: ``WFJAX_COMPILE_CENSUS`` (default ``/tmp/wfjax-compile-census``). For a cold census
give the run an empty compilation cache (``WFJAX_TEST_XLA_CACHE=/tmp/empty``). A line holds the
compiled function's name, the seconds of XLA's compile (or of loading it from the persistent
cache: ``hit``) and the test. Public JAX only (``jax.monitoring``); the compiles of child
processes (the command lines, the device children, the notebook's kernel) are not in it.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import threading

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
HIT_EVENT = "/jax/compilation_cache/cache_hits"

_state = {"test": None, "out": None}
_thread = threading.local()  # a cache hit is announced in the thread that then finishes the compile


def folder() -> str:
    return os.environ.get("WFJAX_COMPILE_CENSUS", "/tmp/wfjax-compile-census")


def _on_event(event, **_):
    if event == HIT_EVENT:
        _thread.hit = True


def _on_duration(event, seconds, **kwargs):
    if event != COMPILE_EVENT:
        return
    hit, _thread.hit = getattr(_thread, "hit", False), False
    if _state["test"] is None:
        return
    if _state["out"] is None:
        os.makedirs(folder(), exist_ok=True)
        _state["out"] = open(os.path.join(folder(), f"{os.getpid()}.jsonl"), "a")
    record = {"fun": kwargs.get("fun_name", "?"), "s": seconds, "hit": hit, "test": _state["test"]}
    _state["out"].write(json.dumps(record) + "\n")
    _state["out"].flush()


def listen() -> None:
    """Register the listeners (once per process)."""
    import jax

    if not _state.get("listening"):
        jax.monitoring.register_event_listener(_on_event)
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _state["listening"] = True


def pytest_configure(config):
    listen()


def pytest_unconfigure(config):
    if _state["out"] is not None:
        _state["out"].close()
        _state["out"] = None


def pytest_runtest_protocol(item, nextitem):
    _state["test"] = item.nodeid  # the setup, call and teardown that follow are this test's


def read(path: str) -> list[dict]:
    records = []
    for name in sorted(os.listdir(path)):
        if name.endswith(".jsonl"):
            with open(os.path.join(path, name)) as f:
                records.extend(json.loads(line) for line in f if line.strip())
    return records


def tables(records: list[dict], top: int = 20) -> str:
    """Compiles (misses) and loads (hits) by function, by test file and by test."""
    misses = [r for r in records if not r["hit"]]
    lines = [
        f"{len(misses)} compiles, {sum(r['s'] for r in misses):.0f} s; "
        f"{len(records) - len(misses)} loaded from the persistent cache"
    ]
    for title, key in (
        ("by function", lambda r: r["fun"]),
        ("by file", lambda r: r["test"].split("::")[0]),
        ("by test", lambda r: r["test"]),
    ):
        seconds, count = collections.Counter(), collections.Counter()
        for r in misses:
            seconds[key(r)] += r["s"]
            count[key(r)] += 1
        lines.append(f"-- {title} (s, compiles)")
        lines += [f"{s:8.1f} {count[k]:5d}  {k}" for k, s in seconds.most_common(top)]
    return "\n".join(lines)


if __name__ == "__main__":
    print(tables(read(sys.argv[1] if len(sys.argv) > 1 else folder())))
