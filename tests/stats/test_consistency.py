"""The statistics core reproduces the textbook numbers and behaves on known draws."""

import numpy as np
import pytest
from scipy import stats

from auditor.stats.consistency import (
    binomial_excess_pvalue, chi2_band, chi2_gate, nees, nees_band, nis, nis_per_axis, window_bands,
    windowed_means,
)


def test_nis_band_n50_k2():
    b = chi2_band(50, 2, 0.05)
    assert (round(b.low, 3), round(b.high, 3)) == (1.484, 2.591)


def test_nis_band_n200_k2():
    b = chi2_band(200, 2, 0.05)
    # quoted as 'about [1.74, 2.27]'; exactly chi2_{.025}(400)/200 = 1.732, chi2_{.975}(400)/200 = 2.287
    assert (round(b.low, 3), round(b.high, 3)) == (1.732, 2.287)
    assert b.low == pytest.approx(1.74, abs=0.01) and b.high == pytest.approx(2.27, abs=0.02)


def test_monte_carlo_nees_band_m50_n4():
    b = nees_band(50, 4, 0.05)
    assert (round(b.low, 3), round(b.high, 3)) == (3.255, 4.821)


def test_chi2_gate_99_dof2():
    assert round(chi2_gate(2, 0.99), 2) == 9.21


def test_band_matches_scipy_definition():
    b = chi2_band(37, 3, 0.01)
    assert b.low == pytest.approx(stats.chi2.ppf(0.005, 111) / 37, rel=1e-12)
    assert b.high == pytest.approx(stats.chi2.ppf(0.995, 111) / 37, rel=1e-12)


def test_nis_sums_per_axis_and_rejects_bad_variance():
    innov = np.array([[1.0, 2.0], [3.0, 0.0]])
    var = np.array([[1.0, 4.0], [0.0, 1.0]])
    assert nis_per_axis(innov, var)[0].tolist() == [1.0, 1.0]
    out = nis(innov, var)
    assert out[0] == 2.0 and np.isnan(out[1])
    assert nees(np.array([[2.0, 0, 0]]), np.array([[4.0, 1, 1]]))[0] == 1.0


def test_nis_of_consistent_draws_has_mean_dim():
    rng = np.random.default_rng(1)
    s = rng.uniform(0.5, 4.0, size=(20000, 3))
    innov = rng.normal(size=s.shape) * np.sqrt(s)
    assert nis(innov, s).mean() == pytest.approx(3.0, rel=0.03)


def test_windowed_means_respect_segments_and_keep_every_sample():
    values = np.arange(28, dtype=float)
    seg = np.array([0] * 12 + [1] * 13 + [2] * 3)
    w = windowed_means(values, 5, seg)
    # segment 0: 12 samples -> 2 windows of 6; segment 1: 13 -> 2 windows of 6-7; segment 2: too short
    assert w.start.tolist() == [0, 6, 12, 18] and w.stop.tolist() == [6, 12, 18, 25]
    assert w.mean.tolist() == [2.5, 8.5, 14.5, 21.0]
    low, high = window_bands(w.size, 2)
    assert low[0] == chi2_band(6, 2).low and high[3] == chi2_band(7, 2).high


def test_binomial_excess_controls_false_alarms():
    # 5 % of 100 windows outside one side of a 95 % band (2.5 % expected) is not significant at 1 %
    assert binomial_excess_pvalue(5, 100, 0.025) > 0.01
    assert binomial_excess_pvalue(20, 100, 0.025) < 1e-6
    assert binomial_excess_pvalue(0, 10, 0.025) == 1.0


def test_worst_axis_maps_to_chi2_1():
    from auditor.stats.consistency import worst_axis_to_chi2_1
    rng = np.random.default_rng(7)
    worst = rng.chisquare(1, size=(100_000, 3)).max(axis=1)
    z = worst_axis_to_chi2_1(worst, 3)
    assert z.mean() == pytest.approx(1.0, abs=0.02)
    assert stats.kstest(z, "chi2", args=(1,)).statistic < 0.01
    assert np.isfinite(worst_axis_to_chi2_1(np.array([1e4]), 3)).all()


def test_dequantised_ratio_removes_truncation_bias():
    from auditor.stats.consistency import dequantised_ratio
    rng = np.random.default_rng(8)
    r = (rng.normal(size=200_000) / 5.0) ** 2          # NIS / gate^2 with gate 5
    logged = (np.floor(100 * np.sqrt(r)) / 100) ** 2    # what ArduPilot writes, squared
    assert (logged * 25).mean() < 0.97                  # truncated: biased low (about 4 %)
    assert (dequantised_ratio(logged, 0.01) * 25).mean() == pytest.approx(1.0, abs=0.01)
