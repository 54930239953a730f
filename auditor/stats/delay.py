"""Motion-correlated innovations: time delays and antenna lever arms.

An uncompensated sensor delay ``tau`` (the measurement is older than the filter believes) makes
the innovation grow with motion: for GNSS velocity ``z(t) = v(t - tau) + n``, so
``nu(t) = v_hat(t) - z(t) ~ tau * a(t)``; for position ``nu ~ tau * v(t)``; for heading
``nu ~ tau * yaw_rate(t)``.

*Why the naive slope is biased.* Regressing ``nu`` on ``a`` gives ``tau`` only for an open-loop
predictor. A running IMU-aided filter corrects its state towards the late measurements, so its
own estimate is itself partly late and the innovation shrinks: the slope under-states the lag
(typically by a third to a half at GNSS rates). The same absorption biases an alignment of the
observations with the filter's *corrected* velocity history.

*The estimator used here.* :func:`estimate_delay` aligns the observation ``z(t)`` with a
reference ``r(t - tau)`` over candidate shifts and picks the shift minimising the residual
``sum_t (HP[z](t) - HP[r](t - tau))**2``, where ``HP`` removes a centred moving average (a
high-pass filter) from both series. Because HP is linear and time-invariant, it commutes with the
shift, so the minimum sits at the true delay whenever ``r`` equals the true signal plus a slowly
varying error (IMU drift, a bias): the reference must carry the fast part of the motion at the
right time. The best reference is the IMU-propagated one - the output predictor's acceleration
integrated (PX4 ``vehicle_local_position.ax..az``), which contains no measurement corrections at
all; the filter's velocity history is the fallback (it is biased low by the fraction of the lag
the filter absorbed, reported in the result). The spread ``sd_s`` is that of nonlinear least
squares: ``2 sigma^2 / H`` from the cost's curvature ``H`` at the minimum and the residual
variance, inflated by ``N / N_eff`` (:func:`_model_sd`); a block bootstrap of the residual
curves (blocks of ``block_s`` seconds) with a parabolic refinement of each minimum, and a
jackknife, give ``sd_resampled_s`` and the percentile ``interval_s``.

Lever arm: an antenna at body offset ``r`` not told to the filter adds ``R_nb (omega x r)`` to the
observed velocity and ``R_nb r`` to the observed position. For yaw-dominated rotation the
velocity innovation is ``nu_N = w_z (r_x sin psi + r_y cos psi)``,
``nu_E = w_z (r_y sin psi - r_x cos psi)``: linear in ``(r_x, r_y)`` with known regressors, fitted
robustly by :func:`lever_arm_fit` (with acceleration as a nuisance regressor so a delay does not
leak into the lever arm).

References
----------
.. [1] ArduPilot ``pymavlink/tools/mavgpslag.py`` (IMU-integrated velocity against GPS velocity
   over candidate lags).
.. [2] Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
   Wiley 2001, section 5.4 (innovation whiteness under model mismatch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from .bias import effective_sample_size, huber_regression
from .distributions import chi2_sf, norm_ppf
from .whiteness import segment_bounds

__all__ = ["DelayEstimate", "estimate_delay", "highpass", "integrate", "MotionFit", "motion_regression",
           "LeverArmFit", "lever_arm_fit", "unwrap_angle"]


def unwrap_angle(a: np.ndarray) -> np.ndarray:
    """``np.unwrap`` that passes NaNs through."""
    a = np.asarray(a, dtype=float)
    out = np.full_like(a, np.nan)
    ok = np.isfinite(a)
    out[ok] = np.unwrap(a[ok])
    return out


def integrate(t_s: np.ndarray, x: np.ndarray, segment: np.ndarray | None = None) -> np.ndarray:
    """Trapezoidal running integral of ``x`` over ``t_s``, restarting at zero at each segment.

    >>> integrate(np.array([0.0, 1.0, 2.0]), np.array([[1.0], [1.0], [3.0]])).ravel().tolist()
    [0.0, 1.0, 3.0]
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    x2 = x.reshape(len(x), -1)
    out = np.zeros_like(x2)
    for a, b in segment_bounds(segment, len(t)):
        dt = np.diff(t[a:b])[:, None]
        inc = 0.5 * (x2[a + 1:b] + x2[a:b - 1]) * dt
        inc = np.nan_to_num(inc)
        out[a + 1:b] = np.cumsum(inc, axis=0)
    return out.reshape(x.shape)


def highpass(t_s: np.ndarray, x: np.ndarray, window_s: float, segment: np.ndarray | None = None) -> np.ndarray:
    """Remove a centred moving average of width ``window_s`` (computed within segments).

    Works on irregular sample times (the average is over samples within +-window/2 of each
    sample). ``x`` is (n,) or (n, k). NaNs propagate only to their own samples.

    >>> t = np.arange(100) * 0.1
    >>> float(np.abs(highpass(t, np.full(100, 5.0), 2.0)).max())
    0.0
    """
    return _Highpass(t_s, window_s, segment)(x)


class _Highpass:
    """:func:`highpass` with the window bounds found once for a time base.

    The delay search high-passes hundreds of shifted copies of the reference on the same
    observation times; the searchsorted bounds depend only on the times, so they are shared, and
    so are the window counts for inputs without NaN (the common case).
    """

    def __init__(self, t_s: np.ndarray, window_s: float, segment: np.ndarray | None = None):
        t = np.asarray(t_s, dtype=float)
        half = window_s / 2
        lo = np.zeros(len(t), dtype=np.int64)
        hi = np.zeros(len(t), dtype=np.int64)
        for a, b in segment_bounds(segment, len(t)):
            ts = t[a:b]
            eps = 1e-9 * (1.0 + float(np.max(np.abs(ts)))) if len(ts) else 0.0   # symmetric despite rounding
            # global indices into one cumulative sum; differences within a segment never cross it
            lo[a:b] = a + np.searchsorted(ts, ts - half - eps, side="left")
            hi[a:b] = a + np.searchsorted(ts, ts + half + eps, side="right")
        self.lo, self.hi = lo, hi
        self.count = (hi - lo).astype(float)[:, None]

    rows = None  # set by :meth:`at`: the output is for these rows of the input only

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        x2 = x.reshape(len(x), -1)
        ok = np.isfinite(x2)
        full = bool(ok.all())
        c = np.zeros((len(x2) + 1, x2.shape[1]))
        np.cumsum(x2 if full else np.where(ok, x2, 0.0), axis=0, out=c[1:])
        if full:
            count = self.count
        else:
            cn = np.zeros((len(x2) + 1, x2.shape[1]))
            np.cumsum(ok, axis=0, out=cn[1:])
            count = cn[self.hi] - cn[self.lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (c[self.hi] - c[self.lo]) / count
        if self.rows is not None:
            return (x2[self.rows] - mean).reshape((len(self.rows),) + x.shape[1:])
        return (x2 - mean).reshape(x.shape)

    def at(self, rows: np.ndarray) -> tuple[np.ndarray, "_Highpass"]:
        """(samples needed, high-pass) for the output at ``rows`` only.

        The moving average of a row reads only its own window, so the input is needed only on the
        union of the rows' windows: ``hp_rows(x[needed])`` equals ``hp(x)[rows]``.
        """
        n = len(self.lo)
        d = np.bincount(self.lo[rows], minlength=n + 1) - np.bincount(self.hi[rows], minlength=n + 1)
        need = np.cumsum(d)[:n] > 0
        need[rows] = True
        idx = np.flatnonzero(need)
        pos = np.cumsum(need) - 1
        sub = _Highpass.__new__(_Highpass)
        sub.lo, sub.hi = pos[self.lo[rows]], pos[self.hi[rows] - 1] + 1
        sub.count = self.count[rows]
        sub.rows = pos[rows]
        return idx, sub


@dataclass(frozen=True)
class DelayEstimate:
    """Result of :func:`estimate_delay`.

    Attributes
    ----------
    delay_s : estimated extra delay of the observation relative to the reference (positive: the
        measurement is older than the filter assumed); NaN when not estimable
    interval_s : (low, high) bootstrap confidence interval
    taus_s : (m,) candidate shifts; cost : (m,) residual sum of squares per shift (normalised to 1
        at the zero shift)
    improvement : 1 - cost(best) / cost(0): the share of the zero-shift residual the shift explains
    n : observation samples used; blocks : bootstrap blocks
    at_edge : the minimum is at the end of the searched range (the true delay may be larger)
    reference : what the observation was aligned with
    notes : limits (rate, range)
    sd_s, dof : standard deviation of the delay from the cost curvature and the residual noise
        (:func:`_model_sd`) and its degrees of freedom (effective residual samples); the
        resampling spread where that is not available
    sd_resampled_s : max(block-bootstrap, delete-a-group jackknife) spread, ``blocks - 1`` dof
    coef, coef_sd : nuisance coefficients at the best shift and their bootstrap spread
    coef_ls_sd : their least-squares spread at the best shift, ``sqrt(diag(sigma^2 (F^T W F)^-1))``
        with ``sigma^2`` the weighted residual variance inflated by ``N / N_eff`` (as for ``sd_s``;
        the delay held at its estimate): the block bootstrap over-states it where a few turns carry
        the information (simulated lever arm: 2-5x the least-squares spread)
    """

    delay_s: float
    interval_s: tuple[float, float]
    taus_s: np.ndarray
    cost: np.ndarray
    improvement: float
    n: int
    blocks: int
    at_edge: bool
    reference: str = ""
    notes: list[str] = field(default_factory=list)
    sd_s: float = float("nan")
    coef: np.ndarray | None = None
    coef_sd: np.ndarray | None = None
    dof: float = float("nan")
    sd_resampled_s: float = float("nan")
    coef_ls_sd: np.ndarray | None = None

    @property
    def significant(self) -> bool:
        """The interval excludes zero."""
        lo, hi = self.interval_s
        return bool(np.isfinite(lo) and np.isfinite(hi) and (lo > 0 or hi < 0))


def _parabola_mins(taus, cost):
    """Sub-grid minimum of each row of ``cost`` (r, T): a parabola through the three points
    around the row's argmin (the grid point itself at the edges or where the curve is not
    convex). Returns (minima (r,), argmin indices (r,))."""
    i = np.argmin(cost, axis=1)
    r = np.arange(len(i))
    ii = np.clip(i, 1, len(taus) - 2)
    y0, y1, y2 = cost[r, ii - 1], cost[r, ii], cost[r, ii + 1]
    den = y0 - 2 * y1 + y2
    out = taus[i].astype(float)
    good = (i > 0) & (i < len(taus) - 1) & np.isfinite(den) & (den > 0)
    h = taus[ii + 1] - taus[ii]
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = taus[ii] + 0.5 * h * (y0 - y2) / den
    out[good] = ref[good]
    return out, i


def _model_sd(taus, total, best, t_need, t_ref, ref, hz, w, hp_rows, seg, F, beta, half=3):
    """Standard deviation of the delay from the curvature of the residual and the noise level.

    Nonlinear least squares: near its minimum the cost is ``Q(tau) ~ Q0 + H (tau - best)^2 / 2``
    with ``H = 2 sum w g^2`` (``g`` the residual's sensitivity to the shift, the nuisance
    projected out: ``Q`` is the profile over it), so ``var = 2 sigma^2 / H`` where ``sigma^2``
    is the weighted residual variance, inflated by ``N / N_eff`` of the residuals (autocorrelated
    residuals carry fewer independent samples). ``H`` comes from a quadratic fitted to the cost
    over ``+-half`` grid points around the minimum.

    Why not the spread over blocks: a delay is seen only while the vehicle manoeuvres, so on a
    short flight a few blocks (the turns) hold most of the information. Resampling blocks then
    estimates the spread from a handful of values (few degrees of freedom), and a cluster-robust
    sandwich is biased low by those blocks' leverage (simulated heading: half the true spread).
    The noise level, in contrast, is estimated from every sample.

    Returns (sd, dof, noise): ``noise`` is the inflated residual variance ``sigma^2 N / N_eff``
    (the nuisance coefficients' covariance is ``noise (F^T W F)^-1``).
    """
    T = len(taus)
    j = int(np.clip(np.argmin(np.abs(taus - best)), half, T - 1 - half))
    idx = np.arange(j - half, j + half + 1)
    x = taus[idx] - best
    h = float((np.linalg.pinv(np.column_stack([np.ones_like(x), x, 0.5 * x * x])) @ total[idx])[2])
    nan = float("nan")
    k = hz.shape[1]
    sh = np.column_stack([np.interp(t_need - best, t_ref, ref[:, a], left=np.nan, right=np.nan) for a in range(k)])
    e = hz - hp_rows(sh)
    p = 0
    if F is not None and beta is not None:
        e = e - np.einsum("nkp,p->nk", F, beta)
        p = len(beta)
    u = np.sqrt(w) * e
    ok = np.all(np.isfinite(u), axis=1)
    m = int(ok.sum()) * k
    if m <= p + 2:
        return nan, nan, nan
    sigma2 = float(np.sum(u[ok] ** 2)) / (m - p - 1)
    n_eff = [max(effective_sample_size(u[ok, a], seg[ok])[0], 1.0) for a in range(k)]
    infl = float(np.mean([ok.sum() / n for n in n_eff]))
    dof = float(max(1.0, sum(n_eff) - p - 1))
    sd = float(np.sqrt(2 * sigma2 / h * infl)) if h > 0 else nan
    return sd, (dof if h > 0 else nan), sigma2 * infl


def estimate_delay(t_obs: np.ndarray, z: np.ndarray, t_ref: np.ndarray, ref: np.ndarray, *,
                   max_shift_s: float = 0.5, step_s: float = 0.005, highpass_s: float | None = 4.0,
                   segment: np.ndarray | None = None, weights: np.ndarray | None = None,
                   block_s: float = 10.0, bootstrap: int = 400, alpha: float = 0.05,
                   seed: int = 0, reference: str = "", nuisance: np.ndarray | None = None) -> DelayEstimate:
    """Delay of observations ``z`` relative to a reference signal ``ref`` by time alignment.

    Parameters
    ----------
    t_obs : (n,) s, observation (sample) times as the filter assigned them
    z : (n, k) observations (or predicted - innovation)
    t_ref : (m,) s, increasing; ref : (m, k) reference at its own (denser) times
    max_shift_s, step_s : candidate shifts ``tau`` in [-max_shift, +max_shift]
    highpass_s : width of the moving average removed from both series (None: raw)
    segment : (n,) segment ids of the observations (no moving average across a gap)
    weights : (n, k) per-sample weights (e.g. 1/S, zero for glitches); default 1
    block_s, bootstrap, alpha : block-bootstrap interval settings
    nuisance : (n, k, p) optional regressors fitted jointly at every shift (weighted least squares
        on the high-passed residual), e.g. the lever-arm signature; their coefficients at the best
        shift and bootstrap intervals are returned (``coef``, ``coef_interval``)

    Returns
    -------
    DelayEstimate. The cost at shift ``tau`` is ``sum_t w_t |HP[z](t) - HP[r_tau](t)|^2`` where
    ``r_tau(t) = ref(t - tau)``; positive ``tau`` means the observation lags the reference.

    >>> t = np.arange(0, 120, 0.01); v = np.column_stack([np.sin(0.9 * t) + np.sin(2.3 * t)])
    >>> tz = t[::20]; zz = np.column_stack([np.sin(0.9 * (tz - .12)) + np.sin(2.3 * (tz - .12))])
    >>> round(estimate_delay(tz, zz, t, v).delay_s, 3)
    0.12
    """
    t_obs = np.asarray(t_obs, dtype=float)
    z = np.asarray(z, dtype=float).reshape(len(t_obs), -1)
    t_ref = np.asarray(t_ref, dtype=float)
    ref = np.asarray(ref, dtype=float).reshape(len(t_ref), -1)
    k = z.shape[1]
    w = np.ones_like(z) if weights is None else np.asarray(weights, float).reshape(z.shape)
    taus = np.arange(-max_shift_s, max_shift_s + step_s / 2, step_s)
    nan = float("nan")
    fail = DelayEstimate(nan, (nan, nan), taus, np.full(len(taus), np.nan), nan, 0, 0, False, reference)
    okr = np.all(np.isfinite(ref), axis=1) & np.isfinite(t_ref)
    t_ref, ref = t_ref[okr], ref[okr]
    if len(t_ref) < 10 or len(t_obs) < 20:
        return fail
    if not (np.all(np.diff(t_obs) > 0) and np.all(np.diff(t_ref) > 0)):
        # time that repeats or runs backwards has no delay (parsers.timebase keeps log series
        # strictly increasing; this guards every other caller)
        return fail
    seg = np.zeros(len(t_obs), int) if segment is None else np.asarray(segment)
    hp = _Highpass(t_obs, highpass_s, seg) if highpass_s else (lambda x: x)
    hz = hp(z)
    # blocks for the bootstrap: within segments, block_s long
    blk = np.zeros(len(t_obs), dtype=int)
    nb = 0
    for a, b in segment_bounds(seg, len(t_obs)):
        rel = np.floor((t_obs[a:b] - t_obs[a]) / block_s).astype(int)
        blk[a:b] = nb + rel
        nb += int(rel.max()) + 1 if b > a else 0
    T = len(taus)
    # r(t - tau) is defined where t - tau lies in the reference's span: for every tau, or the
    # sample is dropped (the same samples enter every shift's residual)
    valid = (t_obs - taus[-1] >= t_ref[0]) & (t_obs - taus[0] <= t_ref[-1])
    F = None
    if nuisance is not None:
        F = np.asarray(nuisance, float).reshape(len(t_obs), k, -1)
        F = np.stack([hp(F[:, :, q]) for q in range(F.shape[2])], axis=2)
        valid &= np.all(np.isfinite(F), axis=(1, 2))
    valid &= np.all(np.isfinite(hz), axis=1) & np.all(np.isfinite(w), axis=1)
    if valid.sum() < 20:
        return fail
    rows = np.flatnonzero(valid)
    used = np.bincount(blk[rows], minlength=nb) > 0
    bv = (np.cumsum(used) - 1)[blk[rows]]
    nb = int(used.sum())
    # per-block sums by np.add.reduceat over the rows sorted by block
    order = np.argsort(bv, kind="stable")
    rows, bv = rows[order], bv[order]
    starts = np.flatnonzero(np.r_[True, bv[1:] != bv[:-1]])
    pq = 0 if F is None else F.shape[2]
    e2_b = np.zeros((nb, T))
    c_b = np.zeros((nb, T, pq))
    A_b = np.zeros((nb, pq, pq))
    wv, hzv = w[rows], hz[rows]
    if F is not None:
        Fv = F[rows]
        wF = wv[:, :, None] * Fv                                          # (n, k, p)
        A_b = np.add.reduceat(np.einsum("nkp,nkq->npq", wF, Fv), starts, axis=0)
    # the shifted reference is needed only inside the used rows' high-pass windows
    if highpass_s:
        need, hp_rows = hp.at(rows)
    else:
        need, hp_rows = rows, (lambda x: x)
    t_need = t_obs[need]
    n = len(need)
    per = max(1, min(T, (1 << 18) // max(1, n * k)))  # shifts per batch: ~2 MB work arrays
    for j0 in range(0, T, per):
        tb = taus[j0:j0 + per]
        q = (t_need[None, :] - tb[:, None]).ravel()     # shift-major: each row's queries are sorted
        shifted = np.empty((n, len(tb), k))
        for a in range(k):
            shifted[:, :, a] = np.interp(q, t_ref, ref[:, a], left=np.nan, right=np.nan).reshape(len(tb), n).T
        e = hzv[:, None, :] - hp_rows(shifted.reshape(n, -1)).reshape(len(rows), len(tb), k)
        e2_b[:, j0:j0 + len(tb)] = np.add.reduceat(np.sum(wv[:, None, :] * e * e, axis=2), starts, axis=0)
        if F is not None:
            c_b[:, j0:j0 + len(tb)] = np.add.reduceat(np.matmul(e, wF), starts, axis=0)  # (n, b, p)

    def curves(wb):
        """Residual curves (r, T) for block weights wb (r, nb), and the nuisance fit (r, T, p)."""
        e2 = wb @ e2_b
        if F is None:
            return e2, None
        A = np.einsum("rb,bpq->rpq", wb, A_b) + 1e-12 * np.eye(pq)
        c = np.einsum("rb,btp->rtp", wb, c_b)
        try:
            beta = np.linalg.solve(A[:, None], c[..., None])[..., 0]      # (r, T, p)
        except np.linalg.LinAlgError:
            return e2, None
        return e2 - np.einsum("rtp,rtp->rt", beta, c), beta

    total, beta_all = curves(np.ones((1, nb)))
    best_all, i_all = _parabola_mins(taus, total)
    total, best, i = total[0], float(best_all[0]), int(i_all[0])
    i0 = int(np.argmin(np.abs(taus)))
    norm = total[i0] if total[i0] > 0 else 1.0
    at_edge = i in (0, len(taus) - 1)
    coef = None if beta_all is None else beta_all[0, i]
    rng = np.random.default_rng(seed)
    coef_sd = coef_ls_sd = None
    if nb >= 3 and bootstrap >= 1:
        wts = rng.multinomial(nb, np.full(nb, 1.0 / nb), size=bootstrap).astype(float)
        c, b = curves(wts)
        boots, ib = _parabola_mins(taus, c)
        if b is not None:
            coef_sd = np.std(b[np.arange(len(ib)), ib], axis=0)
        # np.quantile's default (linear between order statistics at q (B - 1)), without its
        # first-call import of numpy.ma (18 ms)
        lo, hi = np.interp(np.array([alpha / 2, 1 - alpha / 2]) * (len(boots) - 1),
                           np.arange(len(boots)), np.sort(boots))
        # delete-a-group jackknife: the bootstrap under-states the spread with few blocks. Long flights
        # have hundreds of blocks; contiguous groups of blocks (at most 50) keep the cost bounded
        groups = np.minimum(np.arange(nb) * min(nb, 50) // nb, 49)
        g = int(groups.max()) + 1
        c, _ = curves((groups[None, :] != np.arange(g)[:, None]).astype(float))
        jack, _ = _parabola_mins(taus, c)
        sd_jack = float(np.sqrt((g - 1) / g * np.sum((jack - jack.mean()) ** 2)))
        sd_res = max(float(np.std(boots)), sd_jack)
        sd, dof, noise = _model_sd(taus, total, best, t_need, t_ref, ref, hzv, wv, hp_rows, seg[rows],
                                   None if F is None else Fv, coef)
        if F is not None and coef is not None and np.isfinite(noise):
            try:
                coef_ls_sd = np.sqrt(np.diag(np.linalg.inv(A_b.sum(axis=0))) * noise)
            except np.linalg.LinAlgError:
                coef_ls_sd = None
        if not np.isfinite(sd):
            sd, dof = sd_res, nb - 1
    else:
        lo = hi = sd = sd_res = dof = nan
    notes = []
    if at_edge:
        notes.append(f"minimum at the edge of the searched +-{max_shift_s:g} s: the delay may be larger")
    return DelayEstimate(delay_s=float(best), interval_s=(float(lo), float(hi)), taus_s=taus,
                         cost=total / norm, improvement=float(1 - total[i] / norm) if norm else nan,
                         n=int(valid.sum()), blocks=nb, at_edge=at_edge, reference=reference, notes=notes,
                         sd_s=float(sd), coef=coef, coef_sd=coef_sd, dof=float(dof), sd_resampled_s=float(sd_res),
                         coef_ls_sd=coef_ls_sd)


@dataclass(frozen=True)
class MotionFit:
    """Robust regression of one innovation axis on motion regressors.

    Attributes
    ----------
    names : regressor names (without the intercept)
    coef, stderr : (p,) slopes and N_eff-inflated standard errors
    p_value : joint Wald test p-value that all slopes are zero (chi-square with p dof)
    r2 : robust share of the innovation variance the regressors explain
    n, n_eff : samples, effective samples of the residuals
    """

    names: tuple[str, ...]
    coef: np.ndarray
    stderr: np.ndarray
    p_value: float
    r2: float
    n: int
    n_eff: float

    def correlated(self, alpha: float, min_r2: float = 0.1) -> bool:
        return bool(self.p_value < alpha and self.r2 >= min_r2)


def motion_regression(nu: np.ndarray, regressors: dict[str, np.ndarray], variance: np.ndarray | None = None,
                      segment: np.ndarray | None = None) -> MotionFit:
    """Huber regression ``nu = b0 + sum_j b_j x_j`` of one axis, with a Wald test of the slopes.

    The covariance of the slopes is inflated by ``N / N_eff`` of the residuals (autocorrelated
    innovations carry fewer independent samples).

    >>> rng = np.random.default_rng(0); a = rng.normal(size=3000)
    >>> f = motion_regression(0.2 * a + 0.1 * rng.normal(size=3000), {"acc": a})
    >>> f.correlated(0.01), round(float(f.coef[0]), 2)
    (True, 0.2)
    """
    nu = np.asarray(nu, dtype=float)
    names = tuple(regressors)
    X = np.column_stack([np.ones(len(nu))] + [np.asarray(regressors[n], float) for n in names])
    S = np.ones_like(nu) if variance is None else np.asarray(variance, dtype=float)
    ok = np.isfinite(nu) & np.all(np.isfinite(X), axis=1) & np.isfinite(S) & (S > 0)
    seg = None if segment is None else np.asarray(segment)[ok]
    nu, X, S = nu[ok], X[ok], S[ok]
    p = len(names)
    nan = np.full(p, np.nan)
    if len(nu) < 10 * (p + 1):
        return MotionFit(names, nan, nan, float("nan"), float("nan"), len(nu), float(len(nu)))
    sd = np.sqrt(S)
    beta, cov, sigma, w = huber_regression(nu, X, sd)
    resid = (nu - X @ beta) / sd
    n_eff, _ = effective_sample_size(resid, seg)
    cov = cov * len(nu) / n_eff
    b, C = beta[1:], cov[1:, 1:]
    try:
        wald = float(b @ np.linalg.solve(C, b))
        pval = float(chi2_sf(wald, p))
    except np.linalg.LinAlgError:
        pval = float("nan")
    y0 = (nu - np.sum(w * nu / S) / np.sum(w / S)) / sd
    tot = float(np.sum(w * y0**2))
    res = float(np.sum(w * resid**2))
    r2 = 1 - res / tot if tot > 0 else float("nan")
    return MotionFit(names, b, np.sqrt(np.diag(C)), pval, float(r2), len(nu), float(n_eff))


@dataclass(frozen=True)
class LeverArmFit:
    """Antenna offset (body x forward, y right) implied by the velocity innovations.

    Attributes
    ----------
    offset_m : (2,) estimated (r_x, r_y) error of the configured antenna position, m
    interval_m : (2, 2) rows (low, high) per axis
    p_value : joint Wald test p-value of offset = 0
    delay_slope_s : the nuisance acceleration slope (the absorbed part of any delay)
    n, n_eff : samples and effective samples
    """

    offset_m: np.ndarray
    interval_m: np.ndarray
    p_value: float
    delay_slope_s: float
    n: int
    n_eff: float

    def significant(self, alpha: float, min_m: float = 0.15) -> bool:
        return bool(self.p_value < alpha and float(np.hypot(*self.offset_m)) >= min_m)


def lever_arm_fit(nu_ne: np.ndarray, var_ne: np.ndarray, yaw_rate: np.ndarray, yaw: np.ndarray,
                  acc_ne: np.ndarray | None = None, segment: np.ndarray | None = None,
                  alpha: float = 0.05) -> LeverArmFit:
    """Fit ``nu = -R(psi) (omega x dr)`` (yaw-dominated) for the horizontal antenna offset error.

    Stacks the N and E velocity innovations: N rows ``[w sin psi, w cos psi]``, E rows
    ``[-w cos psi, w sin psi]`` for ``(dr_x, dr_y)``, plus an intercept per axis and (optionally) the
    NE acceleration as a shared nuisance slope. Huber IRLS; covariance inflated by N/N_eff.

    >>> rng = np.random.default_rng(1); n = 4000; w = rng.normal(0, 0.3, n); psi = rng.uniform(-3, 3, n)
    >>> nu = np.column_stack([w * (0.6 * np.sin(psi)), w * (-0.6 * np.cos(psi))]) + 0.02 * rng.normal(size=(n, 2))
    >>> f = lever_arm_fit(nu, np.full((n, 2), 0.02 ** 2), w, psi); np.round(f.offset_m, 2).tolist()
    [0.6, 0.0]
    """
    nu = np.asarray(nu_ne, float)
    S = np.asarray(var_ne, float)
    w = np.asarray(yaw_rate, float)
    psi = np.asarray(yaw, float)
    n = len(w)
    sp, cp = np.sin(psi), np.cos(psi)
    rows_n = [w * sp, w * cp, np.ones(n), np.zeros(n)]
    rows_e = [-w * cp, w * sp, np.zeros(n), np.ones(n)]
    if acc_ne is not None:
        acc = np.asarray(acc_ne, float)
        rows_n.append(acc[:, 0])
        rows_e.append(acc[:, 1])
    X = np.vstack([np.column_stack(rows_n), np.column_stack(rows_e)])
    y = np.concatenate([nu[:, 0], nu[:, 1]])
    s = np.concatenate([S[:, 0], S[:, 1]])
    seg = None if segment is None else np.concatenate([np.asarray(segment), np.asarray(segment) + 10**6])
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1) & np.isfinite(s) & (s > 0)
    X, y, s = X[ok], y[ok], s[ok]
    seg = None if seg is None else seg[ok]
    nan2 = np.full(2, np.nan)
    if len(y) < 100:
        return LeverArmFit(nan2, np.full((2, 2), np.nan), float("nan"), float("nan"), len(y), float(len(y)))
    sd = np.sqrt(s)
    beta, cov, sigma, wts = huber_regression(y, X, sd)
    resid = (y - X @ beta) / sd
    n_eff, _ = effective_sample_size(resid, seg)
    cov = cov * len(y) / n_eff
    b, C = beta[:2], cov[:2, :2]
    try:
        pval = float(chi2_sf(float(b @ np.linalg.solve(C, b)), 2))
    except np.linalg.LinAlgError:
        pval = float("nan")
    zq = norm_ppf(1 - alpha / 2)
    se = np.sqrt(np.diag(C))
    return LeverArmFit(offset_m=b, interval_m=np.column_stack([b - zq * se, b + zq * se]), p_value=pval,
                       delay_slope_s=float(beta[4]) if acc_ne is not None else float("nan"), n=len(y),
                       n_eff=float(n_eff))
