"""Height sources against each other: the drift rate of one height sensor relative to another.

A barometer drifts (thermal drift, a door opened in the fuselage, weather); GNSS height is noisier
but does not drift with temperature; a range finder measures height above the ground (a reference
only over flat ground). When the barometer is the filter's only height source, the filter follows
it and the baro innovations stay small: the drift is only visible against the other sensors' *raw*
readings. For two sensors a and b measuring the same height on their own datums::

    d_t = h_a(t) - h_b(t) = c + r t + e_t

``c`` is the difference of the datums (AMSL against a ground calibration) and ``r`` the drift rate
of a relative to b. A timing error between the two (an uncompensated GNSS delay ``tau``) adds
``tau * v_up(t)``: in a climb at the start and a descent at the end it would read as a drift, so
where the vertical velocity is given it enters as a nuisance regressor,
``d_t = c + r t + k v_up(t) + e_t`` (``k`` is the relative lag, s). The fit is Huber IRLS
(:func:`auditor.stats.bias.huber_regression`), the slope's standard error inflated by
``sqrt(N / N_eff)`` of the normalised residuals (GNSS height errors are correlated over seconds to
minutes), on b interpolated linearly onto a's sample times wherever b has samples on both sides
within ``max_gap_s``. When both sensors report their accuracy the
per-sample variance is ``var_a + var_b``; otherwise the samples are equally weighted and the
robust scale of the residuals is the noise.

References
----------
.. [1] Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
   Wiley 2001, section 3.3 (linear least squares with correlated errors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import distributions as dist
from .bias import TrendTest, effective_sample_size, huber_regression, trend_test

__all__ = ["HeightDrift", "on_times", "relative_drift"]


@dataclass(frozen=True)
class HeightDrift:
    """Drift of height sensor a relative to b: ``rate`` (m/s, positive when a rises against b),
    ``interval`` at the requested alpha, ``change_m`` (rate x span), ``p_value``, ``n`` samples,
    ``n_eff``, ``span_s``."""

    rate: float
    interval: tuple[float, float]
    change_m: float
    p_value: float
    n: int
    n_eff: float
    span_s: float

    @classmethod
    def from_trend(cls, tt: TrendTest, n: int) -> "HeightDrift":
        return cls(rate=tt.slope, interval=tt.interval, change_m=tt.slope * tt.span_s, p_value=tt.p_value, n=n,
                   n_eff=tt.n_eff, span_s=tt.span_s)


def on_times(t_from: np.ndarray, x: np.ndarray, t_to: np.ndarray, max_gap_s: float) -> np.ndarray:
    """``x`` (at increasing ``t_from``) linearly interpolated onto ``t_to``; NaN where a neighbour on
    either side is missing or further than ``max_gap_s``.

    >>> on_times(np.array([0.0, 1.0, 5.0]), np.array([0.0, 2.0, 10.0]), np.array([0.5, 3.0]), 1.0).tolist()
    [1.0, nan]
    """
    t_from = np.asarray(t_from, float)
    x = np.asarray(x, float)
    t_to = np.asarray(t_to, float)
    out = np.interp(t_to, t_from, x, left=np.nan, right=np.nan)
    j = np.searchsorted(t_from, t_to, side="right")
    lo = np.clip(j - 1, 0, len(t_from) - 1)
    hi = np.clip(j, 0, len(t_from) - 1)
    near = (t_to - t_from[lo] <= max_gap_s) & (t_from[hi] - t_to <= max_gap_s)
    exact = (j >= 1) & (t_from[lo] == t_to)
    return np.where(near | exact, out, np.nan)


def relative_drift(t_a: np.ndarray, h_a: np.ndarray, t_b: np.ndarray, h_b: np.ndarray,
                   var_a: np.ndarray | None = None, var_b: np.ndarray | None = None,
                   segment: np.ndarray | None = None, alpha: float = 0.05, max_gap_s: float = 1.0,
                   v_up: np.ndarray | None = None) -> HeightDrift:
    """Drift rate of height a relative to height b (module docstring), on a's sample times.

    ``segment`` (ids per a-sample) keeps the autocorrelation estimate from spanning a gap;
    ``v_up`` (m/s per a-sample, up positive) adds the relative-lag nuisance term.

    >>> rng = np.random.default_rng(0); ta = np.arange(0, 120, 0.05); tb = np.arange(0, 120, 0.2)
    >>> h = 30 * np.sin(ta / 20)
    >>> ha = h + 0.05 * ta + rng.normal(0, 0.5, len(ta)); hb = np.interp(tb, ta, h) + rng.normal(0, 0.8, len(tb))
    >>> d = relative_drift(ta, ha, tb, hb); round(d.rate, 2), d.p_value < 1e-6
    (0.05, True)
    """
    t_a = np.asarray(t_a, float)
    hb = on_times(t_b, h_b, t_a, max_gap_s)
    var = None
    if var_a is not None and var_b is not None:
        vb = on_times(t_b, var_b, t_a, max_gap_s)
        var = np.asarray(var_a, float) + vb
        if not np.isfinite(var).any():
            var = None
    d = np.asarray(h_a, float) - hb
    ok = np.isfinite(d) & (np.isfinite(var) if var is not None else True)
    if v_up is not None:
        ok &= np.isfinite(np.asarray(v_up, float))
    seg = None if segment is None else np.asarray(segment)[ok]
    if v_up is None:
        tt = trend_test(t_a[ok], d[ok], None if var is None else var[ok], seg, alpha=alpha)
        return HeightDrift.from_trend(tt, int(ok.sum()))
    return _drift_with_lag(t_a[ok], d[ok], None if var is None else var[ok], np.asarray(v_up, float)[ok], seg, alpha)


def _drift_with_lag(t, d, var, v, seg, alpha) -> HeightDrift:
    """Huber fit of ``d = c + r t + k v`` with an N_eff-inflated standard error of ``r``."""
    n = len(t)
    nan = float("nan")
    if n < 10 or np.ptp(t) <= 0:
        return HeightDrift(nan, (nan, nan), nan, nan, n, float(n), 0.0)
    X = np.column_stack([np.ones(n), t - t.mean(), v])
    sd = np.ones(n) if var is None else np.sqrt(var)
    beta, cov, _, _ = huber_regression(d, X, sd)
    n_eff, _ = effective_sample_size((d - X @ beta) / sd, seg)
    se = float(np.sqrt(cov[1, 1] * n / n_eff)) if np.isfinite(cov[1, 1]) else nan
    r = float(beta[1])
    z = float(dist.norm_ppf(1 - alpha / 2))
    p = float(2 * dist.norm_sf(abs(r) / se)) if se and se > 0 else nan
    span = float(np.ptp(t))
    return HeightDrift(rate=r, interval=(r - z * se, r + z * se), change_m=r * span, p_value=p, n=n,
                       n_eff=float(n_eff), span_s=span)
