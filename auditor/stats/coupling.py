"""Shared errors between two innovation streams: do they carry the same state error?

Two sensors with independent noise that observe a state the filter gets wrong (a vertical
velocity the prediction misses) both see that state error in their innovations: their
normalised innovations ``x_t = nu_a / sqrt(S_a)``, ``y_t = nu_b / sqrt(S_b)`` (b held onto a's
times) are correlated, while a fault of one sensor alone leaves the other's innovations nearly
independent of it. The sample correlation ``r`` is tested with Fisher's transform
``z = atanh(r) sqrt(n_eff - 3)`` ~ N(0, 1) under independence, where both series are
autocorrelated, so ``n_eff = n / (1 + 2 sum_k rho_x(k) rho_y(k))`` (Bartlett's formula for the
variance of a cross-correlation of two independent autocorrelated series), the sum over lags
while both autocorrelations stay positive.

One stream may carry the error integrated: a height the prediction gets wrong is the velocity
error accumulated over the seconds the height corrections take to remove it. Its innovations
then match the *recent mean* of the velocity innovations (:func:`trailing_mean`) far better than
the current one; smoothing y is a fixed linear filter, so under independence the test above still
holds, with y's larger autocorrelation lowering ``n_eff`` accordingly.

References
----------
.. [1] Bartlett, M. S., "Some aspects of the time-correlation problem in regard to tests of
   significance", JRSS 98 (1935) 536-543.
.. [2] Box, Jenkins, Reinsel, *Time Series Analysis*, 4th ed., Wiley 2008, section 11.1.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import distributions as dist

from .whiteness import autocorrelation, segment_bounds

__all__ = ["Coupling", "shared_error", "trailing_mean"]


@dataclass(frozen=True)
class Coupling:
    """``r`` the correlation, ``p_value`` of r = 0, ``n`` pairs, ``n_eff`` after Bartlett's correction."""

    r: float
    p_value: float
    n: int
    n_eff: float

    def shared(self, alpha: float, min_r: float = 0.2) -> bool:
        return bool(np.isfinite(self.p_value) and self.p_value < alpha and self.r >= min_r)


def shared_error(x: np.ndarray, y: np.ndarray, segment: np.ndarray | None = None, max_lag: int = 50) -> Coupling:
    """Correlation of two aligned normalised innovation series with a Bartlett-corrected test.

    >>> rng = np.random.default_rng(0); common = np.convolve(rng.normal(size=3000), np.ones(10) / 3, "same")
    >>> c = shared_error(common + rng.normal(size=3000), common + rng.normal(size=3000)); c.shared(0.01), round(c.r, 1)
    (True, 0.5)
    >>> shared_error(rng.normal(size=3000), rng.normal(size=3000)).shared(0.01)
    False
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    n = int(ok.sum())
    if n < 20:
        return Coupling(float("nan"), float("nan"), n, float(n))
    seg = None if segment is None else np.asarray(segment)[ok]
    x, y = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    r = float(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))
    lag = int(min(max_lag, n // 4))
    rx = np.nan_to_num(autocorrelation(x, lag, seg)[0])      # lags 1..L
    ry = np.nan_to_num(autocorrelation(y, lag, seg)[0])
    prod = rx * ry
    stop = np.flatnonzero((rx <= 0) | (ry <= 0))
    m = int(stop[0]) if len(stop) else len(prod)
    n_eff = float(np.clip(n / (1 + 2 * np.sum(prod[:m])), 4.0, n))
    z = np.arctanh(np.clip(r, -0.999999, 0.999999)) * np.sqrt(n_eff - 3)
    return Coupling(r, float(2 * dist.norm_sf(abs(z))), n, n_eff)


def trailing_mean(y: np.ndarray, time_us: np.ndarray, window_s: float, segment: np.ndarray | None = None) -> np.ndarray:
    """Mean of the finite ``y`` over the last ``window_s`` seconds, the current sample included,
    within each segment (NaN where the window holds none: a sample the filter rejected is left out,
    not counted as zero).

    >>> t = np.arange(5) * 500_000                              # 2 Hz
    >>> trailing_mean(np.array([1.0, 3.0, np.nan, 5.0, 7.0]), t, 1.0).tolist()
    [1.0, 2.0, 2.0, 4.0, 6.0]
    """
    y = np.asarray(y, float)
    t = np.asarray(time_us, np.int64)
    out = np.full(len(y), np.nan)
    w = int(round(window_s * 1e6))
    for a, b in segment_bounds(segment, len(y)):
        ys, ts = y[a:b], t[a:b]
        ok = np.isfinite(ys)
        csum = np.concatenate([[0.0], np.cumsum(np.where(ok, ys, 0.0))])
        cnt = np.concatenate([[0], np.cumsum(ok)])
        lo = np.searchsorted(ts, ts - w, side="left")       # window [t - w, t]
        hi = np.arange(1, b - a + 1)
        k = cnt[hi] - cnt[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[a:b] = np.where(k > 0, (csum[hi] - csum[lo]) / k, np.nan)
    return out
