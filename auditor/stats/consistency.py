"""Consistency statistics: NIS, NEES and their chi-square acceptance bands.

All functions are pure and vectorised. Shapes: ``n`` samples, ``k`` measurement axes.

References
----------
Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
Wiley 2001, sections 5.4 (NEES/NIS tests) and 5.4.2 (time-average and Monte-Carlo bands).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .distributions import binom_sf, chi2_isf, chi2_ppf, chi2_sf


def nis_per_axis(innovation: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Per-axis normalised innovation squared, ``eps_i = nu_i**2 / S_ii``.

    Parameters
    ----------
    innovation : (n, k) array, nu = h(x) - z (the sign does not matter here)
    variance : (n, k) array, the diagonal of the innovation covariance S

    Returns
    -------
    (n, k) array. Each entry is chi-square with 1 degree of freedom, E = 1, when the filter is
    consistent. Non-positive or non-finite variances give NaN.

    >>> nis_per_axis(np.array([[2.0, 1.0]]), np.array([[4.0, 0.25]]))
    array([[1., 4.]])
    """
    innovation = np.asarray(innovation, dtype=float)
    variance = np.asarray(variance, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = innovation**2 / variance
    out[~(variance > 0)] = np.nan
    return out


def nis(innovation: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Normalised innovation squared per sample, ``eps = nu^T S^-1 nu``.

    Only the diagonal of S is logged by PX4 and ArduPilot, so this is the sum of the per-axis
    NIS, ``eps = sum_i nu_i**2 / S_ii``, which ignores cross-covariance. Its expected value is
    still k = dim(z); it is exactly chi-square(k) when the axes are uncorrelated.

    Parameters
    ----------
    innovation, variance : (n, k) or (n,) arrays

    Returns
    -------
    (n,) array, NaN where any axis variance is unusable.

    >>> nis(np.array([[2.0, 1.0]]), np.array([[4.0, 0.25]]))
    array([5.])
    """
    per_axis = nis_per_axis(np.atleast_2d(np.asarray(innovation, float).T).T,
                            np.atleast_2d(np.asarray(variance, float).T).T)
    return per_axis.sum(axis=1)


def dequantised_ratio(ratio: np.ndarray, quantum: float | None) -> np.ndarray:
    """Undo the truncation of a logged square-root test ratio.

    ArduPilot logs ``floor(100 * sqrt(r)) / 100``: a logged value q means sqrt(r) lies in
    [q, q + quantum). Taking sqrt(r) uniform in that interval, ``E[r] = (a^2 + a b + b^2) / 3``
    with a = q, b = q + quantum; without this, every ratio below 1e-4 reads as exactly 0 and the
    NIS is biased low.

    >>> float(dequantised_ratio(np.array([0.0]), 0.01)[0]) * 3e4
    1.0
    """
    r = np.asarray(ratio, dtype=float)
    if not quantum:
        return r
    a = np.sqrt(np.clip(r, 0, None))
    b = a + quantum
    return (a * a + a * b + b * b) / 3.0


def worst_axis_to_chi2_1(max_nis: np.ndarray, axes: int) -> np.ndarray:
    """Map the max over k independent chi-square(1) values to an equivalent chi-square(1) value.

    Only max_i nu_i^2/S_ii is known for a k-axis sensor whose log holds the worst axis (ArduPilot
    magnetometer). Under H0, P(max <= x) = F_1(x)^k, so ``F_1^-1(F_1(m)^k)`` is chi-square(1)
    again and the usual band applies with one degree of freedom. Computed through survival
    functions so large values stay finite.

    >>> from auditor.stats.distributions import chi2_ppf
    >>> median_of_max = chi2_ppf(0.5 ** (1 / 3), 1)                  # median of the max of 3
    >>> round(float(worst_axis_to_chi2_1(np.array([median_of_max]), 3)[0]), 4)  # -> median of chi2(1)
    0.4549
    """
    m = np.clip(np.asarray(max_nis, dtype=float), 0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        sf1 = chi2_sf(m, 1)                                       # P(chi2_1 > m)
        sf_max = -np.expm1(axes * np.log1p(-sf1))                 # 1 - (1 - sf1)^k
        out = chi2_isf(sf_max, 1)
    # far in the tail P(max > m) ~ k P(chi2_1 > m): the equivalent value is m - 2 ln k
    tail = ~np.isfinite(out) & np.isfinite(m)
    out[tail] = m[tail] - 2.0 * np.log(axes)
    out[np.isnan(np.asarray(max_nis, dtype=float))] = np.nan
    return out


@dataclass(frozen=True)
class Band:
    """A two-sided acceptance interval for the mean of a chi-square statistic."""

    low: float
    high: float
    samples: int      # N samples averaged (or M runs for Monte-Carlo NEES)
    dof: int          # k degrees of freedom per sample
    alpha: float      # total two-sided false-alarm probability

    def as_list(self) -> list[float]:
        return [self.low, self.high]


def chi2_band(samples: int, dof: int, alpha: float = 0.05) -> Band:
    """Two-sided band for the mean of N independent chi-square(k) values.

    Under H0 (consistent filter) ``N * mean(eps) ~ chi2(N*k)``, so the mean lies in

        [ chi2_{alpha/2}(N k) / N ,  chi2_{1-alpha/2}(N k) / N ]

    with probability 1 - alpha. This is the time-average NIS test of Bar-Shalom (5.4.2-6).

    >>> b = chi2_band(50, 2); round(b.low, 3), round(b.high, 3)
    (1.484, 2.591)
    """
    if samples < 1 or dof < 1:
        return Band(float("nan"), float("nan"), samples, dof, alpha)
    nk = samples * dof
    return Band(float(chi2_ppf(alpha / 2, nk) / samples),
                float(chi2_ppf(1 - alpha / 2, nk) / samples), samples, dof, alpha)


def nees_band(runs: int, dim: int, alpha: float = 0.05) -> Band:
    """Monte-Carlo NEES band: the mean over M runs of an n-state NEES at one time step.

    ``M * mean(NEES) ~ chi2(M n)``, so the band is ``[chi2_{a/2}(M n)/M, chi2_{1-a/2}(M n)/M]``.

    >>> b = nees_band(50, 4); round(b.low, 3), round(b.high, 3)
    (3.255, 4.821)
    """
    return chi2_band(runs, dim, alpha)


def chi2_median(dof: int) -> float:
    """Median of chi-square(k): the NIS a consistent filter exceeds half of the time.

    >>> round(chi2_median(1), 4), round(chi2_median(2), 4)
    (0.4549, 1.3863)
    """
    return float(chi2_ppf(0.5, dof))


def chi2_gate(dof: int, probability: float = 0.99) -> float:
    """Chi-square gate: the NIS value a consistent sample stays below with ``probability``.

    >>> round(chi2_gate(2, 0.99), 2)
    9.21
    """
    return float(chi2_ppf(probability, dof))


def nees(error: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared with a diagonal covariance.

    ``NEES = e^T P^-1 e = sum_i e_i**2 / P_ii`` where e = estimate - truth. Both autopilots log
    only the diagonal of P, so cross-covariances are ignored. E[NEES] = n for a consistent filter.
    """
    return nis(error, variance)


@dataclass(frozen=True)
class Windows:
    """Non-overlapping windows over a sample sequence."""

    start: np.ndarray   # (w,) index of first sample in each window
    stop: np.ndarray    # (w,) index one past the last sample
    mean: np.ndarray    # (w,) mean statistic in the window

    @property
    def size(self) -> np.ndarray:
        return self.stop - self.start


def windowed_means(values: np.ndarray, window: int, segment_id: np.ndarray | None = None) -> Windows:
    """Means of ``values`` over consecutive, non-overlapping windows of about ``window`` samples.

    Windows never straddle a change of ``segment_id`` (an in-air phase or a data gap). A segment of
    L samples holds ``L // window`` windows whose boundaries are spread evenly, so no sample is
    dropped and every window has between ``window`` and ``2 * window - 1`` samples; a segment
    shorter than ``window`` gives none. Use :func:`window_bands` for each window's own band.

    >>> w = windowed_means(np.arange(12.0), 5); w.start.tolist(), w.stop.tolist(), w.mean.tolist()
    ([0, 6], [6, 12], [2.5, 8.5])
    """
    values = np.asarray(values, dtype=float)
    n = len(values)
    if segment_id is None:
        segment_id = np.zeros(n, dtype=int)
    starts, stops = [], []
    if n:
        bounds = np.flatnonzero(np.diff(segment_id)) + 1
        for a, b in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [n]])):
            count = (b - a) // window
            if count:
                edges = np.linspace(a, b, count + 1).round().astype(int)
                starts.append(edges[:-1])
                stops.append(edges[1:])
    start = np.concatenate(starts).astype(int) if starts else np.zeros(0, int)
    stop = np.concatenate(stops).astype(int) if stops else np.zeros(0, int)
    csum = np.concatenate([[0.0], np.cumsum(values)])
    mean = (csum[stop] - csum[start]) / (stop - start) if len(start) else np.zeros(0)
    return Windows(start, stop, mean)


def window_bands(sizes: np.ndarray, dof: int, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Per-window two-sided bands ``chi2_{a/2}(N_i k)/N_i, chi2_{1-a/2}(N_i k)/N_i`` (vectorised)."""
    sizes = np.asarray(sizes, dtype=float)
    return (chi2_ppf(alpha / 2, sizes * dof) / sizes, chi2_ppf(1 - alpha / 2, sizes * dof) / sizes)


def binomial_excess_pvalue(outside: int, windows: int, rate: float) -> float:
    """P-value that ``outside`` of ``windows`` fall beyond one side of a band by chance.

    Under H0 each window is outside one side with probability ``rate`` (alpha/2 for a
    two-sided band), independently, so the count is Binomial(W, rate) and the p-value is
    ``P(X >= outside) = binom.sf(outside - 1, W, rate)``. Testing this count instead of
    each window controls the family-wise false alarm: a healthy flight with 5 % of its
    windows outside a 95 % band is *expected*, not a finding.

    >>> round(binomial_excess_pvalue(0, 10, 0.025), 3)
    1.0
    """
    if windows <= 0 or outside <= 0:
        return 1.0
    if outside > windows:
        return 0.0
    return float(binom_sf(outside - 1, windows, rate))


