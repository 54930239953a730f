"""Whiteness of normalised innovations: autocorrelation, its band, Ljung-Box, and a shape label.

A consistent Kalman filter produces a *white* innovation sequence: ``nu_t`` is uncorrelated with
every earlier ``nu_s`` (Kalman's orthogonality principle). Normalised by its predicted standard
deviation, ``y_t = nu_t / sqrt(S_t)`` is then white with unit variance, so its sample
autocorrelation ``rho_k`` at lag ``k >= 1`` is approximately ``N(0, 1/N)`` (Bartlett), and the
Ljung-Box statistic is chi-square with ``h`` degrees of freedom.

The *shape* of a non-white autocorrelation says what is wrong:

* a slowly decaying positive tail - an unmodelled bias or drift (the filter's state lags a slowly
  varying error; process noise too small for it);
* an oscillating, sign-changing ACF - an unmodelled periodic dynamic (vibration, a control loop,
  a rotating lever arm);
* a large lag-1 value only - process noise slightly off or a one-step delay.

All functions work per axis on 1-D arrays and are gap-aware: lag products are only formed between
samples of the same contiguous *segment* (an in-air phase without data gaps), never across a gap.

References
----------
.. [1] Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
   Wiley 2001, section 5.4.2 (whiteness test of the innovations).
.. [2] Ljung, G. M., Box, G. E. P., "On a measure of lack of fit in time series models",
   Biometrika 65 (1978) 297-303.
.. [3] statsmodels ``statsmodels.stats.diagnostic.acorr_ljungbox`` (same statistic; not a
   dependency here).
.. [4] Lo, A. W., MacKinlay, A. C., "Stock market prices do not follow random walks: evidence
   from a simple specification test", Review of Financial Studies 1 (1988) 41-66 (the variance
   ratio test, :func:`variance_ratio`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .distributions import chi2_sf

__all__ = ["Whiteness", "VarianceRatio", "autocorrelation", "ljung_box", "max_lag_for_rate", "acf_shape",
           "whiteness", "variance_ratio", "normalised_innovations", "segment_bounds"]


def normalised_innovations(innovation: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """``y = nu / sqrt(S)`` per axis; NaN where the variance is not positive.

    >>> normalised_innovations(np.array([[2.0, -1.0]]), np.array([[4.0, 0.25]]))
    array([[ 1., -2.]])
    """
    nu = np.asarray(innovation, dtype=float)
    s = np.asarray(variance, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = nu / np.sqrt(s)
    out[~(s > 0)] = np.nan
    return out


def segment_bounds(segment: np.ndarray | None, n: int) -> list[tuple[int, int]]:
    """``[(start, stop)]`` index ranges of runs of equal ``segment`` id (all of 0..n if None).

    >>> segment_bounds(np.array([0, 0, 1, 1, 1, 3]), 6)
    [(0, 2), (2, 5), (5, 6)]
    """
    if n == 0:
        return []
    if segment is None:
        return [(0, n)]
    seg = np.asarray(segment)
    cut = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [n]])
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _fast_fft_size(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (sizes pocketfft transforms fastest; numpy has no next_fast_len).

    >>> _fast_fft_size(1000), _fast_fft_size(1025)
    (1000, 1080)
    """
    best = 1 << max(0, int(n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            p = p35
            while p < n:
                p *= 2
            best = min(best, p)
            p35 *= 3
        p5 *= 5
    return best


def autocorrelation(x: np.ndarray, max_lag: int, segment: np.ndarray | None = None,
                    demean: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Sample autocorrelation ``rho_1 .. rho_L`` of one axis, formed within segments only.

    ``rho_k = sum_{t, t+k same segment} x_t x_{t+k} / sum_t x_t**2`` with the mean removed
    (the standard "biased" estimator, denominator N, so ``|rho_k| <= 1`` and its null standard
    error is ``1/sqrt(N)``, Bartlett's formula for white noise).

    Parameters
    ----------
    x : (n,) array, finite values (normalised innovations of one axis)
    max_lag : L, largest lag
    segment : (n,) int array of segment ids, or None for one contiguous segment
    demean : remove the overall mean first (a bias must not read as correlation)

    Returns
    -------
    rho : (L,) autocorrelations at lags 1..L
    pairs : (L,) number of lag-k products that were available (n - k without gaps)

    >>> rho, pairs = autocorrelation(np.array([1.0, -1.0, 1.0, -1.0]), 2)
    >>> rho.round(3).tolist(), pairs.tolist()
    ([-0.75, 0.5], [3, 2])
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    L = int(max(0, max_lag))
    rho = np.full(L, np.nan)
    pairs = np.zeros(L, dtype=int)
    if n < 2 or L == 0:
        return rho, pairs
    if demean:
        x = x - np.mean(x)
    denom = float(np.sum(x * x))
    if denom <= 0:
        return rho, pairs
    # runs of equal id are the segments (as in segment_bounds), even if an id comes back later
    run = np.zeros(n, dtype=np.int64) if segment is None else \
        np.concatenate([[0], np.cumsum(np.asarray(segment)[1:] != np.asarray(segment)[:-1])])
    # Lag-k products within segments only, for all lags at once: put L zeros between segments so
    # no product crosses a gap, then one FFT autocorrelation of the data and of the indicator.
    pos = np.arange(n) + run * L
    size = int(pos[-1]) + 1 + L
    # a circular correlation of length nfft is exact for lags < nfft - size + 1: size + L suffices
    nfft = _fast_fft_size(size + L)
    y = np.zeros(size)
    y[pos] = x
    fy = np.fft.rfft(y, nfft)
    num = np.fft.irfft(fy * np.conj(fy), nfft)[1:L + 1]
    # a segment of m samples holds max(m - k, 0) lag-k pairs
    seg_len = np.diff(np.flatnonzero(np.r_[True, run[1:] != run[:-1], True]))
    pairs = np.clip(seg_len[:, None] - np.arange(1, L + 1)[None, :], 0, None).sum(axis=0)
    ok = pairs > 0
    rho[ok] = num[ok] / denom
    return rho, pairs


def ljung_box(rho: np.ndarray, n: int, pairs: np.ndarray | None = None, model_df: int = 0
              ) -> tuple[float, float]:
    """Ljung-Box portmanteau statistic and p-value over lags 1..h.

    ``Q = N (N + 2) sum_{k=1}^{h} rho_k**2 / (N - k)``, chi-square with ``h - model_df`` degrees
    of freedom for white data; the p-value is ``chi2.sf(Q, h - model_df)`` (tail-accurate), as in
    statsmodels' ``acorr_ljungbox`` [3]_. With gaps, ``N - k`` is replaced by the number of lag-k
    pairs actually formed. Lags with NaN rho are skipped.

    >>> q, p = ljung_box(np.array([0.0, 0.0]), 100); q, p
    (0.0, 1.0)
    >>> q, p = ljung_box(np.array([0.2]), 100); round(q, 3), round(p, 5)
    (4.121, 0.04235)
    """
    rho = np.asarray(rho, dtype=float)
    h = len(rho)
    k = np.arange(1, h + 1)
    denom = np.asarray(pairs, dtype=float) if pairs is not None else (n - k).astype(float)
    ok = np.isfinite(rho) & (denom > 0)
    dof = int(ok.sum()) - int(model_df)
    if dof <= 0 or n < 3:
        return float("nan"), float("nan")
    q = float(n * (n + 2) * np.sum(rho[ok] ** 2 / denom[ok]))
    return q, float(chi2_sf(q, dof))


def max_lag_for_rate(rate_hz: float | None, n: int, horizon_s: float = 3.0, min_lag: int = 5,
                     max_lag: int = 40) -> int:
    """Largest lag worth testing: ``horizon_s`` seconds of samples, within [min_lag, max_lag], <= n/5.

    A filter's correlated errors live on the time scale of its own corrections (a few seconds);
    beyond that the ACF only adds degrees of freedom that dilute the Ljung-Box test.

    >>> max_lag_for_rate(10.0, 1000), max_lag_for_rate(2.0, 1000), max_lag_for_rate(50.0, 1000)
    (30, 6, 40)
    """
    if not rate_hz or not np.isfinite(rate_hz) or rate_hz <= 0:
        lag = min_lag
    else:
        lag = int(round(horizon_s * rate_hz))
    lag = int(np.clip(lag, min_lag, max_lag))
    return int(max(1, min(lag, n // 5)))


def acf_shape(rho: np.ndarray, band: float, min_rho: float = 0.3) -> str:
    """Label the shape of an autocorrelation function.

    Parameters
    ----------
    rho : (L,) autocorrelation at lags 1..L
    band : the 95 % white-noise half-width, ``1.96 / sqrt(N)``
    min_rho : effect size: the largest |rho| must reach this to be anything but "white"

    Returns
    -------
    ``"white"``, ``"lag1"`` (large at lag 1 only), ``"decaying"`` (slowly decaying positive tail),
    ``"oscillating"`` (sign-changing beyond the band) or ``"other"``.

    >>> acf_shape(0.8 ** np.arange(1, 21), 0.06)
    'decaying'
    >>> acf_shape(np.cos(2 * np.pi * np.arange(1, 21) / 8), 0.06)
    'oscillating'
    >>> acf_shape(np.r_[0.5, np.zeros(19)], 0.06)
    'lag1'
    >>> acf_shape(np.full(20, 0.01), 0.06)
    'white'
    """
    rho = np.nan_to_num(np.asarray(rho, dtype=float))
    if not len(rho):
        return "white"
    thr = max(band, 0.0)
    big = np.abs(rho) > max(thr, min_rho)
    if not big.any():
        return "white"
    r1 = rho[0]
    rest = rho[1:]
    # strongly negative somewhere after a positive start, or several sign changes beyond the band
    sig = np.where(np.abs(rho) > thr, np.sign(rho), 0)
    nz = sig[sig != 0]
    changes = int(np.sum(nz[1:] != nz[:-1])) if len(nz) > 1 else 0
    most_neg = float(rho.min())
    if most_neg < -max(thr, 0.5 * min_rho) and changes >= 1 and (rho.max() > max(thr, 0.5 * min_rho)):
        return "oscillating"
    if abs(r1) >= min_rho and (not len(rest) or np.max(np.abs(rest)) < max(thr, 0.4 * abs(r1))):
        return "lag1"
    # slowly decaying positive tail: the first lags are positive and lag 3 still holds a good share
    if r1 > 0 and len(rho) >= 3 and np.all(rho[:3] > thr) and rho[2] >= 0.3 * r1:
        return "decaying"
    if changes >= 2 and most_neg < -thr:
        return "oscillating"
    return "other"


@dataclass(frozen=True)
class Whiteness:
    """Whiteness test of one axis.

    Attributes
    ----------
    rho : (L,) autocorrelation at lags 1..L
    band : 1.96/sqrt(N), the 95 % half-width under whiteness
    breach_fraction : fraction of lags with |rho_k| > band (about 0.05 when white)
    ljung_box : Q statistic over lags 1..L
    p_value : chi2.sf(Q, L)
    shape : :func:`acf_shape` label
    n : samples used; lags : L; rate_hz : sample rate
    notes : what the rate and gaps let this test see (empty when nothing to say)
    """

    rho: np.ndarray
    band: float
    breach_fraction: float
    ljung_box: float
    p_value: float
    shape: str
    n: int
    lags: int
    rate_hz: float | None
    notes: list[str] = field(default_factory=list)

    @property
    def max_abs_rho(self) -> float:
        r = self.rho[np.isfinite(self.rho)]
        return float(np.max(np.abs(r))) if len(r) else 0.0

    def white(self, alpha: float, min_rho: float = 0.3) -> bool:
        """White unless Ljung-Box rejects at ``alpha`` **and** some |rho_k| reaches ``min_rho``."""
        if not np.isfinite(self.p_value):
            return True
        return not (self.p_value < alpha and self.max_abs_rho >= min_rho)


def rate_notes(rate_hz: float | None, decimated: str | None = None, gaps: int = 0) -> list[str]:
    """What the sample rate hides: shown next to a whiteness result so "white" is not over-read.

    >>> rate_notes(2.0)[0].startswith('logged at 2 Hz')
    True
    """
    notes = []
    if rate_hz and rate_hz < 4.0:
        notes.append(f"logged at {rate_hz:g} Hz: lag 1 is {1 / rate_hz:.2g} s, so a one-step delay or a "
                     f"Q mis-tuning at the fusion rate is invisible, and periodic effects faster than "
                     f"{rate_hz / 2:g} Hz alias")
    if decimated:
        notes.append(f"{decimated}: consecutive samples are not consecutive fusions")
    if gaps:
        notes.append(f"{gaps} gap(s) split the data; no lag products were formed across a gap")
    return notes


def whiteness(y: np.ndarray, segment: np.ndarray | None = None, rate_hz: float | None = None,
              max_lag: int | None = None, min_rho: float = 0.3, decimated: str | None = None) -> Whiteness:
    """Whiteness test of one axis of normalised innovations ``y = nu / sqrt(S)``.

    NaNs are dropped (their segment ids with them). The autocorrelation is computed with the mean
    removed and within segments (:func:`autocorrelation`), the Ljung-Box test over lags 1..L with
    ``L = max_lag_for_rate(rate_hz, N)`` unless given.

    >>> w = whiteness(np.random.default_rng(1).normal(size=2000), rate_hz=10.0)
    >>> w.shape, w.white(0.01)
    ('white', True)
    """
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    seg = None if segment is None else np.asarray(segment)[ok]
    y = y[ok]
    n = len(y)
    L = max_lag if max_lag is not None else max_lag_for_rate(rate_hz, n)
    L = int(max(1, min(L, max(1, n // 5))))
    rho, pairs = autocorrelation(y, L, seg)
    band = 1.96 / np.sqrt(max(n, 1))
    fin = np.isfinite(rho)
    breach = float(np.mean(np.abs(rho[fin]) > band)) if fin.any() else 0.0
    q, p = ljung_box(rho, n, pairs)
    gaps = max(0, len(segment_bounds(seg, n)) - 1)
    shape = acf_shape(rho, band, min_rho)
    return Whiteness(rho=rho, band=float(band), breach_fraction=breach, ljung_box=q, p_value=p,
                     shape=shape, n=n, lags=L, rate_hz=rate_hz, notes=rate_notes(rate_hz, decimated, gaps))


@dataclass(frozen=True)
class VarianceRatio:
    """Variance-ratio test of one axis (:func:`variance_ratio`).

    Attributes
    ----------
    vr : variance of sums of ``m`` consecutive samples over ``m`` x the variance of one sample
        (1 for white data; the factor by which the filter under-states its error averaged over
        ``m`` samples)
    m : samples per sum; seconds : ``m`` in seconds (None without a rate)
    dof : degrees of freedom of the scaled chi-square null ``chi2(dof) / dof``
    p_value : one-sided (``vr`` too large) p-value under whiteness
    n : samples used
    """

    vr: float
    m: int
    seconds: float | None
    dof: float
    p_value: float
    n: int


def variance_ratio(y: np.ndarray, m: int, segment: np.ndarray | None = None,
                   rate_hz: float | None = None) -> VarianceRatio:
    """One-sided variance-ratio test of whiteness against a *positive* autocorrelation tail.

    ``VR(m) = 1 + 2 sum_{k=1}^{m-1} (1 - k/m) rho_k`` is the variance of the sum of ``m``
    consecutive normalised innovations over ``m`` times the variance of one (overlapping-sum form
    of Lo and MacKinlay [4]_), i.e. a Bartlett-windowed integrated autocorrelation time. A filter
    whose process noise is too small lags a slowly varying state error, which adds the same small
    positive correlation at every lag: Ljung-Box spreads that over ``L`` squared lags and loses it,
    while ``VR`` adds the lags up, so it is the most powerful of the two against this alternative.
    The sample variance in the denominator makes it insensitive to a mis-sized ``S`` (that is the
    NIS test's job). Lag products are formed within segments only; ``rho_k`` is rescaled to the
    pairs actually formed.

    Under whiteness the ``rho_k`` are independent with variance ``1 / pairs_k`` (Bartlett), so
    ``Var(VR) = 4 sum_k (1 - k/m)^2 / pairs_k`` (without gaps ``2 (2m-1)(m-1) / (3 m N)``, Lo and
    MacKinlay's formula). The null distribution is taken as ``chi2(dof) / dof`` with ``dof = 2 /
    Var(VR)`` (matching mean and variance): ``VR`` is a variance estimate, right-skewed when
    ``N / m`` is small, and the scaled chi-square's right tail is heavier than the normal one, so
    small alphas stay honest.

    >>> rng = np.random.default_rng(3)
    >>> v = variance_ratio(rng.normal(size=4000), 10); bool(0.9 < v.vr < 1.1), bool(v.p_value > 0.01)
    (True, True)
    >>> slow = np.repeat(rng.normal(size=400), 10) * 0.5 + rng.normal(size=4000)  # slow error in white noise
    >>> v = variance_ratio(slow, 10); bool(v.vr > 2.0), bool(v.p_value < 1e-10)
    (True, True)
    """
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    seg = None if segment is None else np.asarray(segment)[ok]
    y = y[ok]
    n = len(y)
    m = int(max(2, min(m, max(2, n // 5))))
    if n < 10:
        return VarianceRatio(float("nan"), m, None, float("nan"), float("nan"), n)
    rho, pairs = autocorrelation(y, m - 1, seg)
    k = np.arange(1, m)
    use = np.isfinite(rho) & (pairs > 0)
    w = 1.0 - k / m
    r = np.where(use, rho * n / np.maximum(pairs, 1), 0.0)      # denominator-N estimator -> per pair
    vr = 1.0 + 2.0 * float(np.sum(w * r))
    var = 4.0 * float(np.sum(np.where(use, w * w / np.maximum(pairs, 1), 0.0)))
    if var <= 0:
        return VarianceRatio(float("nan"), m, None, float("nan"), float("nan"), n)
    dof = 2.0 / var
    p = float(chi2_sf(max(vr, 0.0) * dof, dof))
    return VarianceRatio(vr, m, m / rate_hz if rate_hz else None, dof, p, n)
