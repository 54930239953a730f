"""auditor.stats.distributions: scipy.stats' argument order and meaning, and scipy imported on first use only."""

from __future__ import annotations

import subprocess
import sys
from fractions import Fraction
from math import comb

import numpy as np
import pytest
from scipy import stats

from auditor.stats import distributions as D

X = np.array([0.0, 1e-3, 0.5, 1.0, 3.0, 10.0, 60.0])
K = np.array([1, 2, 3, 10, 150])
Q = np.array([1e-12, 0.005, 0.025, 0.5, 0.975, 0.995])


@pytest.mark.parametrize("ours, theirs, grid", [
    (D.chi2_sf, stats.chi2.sf, (X[:, None], K)),
    (D.chi2_cdf, stats.chi2.cdf, (X[:, None], K)),
    (D.chi2_ppf, stats.chi2.ppf, (Q[:, None], K)),
    (D.chi2_isf, stats.chi2.isf, (Q[:, None], K)),
    (D.norm_sf, stats.norm.sf, (np.array([-8.0, -1.0, 0.0, 1.96, 8.0, 30.0]),)),
    (D.norm_ppf, stats.norm.ppf, (Q,)),
    (D.t_ppf, stats.t.ppf, (Q[:, None], np.array([1, 2, 5, 30, 1e4]))),
    (D.t_sf, stats.t.sf, (np.array([-8.0, -1.0, 0.0, 1.3, 8.0])[:, None], np.array([1, 2, 5, 30, 1e4]))),
])
def test_same_as_scipy_stats(ours, theirs, grid):
    # the names promise scipy.stats' signature: a swapped (k, x) would fail here
    np.testing.assert_allclose(ours(*grid), theirs(*grid), rtol=1e-12, atol=0)


def test_binomial_tail_by_hand():
    def exact(k, n, p):
        p = Fraction(p)
        return float(sum(comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(k + 1, n + 1)))

    for k, n, p in [(2, 10, "0.1"), (0, 40, "0.025"), (5, 40, "0.025"), (39, 40, "0.5")]:
        assert D.binom_sf(k, n, float(Fraction(p))) == pytest.approx(exact(k, n, p), rel=1e-12)
    assert D.binom_sf(-1, 10, 0.1) == 1.0 and D.binom_sf(10, 10, 0.1) == 0.0


def test_textbook_values():
    assert D.chi2_ppf(0.975, 100) == pytest.approx(129.561, abs=5e-4)     # chi-square table
    assert D.t_ppf(0.975, 10) == pytest.approx(2.228, abs=5e-4)           # Student t table
    assert D.norm_ppf(0.975) == pytest.approx(1.95996, abs=5e-6)


def test_scipy_imported_on_first_call_only():
    code = ("import sys; from auditor import cli, audit; import auditor.stats.delay, auditor.engine, auditor.checks\n"
            "assert cli.main(['explain', 'EKF101']) == 0\n"
            "before = 'scipy' in sys.modules\n"
            "from auditor.stats.distributions import chi2_sf; chi2_sf(1.0, 1)\n"
            "print(before, 'scipy.special' in sys.modules, 'scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-3:] == ["False", "True", "False"]
