"""Robust location, scale and trend over a sequence of flights: the fleet's baselines and trends.

Each function computes what the ``scipy.stats`` function named in its docstring computes, and
``tests/test_stats_trend.py`` checks them against it on random and tied data. They are written
here because ``scipy.stats`` takes 1.2-1.6 s to import (measured on the fleet client: most of it
parses docstrings), a tenth of a 45-log fleet run, for four functions of a few lines; the
arithmetic is numpy and the normal tail is ``math.erfc`` (scipy is not imported at all).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["bh_adjust", "mann_kendall", "robust_scale", "theil_sen"]

#: 1 / Phi^-1(3/4): the MAD of a normal sample is this many times smaller than its sigma
MAD_TO_SIGMA = 1.482602218505602
#: the null distribution of Kendall's S is enumerated exactly up to this many flights (no ties),
#: as ``scipy.stats.kendalltau(method="auto")`` does; above it the normal approximation
EXACT_MAX_N = 33


def robust_scale(x) -> float:
    """The normal-consistent median absolute deviation, 1.4826 median |x - median x|
    (``scipy.stats.median_abs_deviation(x, scale="normal")``)."""
    x = np.asarray(x, float)
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


def mann_kendall(y) -> tuple[float, float]:
    """Kendall's tau-b of ``y`` against its order 0..n-1, and the two-sided p-value of "no trend"
    (``scipy.stats.kendalltau(np.arange(n), y)``).

    S = sum over i < j of sign(y_j - y_i) (concordant minus discordant pairs); tau-b =
    S / sqrt(n0 (n0 - t)) with n0 = n(n-1)/2 and t the pairs tied in y. Without ties and for
    n <= ``EXACT_MAX_N`` (or S within one pair of its extreme) the p-value is exact: under the null
    every order of y is equally likely, and the number of discordant pairs is the number of
    inversions of a random permutation, whose counts (Mahonian numbers) are built up one element at
    a time (Kendall 1970). Otherwise S is normal with
    Var S = (n(n-1)(2n+5) - sum u(u-1)(2u+5)) / 18 over the sizes u of the groups of tied y.
    NaN, NaN when n < 2 or every y is equal.
    """
    y = np.asarray(y, float)
    n = len(y)
    if n < 2:
        return math.nan, math.nan
    # O(n) memory per row, O(n^2) time: a vehicle's flights, not a fleet's
    s = int(sum(int(np.sign(y[i + 1:] - y[i]).sum()) for i in range(n - 1)))
    n0 = n * (n - 1) // 2
    _, counts = np.unique(y, return_counts=True)
    u = counts[counts > 1].astype(np.int64)
    ties = int((u * (u - 1) // 2).sum())
    if ties == n0:
        return math.nan, math.nan
    tau = max(-1.0, min(1.0, s / math.sqrt(n0 * (n0 - ties))))
    discordant = (n0 - ties - s) // 2
    if ties == 0 and (n <= EXACT_MAX_N or min(discordant, n0 - discordant) <= 1):
        return tau, _kendall_exact_p(n, n0 - discordant)
    var = (n * (n - 1) * (2 * n + 5) - float((u * (u - 1) * (2 * u + 5)).sum())) / 18.0
    return tau, min(1.0, math.erfc(abs(s) / math.sqrt(2.0 * var)))     # 2 P(Z > |s| / sd)


def _kendall_exact_p(n: int, concordant: int) -> float:
    """Two-sided exact p of ``concordant`` pairs among n untied values: 2 P(C <= min(c, n0 - c)),
    capped at 1. The count of permutations of j elements with k inversions is the running sum of
    the j-1 counts over a window of width j; the counts are divided by j as they grow, so they are
    probabilities and never overflow (scipy's ``_kendall_p_exact`` for large n does the same)."""
    n0 = n * (n - 1) // 2
    c = min(concordant, n0 - concordant)
    if n <= 2:
        return 1.0
    if 4 * c == n * (n - 1):
        return 1.0
    prob = np.zeros(c + 1)
    prob[0:2] = 1.0 / 2.0            # two elements: 0 or 1 inversion, 1/2 each
    for j in range(3, n + 1):
        prob = np.cumsum(prob) / j
        if j <= c:
            prob[j:] -= prob[:c + 1 - j]
    return float(min(1.0, 2.0 * prob.sum()))


def theil_sen(y) -> tuple[float, float]:
    """The Theil-Sen line through ``y`` against its order 0..n-1: the median of the pairwise
    slopes (y_j - y_i) / (j - i), i < j, and the intercept median(y) - slope median(order)
    (``scipy.stats.theilslopes(y, np.arange(n))``, its default ``method="separate"``)."""
    y = np.asarray(y, float)
    n = len(y)
    if n < 2:
        return math.nan, math.nan
    i, j = np.triu_indices(n, 1)
    slope = float(np.median((y[j] - y[i]) / (j - i)))
    return slope, float(np.median(y) - slope * (n - 1) / 2.0)


def bh_adjust(p) -> np.ndarray:
    """Benjamini-Hochberg adjusted p-values (``scipy.stats.false_discovery_control(p, method="bh")``):
    q_(k) = min over j >= k of p_(j) m / j, capped at 1; reject where q <= the false discovery rate."""
    p = np.asarray(p, float)
    m = len(p)
    if m == 0:
        return p
    order = np.argsort(p)
    q = p[order] * m / np.arange(1, m + 1)
    q = np.minimum.accumulate(q[::-1])[::-1]
    out = np.empty(m)
    out[order] = np.minimum(q, 1.0)
    return out
