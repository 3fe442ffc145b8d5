"""Small statistics for comparing optimisers over seeds (NumPy only, no SciPy).

- ``mann_whitney_u``: two-sided Mann-Whitney U test, normal approximation with tie and
  continuity corrections (fine for the 10-100 seeds of a reproduction).
- ``median_iqr``: median and inter-quartile range.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class MannWhitney(NamedTuple):
    """``u``: U statistic of the first sample; ``p``: two-sided p-value; ``effect``: the
    probability that a value of the first sample is below one of the second (ties half)."""

    u: float
    p: float
    effect: float


def rankdata(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their average rank."""
    values = np.asarray(values, dtype=np.float64)
    order = np.argsort(values, kind="mergesort")
    ranks = np.empty(len(values))
    sorted_values = values[order]
    k = 0
    while k < len(values):
        j = k
        while j + 1 < len(values) and sorted_values[j + 1] == sorted_values[k]:
            j += 1
        ranks[order[k : j + 1]] = 0.5 * (k + j) + 1.0
        k = j + 1
    return ranks


def mann_whitney_u(a, b) -> MannWhitney:
    """Two-sided Mann-Whitney U test of samples ``a`` and ``b`` (infinities allowed)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n1, n2 = len(a), len(b)
    if n1 == 0 or n2 == 0:
        raise ValueError("mann_whitney_u needs two non-empty samples")
    ranks = rankdata(np.concatenate([a, b]))
    u1 = float(ranks[:n1].sum() - n1 * (n1 + 1) / 2)
    mean = n1 * n2 / 2
    _, counts = np.unique(np.concatenate([a, b]), return_counts=True)
    n = n1 + n2
    tie = float(np.sum(counts**3 - counts)) / (n * (n - 1)) if n > 1 else 0.0
    variance = n1 * n2 / 12 * ((n + 1) - tie)
    if variance <= 0:
        return MannWhitney(u1, 1.0, 0.5)
    z = (abs(u1 - mean) - 0.5) / math.sqrt(variance)
    p = min(1.0, math.erfc(max(z, 0.0) / math.sqrt(2)))
    # u1 counts pairs with a > b (ties 1/2); effect = P(a < b)
    return MannWhitney(u1, p, 1.0 - u1 / (n1 * n2))


def median_iqr(values) -> tuple[float, float, float]:
    """(median, 25th percentile, 75th percentile)."""
    values = np.asarray(values, dtype=np.float64)
    q25, q50, q75 = np.percentile(values, [25, 50, 75])
    return float(q50), float(q25), float(q75)
