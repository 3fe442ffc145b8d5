"""Validators for configuration sections: each checks one value and raises a ``ValueError``
that names the field, the value and what is allowed (``"aca.beta=-1 is invalid: must be ..."``).

They run in Python when a section is built, never inside jit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# Every number reaches JAX as float32 unless simulation.precision is float64: a magnitude
# float32 cannot hold (past its largest, or below its smallest normal) would be inf or a
# denormal that XLA flushes to 0.
FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


def fail(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{name}={value!r} is invalid: must be {allowed}")


def number(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Check a finite real number in a range that float32 can hold; return it as float."""
    lo = "-inf" if low is None else repr(low)
    hi = "inf" if high is None else repr(high)
    allowed = (
        f"a finite number in {'(' if low_open or low is None else '['}{lo}, {hi}"
        f"{')' if high_open or high is None else ']'}"
    )
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        fail(name, value, allowed)
    v = float(value)
    if not math.isfinite(v):
        fail(name, value, allowed)
    if low is not None and (v < low or (low_open and v == low)):
        fail(name, value, allowed)
    if high is not None and (v > high or (high_open and v == high)):
        fail(name, value, allowed)
    if v != 0.0 and not FLOAT32_TINY <= abs(v) <= FLOAT32_MAX:
        fail(
            name,
            value,
            f"{allowed} that float32 holds (0, or a magnitude in [{FLOAT32_TINY:.3g}, {FLOAT32_MAX:.3g}])",
        )
    return v


def integer(name: str, value: Any, low: int, high: int | None = None) -> int:
    allowed = f"an integer >= {low}" + ("" if high is None else f" and <= {high}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        fail(name, value, allowed)
    if value < low or (high is not None and value > high):
        fail(name, value, allowed)
    return int(value)


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    if value not in options:
        fail(name, value, f"one of {options}")
    return value


def triple(name: str, value: Any, allowed: str) -> tuple[float, float, float]:
    """Check three finite numbers; return them as a tuple of floats."""
    try:
        triple = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        triple = ()
    if len(triple) != 3 or not all(math.isfinite(v) for v in triple):
        fail(name, value, allowed)
    return triple


def points(name: str, value: Any, min_points: int) -> tuple[tuple[float, float], ...]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        fail(name, value, f"a list of at least {min_points} [x, y] points in cm")
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < min_points:
        fail(name, value, f"a list of at least {min_points} [x, y] points in cm")
    if not np.all(np.isfinite(arr)):
        fail(name, value, "finite coordinates (no NaN or inf)")
    return tuple((float(x), float(y)) for x, y in arr)
