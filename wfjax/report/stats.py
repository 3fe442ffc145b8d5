"""Small statistics for comparing optimisers over seeds.

- ``mann_whitney_u``: two-sided Mann-Whitney U test, normal approximation with tie and
  continuity corrections (SciPy's ``mannwhitneyu``, ``method="asymptotic"``: fine for the
  10-100 seeds of a reproduction; SciPy comes with JAX).
- ``median_iqr``: median and inter-quartile range.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.stats


class MannWhitney(NamedTuple):
    """``u``: U statistic of the first sample; ``p``: two-sided p-value; ``effect``: the
    probability that a value of the first sample is below one of the second (ties half)."""

    u: float
    p: float
    effect: float


def rankdata(values) -> np.ndarray:
    """Ranks 1..n, ties given their average rank."""
    return scipy.stats.rankdata(np.asarray(values, dtype=np.float64))


def mann_whitney_u(a, b) -> MannWhitney:
    """Two-sided Mann-Whitney U test of samples ``a`` and ``b`` (infinities allowed)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n1, n2 = len(a), len(b)
    if n1 == 0 or n2 == 0:
        raise ValueError("mann_whitney_u needs two non-empty samples")
    both = np.concatenate([a, b])
    # tested on the ranks: SciPy's own statistic turns an infinite value into NaN
    ranked = rankdata(both)
    u1 = float(ranked[:n1].sum() - n1 * (n1 + 1) / 2)  # pairs with a > b, ties 1/2
    if np.all(both == both[0]):  # no order at all: SciPy's variance is 0 (p = NaN)
        return MannWhitney(u1, 1.0, 0.5)
    test = scipy.stats.mannwhitneyu(
        ranked[:n1], ranked[n1:], alternative="two-sided", method="asymptotic", use_continuity=True
    )
    return MannWhitney(u1, min(1.0, float(test.pvalue)), 1.0 - u1 / (n1 * n2))


def median_iqr(values) -> tuple[float, float, float]:
    """(median, 25th percentile, 75th percentile)."""
    values = np.asarray(values, dtype=np.float64)
    q25, q50, q75 = np.percentile(values, [25, 50, 75])
    return float(q50), float(q25), float(q75)
