"""Bias and drift of innovations: robust location, effective sample size, zero-mean and trend tests.

A consistent filter's innovations have zero mean. A constant sensor offset the filter cannot
absorb (a magnetometer heading bias seen against GNSS-derived yaw, a barometer offset against
GNSS height) shows as a non-zero mean; a slowly growing one (baro drift) as a trend.

Two things make a naive t-test wrong on real innovations:

* they are autocorrelated, so N samples carry less information than N independent ones. The
  variance of the mean of a stationary series is ``sigma^2 / N * (1 + 2 sum_k (1 - k/N) rho_k)``,
  hence the effective sample size ``N_eff = N / (1 + 2 sum_k (1 - k/N) rho_k)`` (Bartlett 1946;
  Bayley and Hammersley 1946), summed over the initial positive sequence of rho (Geyer 1992);
* one glitch burst of large innovations drags a plain mean. The location is therefore a Huber
  M-estimate (iteratively reweighted least squares, tuning constant 1.345 for 95 % efficiency
  at the normal), optionally with per-sample scales sqrt(S_t); Dynamic Covariance Scaling
  weights (Agarwal et al. 2013) are provided for the same purpose.

References
----------
.. [1] Huber, P. J., "Robust estimation of a location parameter", Ann. Math. Stat. 35 (1964).
.. [2] Bayley, G. V., Hammersley, J. M., "The effective number of independent observations in
   an autocorrelated time series", JRSS Suppl. 8 (1946) 184-197.
.. [3] Geyer, C. J., "Practical Markov chain Monte Carlo", Stat. Sci. 7 (1992) 473-483.
.. [4] Agarwal, Tipaldi, Spinello, Stachniss, Burgard, "Robust map optimization using dynamic
   covariance scaling", ICRA 2013.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .distributions import norm_ppf, norm_sf
from .whiteness import autocorrelation

__all__ = ["median", "huber_weights", "scale_floor", "dcs_weights", "huber_location", "effective_sample_size", "BiasTest",
           "zero_mean_test", "TrendTest", "trend_test", "mad_scale"]

HUBER_C = 1.345


def median(x: np.ndarray) -> float:
    """``np.median`` of an array (flattened), NaN if it holds a NaN, without numpy's per-call
    overhead (about 50 us) and its first-call import of ``numpy.ma``: the IRLS loops take
    thousands of medians.

    >>> median(np.array([3.0, 1.0, 2.0])), median(np.array([4.0, 1.0, 2.0, 3.0])), median(np.zeros(0))
    (2.0, 2.5, nan)
    """
    a = np.asarray(x, dtype=float).ravel()
    n = len(a)
    if n == 0 or np.isnan(a).any():
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return float(0.5 * (p[k - 1] + p[k]))


def mad_scale(x: np.ndarray) -> float:
    """Normal-consistent median absolute deviation, ``1.4826 * median|x - median(x)|``.

    >>> round(mad_scale(np.array([-1.0, 0.0, 1.0, 2.0, 100.0])), 4)
    1.4826
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan")
    return float(1.4826 * median(np.abs(x - median(x))))


def scale_floor(r: np.ndarray) -> float:
    """Lower bound of an IRLS scale: 0, unless more than half of the samples are equal.

    Then the MAD is 0 (quantised logging: ArduPilot's centimetre innovations are mostly 0 on a
    quiet SITL flight) and a scale re-estimated from it shrinks towards 0 with every iteration,
    and the standard errors with it. The bound is then a tenth of the normal-consistent mean
    absolute deviation ``1.2533 * mean|r - median(r)|``, which is 0 only when all samples are
    equal. Data without such ties keep the plain robust scale.

    >>> round(scale_floor(np.r_[np.zeros(60), np.ones(40)]), 4), scale_floor(np.arange(10.0))
    (0.0501, 0.0)
    """
    r = np.asarray(r, dtype=float)
    r = r[np.isfinite(r)]
    if not len(r):
        return 0.0
    med = median(r)
    if np.mean(r == med) <= 0.5:
        return 0.0
    return float(0.1 * np.sqrt(np.pi / 2) * np.mean(np.abs(r - med)))


def huber_weights(r: np.ndarray, c: float = HUBER_C) -> np.ndarray:
    """IRLS weights of the Huber loss for standardised residuals r: ``min(1, c / |r|)``.

    >>> huber_weights(np.array([0.5, -2.69, 13.45])).round(3).tolist()
    [1.0, 0.5, 0.1]
    """
    a = np.abs(np.asarray(r, dtype=float))
    with np.errstate(divide="ignore"):
        return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def dcs_weights(chi2: np.ndarray, phi: float = 1.0) -> np.ndarray:
    """Dynamic Covariance Scaling weights ``s^2`` with ``s = min(1, 2 phi / (phi + chi2))``.

    ``chi2`` is the squared standardised residual (a NIS). Samples with ``chi2 <= phi`` keep full
    weight; a burst at NIS 100 keeps about 4e-4 of it.

    >>> dcs_weights(np.array([0.5, 1.0, 3.0, 99.0])).round(4).tolist()
    [1.0, 1.0, 0.25, 0.0004]
    """
    c2 = np.asarray(chi2, dtype=float)
    s = np.minimum(1.0, 2 * phi / (phi + c2))
    return s * s


def huber_location(x: np.ndarray, scale: np.ndarray | float | None = None, c: float = HUBER_C,
                   max_iter: int = 50, tol: float = 1e-6) -> tuple[float, float, np.ndarray]:
    """Huber M-estimate of location by IRLS.

    Minimises ``sum_t rho_H((x_t - mu) / (sigma * s_t))`` where ``s_t`` are known per-sample scales
    (``sqrt(S_t)`` for raw innovations; 1 for normalised ones) and ``sigma`` is a common robust
    scale (MAD of the standardised data, re-estimated each iteration from the MAD about mu).

    Returns
    -------
    mu : location (units of x)
    sigma : common scale multiplier (about 1 for consistent normalised innovations)
    w : (n,) final Huber weights (1 = full weight; a glitch gets c/|r|)

    >>> x = np.r_[np.zeros(95), np.full(5, 50.0)] + np.tile([-1.0, 1.0], 50)  # 5 % glitches at 50
    >>> round(float(np.mean(x)), 2), round(huber_location(x)[0], 2)              # mean vs Huber
    (2.5, 0.2)
    """
    x = np.asarray(x, dtype=float)
    s = np.ones_like(x) if scale is None else np.broadcast_to(np.asarray(scale, float), x.shape)
    ok = np.isfinite(x) & np.isfinite(s) & (s > 0)
    x, s = x[ok], s[ok]
    if not len(x):
        return float("nan"), float("nan"), np.zeros(0)
    mu = float(median(x))
    floor = scale_floor(x / s)
    sigma = max(mad_scale(x / s), floor) or 1.0
    if not np.isfinite(sigma) or sigma <= 0:
        sigma = float(np.std(x / s)) or 1.0
    w = np.ones_like(x)
    s_typ = float(median(s))
    for _ in range(max_iter):
        r = (x - mu) / (sigma * s)
        w = huber_weights(r, c)
        ww = w / s**2
        new = float(np.sum(ww * x) / np.sum(ww))
        sig = max(mad_scale((x - new) / s), floor)
        if np.isfinite(sig) and sig > 0:
            sigma = sig
        # converged when the location moves by less than tol of the data's scale
        if abs(new - mu) <= tol * sigma * s_typ:
            mu = new
            break
        mu = new
    full = np.zeros(ok.shape)
    full[ok] = w
    return mu, sigma, full


def effective_sample_size(x: np.ndarray, segment: np.ndarray | None = None, max_lag: int | None = None
                          ) -> tuple[float, np.ndarray]:
    """``N_eff = N / (1 + 2 sum_k (1 - k/N) rho_k)`` over the initial positive run of rho.

    The sum stops at the first lag whose autocorrelation is not positive (Geyer's initial positive
    sequence), so white noise gives ``N_eff ~ N`` and an AR(1) with coefficient phi gives about
    ``N (1 - phi) / (1 + phi)``. Clipped to [1, N].

    Returns ``(N_eff, rho)``.

    >>> rng = np.random.default_rng(0); e = rng.normal(size=20000); x = np.zeros_like(e)
    >>> for t in range(1, len(e)): x[t] = 0.8 * x[t - 1] + e[t]
    >>> n_eff, _ = effective_sample_size(x); 0.08 < n_eff / len(x) < 0.14   # (1-0.8)/(1+0.8) = 0.111
    True
    """
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    seg = None if segment is None else np.asarray(segment)[ok]
    x = x[ok]
    n = len(x)
    if n < 4:
        return float(n), np.zeros(0)
    L = max_lag if max_lag is not None else int(min(max(10, 2 * np.sqrt(n)), n // 4, 400))
    # robust: clip huge values so one burst does not set the correlation structure
    sc = mad_scale(x) or np.std(x) or 1.0
    xc = np.clip(x - median(x), -4 * sc, 4 * sc)
    rho, _ = autocorrelation(xc, L, seg)
    rho = np.nan_to_num(rho)
    nonpos = np.flatnonzero(rho <= 0)
    m = int(nonpos[0]) if len(nonpos) else len(rho)
    k = np.arange(1, m + 1)
    factor = 1 + 2 * float(np.sum((1 - k / n) * rho[:m]))
    return float(np.clip(n / max(factor, 1e-9), 1.0, n)), rho


@dataclass(frozen=True)
class BiasTest:
    """Zero-mean test of one axis.

    Attributes
    ----------
    mean : robust (Huber) location in the units of the innovation
    interval : (low, high) two-sided confidence interval of the mean at ``1 - alpha``
    mean_sigma : the location in units of the typical innovation standard deviation sqrt(S)
    stderr : standard error of the mean (inflated for autocorrelation via N_eff)
    n, n_eff : samples and effective samples
    p_value : two-sided p-value of mean = 0 (normal approximation with N_eff)
    downweighted : fraction of samples with Huber weight < 1/2 (glitches)
    """

    mean: float
    interval: tuple[float, float]
    mean_sigma: float
    stderr: float
    n: int
    n_eff: float
    p_value: float
    downweighted: float

    def biased(self, alpha: float, min_sigma: float = 0.3) -> bool:
        """Significant at ``alpha`` **and** at least ``min_sigma`` typical standard deviations."""
        return bool(self.p_value < alpha and abs(self.mean_sigma) >= min_sigma)


def zero_mean_test(nu: np.ndarray, variance: np.ndarray | None = None, segment: np.ndarray | None = None,
                   alpha: float = 0.05, c: float = HUBER_C) -> BiasTest:
    """Robust zero-mean test of one axis of innovations, with an autocorrelation-aware error.

    ``mu`` is the Huber location of ``nu`` with per-sample scales ``sqrt(S_t)`` (so samples the
    filter expected to be noisier weigh less), ``sigma`` the robust scale multiplier. The standard
    error is ``sigma / sqrt(sum_t w_t / S_t) * sqrt(N / N_eff)`` with N_eff from the normalised,
    de-meaned innovations (:func:`effective_sample_size`). The p-value is
    ``2 * norm.sf(|mu| / se)``.

    >>> rng = np.random.default_rng(3)
    >>> t = zero_mean_test(rng.normal(size=5000)); t.p_value > 0.01, abs(t.mean) < 0.05
    (True, True)
    >>> t = zero_mean_test(rng.normal(size=5000) + 0.5); t.biased(0.01), round(t.mean, 1)
    (True, 0.5)
    """
    nu = np.asarray(nu, dtype=float)
    S = np.ones_like(nu) if variance is None else np.asarray(variance, dtype=float)
    ok = np.isfinite(nu) & np.isfinite(S) & (S > 0)
    seg = None if segment is None else np.asarray(segment)[ok]
    nu, S = nu[ok], S[ok]
    n = len(nu)
    if n < 5:
        nan = float("nan")
        return BiasTest(nan, (nan, nan), nan, nan, n, float(n), nan, nan)
    sd = np.sqrt(S)
    mu, sigma, w = huber_location(nu, sd, c)
    y = (nu - mu) / sd
    n_eff, _ = effective_sample_size(y, seg)
    info = float(np.sum(w / S))
    se = sigma / np.sqrt(info) * np.sqrt(n / n_eff)
    z = norm_ppf(1 - alpha / 2)
    p = float(2 * norm_sf(abs(mu) / se)) if se > 0 else float("nan")
    typical = float(np.sqrt(median(S)))
    return BiasTest(mean=float(mu), interval=(float(mu - z * se), float(mu + z * se)),
                    mean_sigma=float(mu / typical) if typical > 0 else float("nan"), stderr=float(se),
                    n=n, n_eff=float(n_eff), p_value=p, downweighted=float(np.mean(w < 0.5)))


@dataclass(frozen=True)
class TrendTest:
    """Linear trend of one axis: ``nu_t = a + b t``, robustly fitted.

    Attributes
    ----------
    slope : b in units per second; interval its confidence interval
    change_sigma : the fitted change over the span, ``b * (t_end - t_start)``, in units of the
        typical sqrt(S)
    p_value : two-sided p-value of b = 0, with an N_eff-inflated standard error
    span_s : time span of the data
    """

    slope: float
    interval: tuple[float, float]
    change_sigma: float
    p_value: float
    span_s: float
    n_eff: float

    def drifting(self, alpha: float, min_change_sigma: float = 1.0) -> bool:
        return bool(self.p_value < alpha and abs(self.change_sigma) >= min_change_sigma)


def huber_regression(y: np.ndarray, X: np.ndarray, scale: np.ndarray | None = None, c: float = HUBER_C,
                     max_iter: int = 50, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Huber M-estimate of ``y = X beta`` by IRLS with per-sample scales.

    Returns ``(beta, cov, sigma, w)``: coefficients, their covariance
    ``sigma^2 (X^T W X)^-1`` (W = Huber weights / scale^2; not yet inflated for autocorrelation),
    the robust residual scale and the weights.

    >>> X = np.column_stack([np.ones(200), np.linspace(0, 1, 200)])
    >>> y = X @ [1.0, 2.0] + np.tile([0.01, -0.01], 100); y[:5] += 100
    >>> np.round(huber_regression(y, X)[0], 2).tolist()
    [1.0, 2.0]
    """
    y = np.asarray(y, dtype=float)
    X = np.asarray(X, dtype=float)
    s = np.ones_like(y) if scale is None else np.asarray(scale, dtype=float)
    p = X.shape[1]
    beta = np.linalg.lstsq(X / s[:, None], y / s, rcond=None)[0]
    floor = scale_floor(y / s)  # ties are in the data (quantised values), not in LS residuals
    sigma = max(mad_scale((y - X @ beta) / s), floor) or 1.0
    w = np.ones_like(y)
    for _ in range(max_iter):
        r = (y - X @ beta) / (s * sigma)
        w = huber_weights(r, c)
        ww = w / s**2
        A = X.T @ (X * ww[:, None])
        try:
            new = np.linalg.solve(A + 1e-12 * np.eye(p), X.T @ (ww * y))
        except np.linalg.LinAlgError:
            break
        sig = max(mad_scale((y - X @ new) / s), floor)
        if np.isfinite(sig) and sig > 0:
            sigma = sig
        # converged when no fitted value moves by more than tol of the residual scale
        done = float(np.max(np.abs(X @ (new - beta)) / s)) <= tol * sigma
        beta = new
        if done:
            break
    ww = w / s**2
    A = X.T @ (X * ww[:, None])
    try:
        cov = sigma**2 * np.linalg.inv(A)
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.nan)
    return beta, cov, float(sigma), w


def trend_test(time_s: np.ndarray, nu: np.ndarray, variance: np.ndarray | None = None,
               segment: np.ndarray | None = None, alpha: float = 0.05) -> TrendTest:
    """Robust linear trend of one axis of innovations with an autocorrelation-aware error.

    The slope's standard error is inflated by ``sqrt(N / N_eff)`` with N_eff computed from the
    normalised residuals of the fit (so the drift itself does not count as correlation).

    >>> t = np.arange(3000) * 0.1; rng = np.random.default_rng(0)
    >>> tt = trend_test(t, rng.normal(size=3000) + 0.01 * t); tt.drifting(0.01), round(tt.slope, 2)
    (True, 0.01)
    """
    t = np.asarray(time_s, dtype=float)
    nu = np.asarray(nu, dtype=float)
    S = np.ones_like(nu) if variance is None else np.asarray(variance, dtype=float)
    ok = np.isfinite(t) & np.isfinite(nu) & np.isfinite(S) & (S > 0)
    seg = None if segment is None else np.asarray(segment)[ok]
    t, nu, S = t[ok], nu[ok], S[ok]
    n = len(t)
    nan = float("nan")
    if n < 10 or np.ptp(t) <= 0:
        return TrendTest(nan, (nan, nan), nan, nan, 0.0, float(n))
    tc = t - t.mean()
    X = np.column_stack([np.ones(n), tc])
    sd = np.sqrt(S)
    beta, cov, sigma, w = huber_regression(nu, X, sd)
    resid = (nu - X @ beta) / sd
    n_eff, _ = effective_sample_size(resid, seg)
    se = float(np.sqrt(cov[1, 1] * n / n_eff)) if np.isfinite(cov[1, 1]) else nan
    z = norm_ppf(1 - alpha / 2)
    b = float(beta[1])
    span = float(np.ptp(t))
    typical = float(np.sqrt(median(S)))
    p = float(2 * norm_sf(abs(b) / se)) if se and se > 0 else nan
    return TrendTest(slope=b, interval=(b - z * se, b + z * se),
                     change_sigma=b * span / typical if typical > 0 else nan, p_value=p, span_s=span,
                     n_eff=float(n_eff))
