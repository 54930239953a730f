"""auditor.stats.trend against the scipy.stats functions it stands in for (independent reference)."""

import numpy as np
import pytest
from scipy import stats

from auditor.stats.trend import (
    EXACT_MAX_N,
    bh_adjust,
    mann_kendall,
    robust_scale,
    theil_sen,
)

RNG = np.random.default_rng(20261217)


def _cases():
    """Trend-free, trending and tied sequences on both sides of the exact/asymptotic switch."""
    out = []
    for n in (2, 3, 5, 8, 12, EXACT_MAX_N, EXACT_MAX_N + 1, 60, 250):
        out.append(RNG.normal(size=n))                              # no trend, no ties
        out.append(np.arange(n) * 0.05 + RNG.normal(size=n))        # a trend
        out.append(np.round(RNG.normal(size=n), 0))                 # heavy ties: asymptotic
    out.append(np.arange(10.0))                                     # perfect order: S at its extreme
    out.append(np.r_[1.0, 0.0, np.arange(2.0, 40.0)])               # one discordant pair, n > 33: exact
    return out


@pytest.mark.parametrize("y", _cases(), ids=lambda y: f"n{len(y)}")
def test_mann_kendall_matches_scipy(y):
    tau, p = mann_kendall(y)
    ref = stats.kendalltau(np.arange(len(y)), y)
    assert tau == pytest.approx(ref.statistic, rel=1e-12, abs=1e-12)
    assert p == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-15)


def test_mann_kendall_degenerate():
    assert all(np.isnan(mann_kendall([1.0])))
    assert all(np.isnan(mann_kendall([2.0, 2.0, 2.0])))


def test_exact_p_by_enumeration():
    """n = 6: the p-value of S counted over all 720 orders (the null), not from any formula."""
    import itertools

    y = np.array([0.3, 0.1, 0.9, 0.5, 1.2, 1.0])
    s_obs = abs(sum(np.sign(y[j] - y[i]) for i in range(6) for j in range(i + 1, 6)))
    perms = list(itertools.permutations(range(6)))
    s_all = [abs(sum(np.sign(q[j] - q[i]) for i in range(6) for j in range(i + 1, 6))) for q in perms]
    assert mann_kendall(y)[1] == pytest.approx(np.mean(np.array(s_all) >= s_obs), rel=1e-12)


@pytest.mark.parametrize("n", [2, 5, 17, 80])
def test_theil_sen_matches_scipy(n):
    y = 0.3 * np.arange(n) + RNG.standard_t(2, size=n)
    slope, icpt = theil_sen(y)
    ref = stats.theilslopes(y, np.arange(n))
    assert (slope, icpt) == pytest.approx((ref.slope, ref.intercept), rel=1e-12, abs=1e-12)


def test_robust_scale_matches_scipy():
    x = RNG.standard_t(3, size=101)
    assert robust_scale(x) == pytest.approx(stats.median_abs_deviation(x, scale="normal"), rel=1e-12)


@pytest.mark.parametrize("m", [1, 4, 50])
def test_bh_matches_scipy(m):
    p = np.r_[RNG.uniform(size=m - 1) ** 3, 0.5][:m]
    assert bh_adjust(p) == pytest.approx(stats.false_discovery_control(p, method="bh"), rel=1e-12)
    assert bh_adjust([]).size == 0
