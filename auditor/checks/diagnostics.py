"""The diagnostic toolkit: whiteness (EKF2xx), bias and drift (EKF3xx), gating and glitches (EKF4xx),
timing and geometry (EKF5xx), NEES against ground truth (EKF6xx).

Each stream check writes its evidence into the sensor record (``whiteness``, ``bias``, ``drift``,
``rejected``, ``motion``) and appends to ``diagnoses`` from the fixed vocabulary
:data:`DIAGNOSES`. False alarms are controlled per stream: ``ctx.stream_alpha`` (the per-flight
alpha already split over the evaluated streams) is split again over the :data:`FAMILIES` test
families and over the axes (Bonferroni), and every diagnosis also needs an effect size, so a
large, well-logged healthy flight is not flagged for a statistically significant but harmless
deviation.
"""

from __future__ import annotations

import math
import numpy as np
from ..stats.bias import effective_sample_size, median, trend_test, zero_mean_test
from ..stats.consistency import chi2_band, nees, nis_per_axis, window_bands, windowed_means
from ..stats.delay import estimate_delay, integrate, lever_arm_fit, motion_regression, unwrap_angle
from ..stats import distributions as dist
from ..stats.whiteness import acf_shape, normalised_innovations, whiteness
from . import Check, Fix, register

DIAGNOSES = ("overconfident", "underconfident", "biased", "drifting", "non_white", "time_delay", "glitches")

#: test families sharing a stream's alpha: whiteness, bias, drift, delay, lever arm
FAMILIES = 5

# effect sizes (a diagnosis needs significance AND these)
MIN_RHO = 0.3            # largest |autocorrelation| for non_white ...
MIN_TAU_INT = 4.0        # ... or integrated autocorrelation time N/N_eff (slow tail of small rho)
MIN_RHO_FLAGGED = 0.5    # when the NIS verdict already flags the stream, a wrong gain colours mildly
MIN_BIAS_SIGMA = 0.3     # |mean| / typical sqrt(S)
MIN_DRIFT_SIGMA = 1.0    # fitted change over the flight / typical sqrt(S)
MIN_DELAY_S = 0.040      # smaller delays are within what the estimator resolves on a short flight
MAX_GLITCH_FRACTION = 0.25     # outliers beyond this share are the stream, not glitches
MIN_LEVER_M = 0.2
MAX_LISTED_FIXES = 1000     # rejected fixes listed one by one in the record (then truncated)

ANGLE_SENSORS = {"heading", "ev_yaw", "gnss_yaw"}


def _diagnose(rec: dict, label: str) -> None:
    assert label in DIAGNOSES
    if label not in rec["diagnoses"]:
        rec["diagnoses"].append(label)


def _axis_alpha(ctx) -> float:
    return ctx.stream_alpha / FAMILIES / max(1, ctx.stream.dim)


def _used(ctx):
    """Arrays of the used rows: time (s), innovation, variance, normalised innovations, segment."""
    r = ctx.result
    if "used" not in r.cache:   # several checks read the same rows
        s = ctx.stream
        m = r.mask
        nu = s.innovation[m]
        S = s.innovation_variance[m]
        r.cache["used"] = (s.time_us[m] * 1e-6, nu, S, normalised_innovations(nu, S), r.segment)
    return r.cache["used"]


def outliers(ctx) -> np.ndarray:
    """Used rows whose NIS no consistent sample reaches: chi2 quantile 1 - alpha/(families * N).

    Bonferroni over the samples: a consistent stream has no such sample with probability
    1 - stream_alpha / FAMILIES. These are the glitch samples (EKF402).
    """
    r = ctx.result
    n = len(r.nis)
    return r.nis > dist.chi2_isf(ctx.stream_alpha / FAMILIES / max(n, 1), ctx.record["dof"])


def _clean(ctx):
    """_used() without outlier bursts (plus 1 s either side), the gap split into new segments.

    Whiteness, bias and drift are computed on this, so one glitch burst (reported by EKF402) can
    make the stream neither non-white nor biased.
    """
    t, nu, S, y, seg = _used(ctx)
    out = outliers(ctx)
    if not out.any() or out.mean() > MAX_GLITCH_FRACTION:
        return t, nu, S, y, seg     # none, or so many that they are the stream, not glitches
    drop = np.zeros(len(t), bool)
    for a, b in _runs(out, t, 1.0):
        drop |= (t >= t[a] - 1.0) & (t <= t[b] + 1.0)
    keep = ~drop
    seg2 = np.cumsum(np.concatenate([[0], (np.diff(seg) != 0) | (np.diff(drop.astype(int)) != 0)]))
    return t[keep], nu[keep], S[keep], y[keep], seg2[keep]


def _param(ctx, name):
    return ctx.log.parameters.get(name) if name else None


def _is_px4(ctx) -> bool:
    return ctx.log.autopilot == "PX4" or any(k.startswith("EKF2_") for k in ctx.log.parameters)


def _process_noise_param(ctx) -> str | None:
    """The process-noise parameter that drives the states a sensor observes."""
    sensor = ctx.stream.sensor
    px4 = _is_px4(ctx)
    rot = sensor in ANGLE_SENSORS or sensor == "mag"
    if px4:
        return "EKF2_GYR_NOISE" if rot else "EKF2_ACC_NOISE"
    prefix = "EK2_" if ctx.log.estimator == "EKF2" else "EK3_"
    return prefix + ("GYRO_P_NSE" if rot else "ACC_P_NSE")


def _fmt_axes(values, axes, unit="", digits=3):
    return ", ".join(f"{a} {v:+.{digits}g}{unit}" for a, v in zip(axes, values))


# ------------------------------------------------------------------------------------------------
# EKF2xx whiteness
# ------------------------------------------------------------------------------------------------

def _dominant_period(rho: np.ndarray, rate_hz: float | None) -> float | None:
    """Lag of the first positive ACF peak after the first negative excursion, in seconds."""
    if not rate_hz:
        return None
    neg = np.flatnonzero(rho < 0)
    if not len(neg):
        return None
    after = rho[neg[0]:]
    if len(after) < 2:
        return None
    k = int(np.argmax(after)) + neg[0] + 1
    return k / rate_hz if rho[k - 1] > 0 else None


@register
class InnovationsNotWhite(Check):
    """What it detects
    ----------------
    The normalised innovations nu/sqrt(S) of an axis are autocorrelated: the Ljung-Box statistic
    Q = N(N+2) sum_k rho_k^2/(N-k) over lags up to about 3 s of samples rejects whiteness at the
    stream's alpha (per-flight 1 % split over streams, test families and axes), **and** the effect
    is substantial: some |rho_k| >= 0.3, or the integrated autocorrelation time N/N_eff >= 4 (a
    long tail of small correlations). When the NIS verdict already flags the stream, |rho| >= 0.5
    is required (a mis-sized R alone colours the innovations mildly). Lag products are never
    formed across a data gap. The shape is named: slowly decaying positive tail (unmodelled bias
    or drift, process noise too small), oscillating (unmodelled periodic dynamic, with its
    period), lag 1 only (Q slightly off or a one-step delay).

    Why it matters
    --------------
    An optimal filter's innovations are white (orthogonality principle). Correlated innovations
    mean the filter's model is wrong in *shape*, not only in size: the gain is suboptimal, and NIS
    can look consistent while the filter lags the vehicle.

    Example
    -------
    Process noise 10x too small: GNSS position innovations with rho_1 = 0.45 decaying over 2 s,
    Ljung-Box p = 1e-40, while the NIS ratio is only 1.2.

    Fix
    ---
    When the same instance's heading is biased (EKF301), GNSS and heading non-whiteness is traced
    to it and the fix is the compass. When EKF501 finds a delay, the fix is the delay parameter.
    Otherwise, decaying tail: raise the process noise driving the observed states (PX4 ``EKF2_ACC_NOISE`` /
    ``EKF2_GYR_NOISE``, ArduPilot ``EK3_ACC_P_NSE`` / ``EK3_GYRO_P_NSE``); the suggestion scales it
    by sqrt(N/N_eff), capped at 3x. Lag 1 only: check the sensor delay (EKF5xx). Oscillating:
    find the periodic source (vibration, lever arm, control loop) - no noise parameter fixes it.
    On real receivers GNSS position noise is itself time-correlated; then raising the GNSS noise
    is the conservative alternative. At low logging rates (2 Hz) short correlations are invisible:
    the record's ``notes`` say so.
    """

    code = "EKF201"
    name = "innovations-not-white"

    def run(self, ctx):
        rec = ctx.record
        if not ctx.result.evaluated:
            return []
        t, nu, S, y, seg = _clean(ctx)
        rate = rec.get("rate_hz")
        alpha = _axis_alpha(ctx)
        flagged = rec["verdict"] in ("overconfident", "underconfident")
        min_rho = MIN_RHO_FLAGGED if flagged else MIN_RHO
        per_axis, bad = [], []
        for a in range(ctx.stream.dim):
            w = whiteness(y[:, a], seg, rate, decimated=ctx.stream.rate_note)
            n_eff, _ = effective_sample_size(y[:, a], seg)
            tau = w.n / max(n_eff, 1.0)
            significant = bool(np.isfinite(w.p_value) and w.p_value < alpha)
            effect = w.max_abs_rho >= min_rho or (not flagged and tau >= MIN_TAU_INT)
            non_white = significant and effect
            entry = {"axis": ctx.stream.axes[a], "ljung_box": round(float(w.ljung_box), 3),
                     "ljung_box_p": float(w.p_value), "breach_fraction": round(w.breach_fraction, 3),
                     "shape": w.shape, "rho1": round(float(np.nan_to_num(w.rho[0])), 3),
                     "max_abs_rho": round(w.max_abs_rho, 3), "tau_int": round(float(tau), 2),
                     "lags": w.lags, "white": not non_white}
            per_axis.append(entry)
            if non_white:
                bad.append((a, w, tau))
        notes = whiteness(y[:, 0], seg, rate, decimated=ctx.stream.rate_note).notes
        worst = min(per_axis, key=lambda e: e["ljung_box_p"] if np.isfinite(e["ljung_box_p"]) else 1.0)
        rec["whiteness"] = {
            "ljung_box_p": worst["ljung_box_p"], "breach_fraction": max(e["breach_fraction"] for e in per_axis),
            "shape": (max(bad, key=lambda b: b[1].max_abs_rho)[1].shape if bad else "white"),
            "white": not bad, "alpha": alpha, "per_axis": per_axis, "notes": notes,
        }
        if not bad:
            return []
        _diagnose(rec, "non_white")
        a, w, tau = max(bad, key=lambda b: b[1].max_abs_rho)
        shape = acf_shape(w.rho, w.band, min_rho=0.1)     # the shape of a long tail of small rho too
        rec["whiteness"]["shape"] = shape
        axes = ", ".join(ctx.stream.axes[b[0]] for b in bad)
        msg = (f"{rec['sensor']} (EKF {rec['instance']}): innovations not white on {axes}: "
               f"rho_1 = {w.rho[0]:.2f}, max |rho| = {w.max_abs_rho:.2f} over {w.lags} lags, "
               f"N/N_eff = {tau:.1f}, Ljung-Box p = {w.p_value:.1e}, shape {shape}")
        severity = "warn"
        if shape in ("decaying", "other", "white") and rec["verdict"] == "underconfident":
            # correlated AND smaller than S: coloured sensor noise covered by an inflated R - the
            # usual, safe compromise (real GNSS and baro); not a reason to raise Q
            severity = "info"
            fix = Fix(ctx.stream.noise_param, _param(ctx, ctx.stream.noise_param), None,
                      "the innovations are time-correlated but smaller than S: the sensor's noise is coloured "
                      "(GNSS and baro errors wander) and the measurement noise is inflated to cover it; keep "
                      "it unless the filter visibly lags the vehicle (see the delay and NEES findings)")
        elif shape in ("decaying", "other", "white") and (delay := _stream_delay_if_any(ctx)) is not None:
            param = ctx.stream.delay_param
            cur = _param(ctx, param)
            fix = Fix(param, cur, round(cur + 1000 * delay, 1) if cur is not None else None,
                      f"the correlation comes with an uncompensated delay of {1000 * delay:.0f} ms (EKF501): "
                      "set the delay first, then re-check whiteness before touching the process noise")
        elif shape in ("decaying", "other", "white") and \
                (ctx.stream.sensor.startswith("gnss") or ctx.stream.sensor in ANGLE_SENSORS) and \
                (hb := _heading_bias(ctx)) is not None:
            fix = _bias_fix(hb[0], [hb[1].mean], [0])
            if ctx.stream.sensor in ANGLE_SENSORS:
                lead = ("the heading innovations are correlated because they carry a constant offset that the "
                        "filter keeps absorbing and losing again with every manoeuvre (EKF301). ")
            else:
                lead = (f"the GNSS innovations follow the manoeuvres because the heading is biased by "
                        f"{math.degrees(-hb[1].mean):+.1f} deg (EKF301 on {hb[0].stream.sensor}): a yaw error turns "
                        "the accelerometer's thrust into the wrong direction. ")
            fix.why = lead + "Fix the heading first: " + fix.why
        elif shape in ("decaying", "other", "white"):
            param = _process_noise_param(ctx)
            cur = _param(ctx, param)
            factor = float(min(3.0, math.sqrt(max(tau, 1.0))))
            fix = Fix(param, cur, round(cur * factor, 4) if cur is not None else None,
                      f"a slowly decaying positive autocorrelation means the filter lags a slowly varying "
                      f"error it believes cannot happen; raising the process noise by sqrt(N/N_eff) = "
                      f"{factor:.2f} lets it follow. If the sensor's own noise is time-correlated "
                      f"(real GNSS), raise {ctx.stream.noise_param} instead.")
        elif shape == "lag1":
            param = ctx.stream.delay_param
            fix = Fix(param, _param(ctx, param), None,
                      "a large lag-1 correlation alone is the signature of a one-step timing error or a "
                      "slightly wrong process noise; see the time-delay check (EKF501) for the estimate")
        else:
            period = _dominant_period(w.rho, rec.get("rate_hz"))
            ptxt = f" with a period of about {period:.2f} s" if period else ""
            msg += ptxt
            fix = Fix(None, None, None,
                      f"an oscillating autocorrelation{ptxt} is an unmodelled periodic dynamic (vibration "
                      f"aliasing, an antenna lever arm rotating with the vehicle, a control-loop "
                      f"oscillation); no noise parameter fixes it: find and model or remove the source")
        return [self.finding(severity, msg, sensor=rec["sensor"], instance=rec["instance"],
                             t_start=float(t[0]), t_end=float(t[-1]), fix=fix)]


# ------------------------------------------------------------------------------------------------
# EKF3xx bias and drift
# ------------------------------------------------------------------------------------------------

def _bias_fix(ctx, means, axes_idx) -> Fix:
    s = ctx.stream
    if s.sensor in ANGLE_SENSORS:
        mu = float(means[0])
        if _is_px4(ctx):
            param, unit = "EKF2_MAG_DECL", math.degrees(1)
        else:
            param, unit = "COMPASS_DEC", 1.0
        cur = _param(ctx, param)
        # nu = predicted - observed: the observation reads high by -mu; the declination correction
        # adds to the observation, so it must change by +mu (a lower bound: the filter absorbs part)
        sug = round(cur + mu * unit, 4) if cur is not None else None
        return Fix(param, cur, sug,
                   f"the heading observations are offset by {math.degrees(-mu):+.1f} deg from the filter's "
                   "yaw (seen against GNSS velocity): recalibrate the compass (or correct the declination); "
                   "the suggested declination is a lower bound because the filter absorbs part of the offset")
    return Fix(None, None, None,
               f"a constant offset of the {s.sensor} innovations ({_fmt_axes(means, [s.axes[i] for i in axes_idx], ' ' + s.units)}) "
               "is a calibration or reference error the filter cannot model (sensor offset, antenna "
               "position, height datum); fix the sensor calibration - inflating its noise only hides it")


HEIGHT_SOURCES = ("baro_hgt", "rng_hgt", "ev_hgt")


def _sole_height_source(log, instance, results=None) -> str | None:
    """The one non-GNSS height source fused by this instance when GNSS height is not fused."""
    names = {s.sensor for s in log.streams if s.instance == instance}
    if "gnss_hgt" in names:
        return None
    hs = [n for n in HEIGHT_SOURCES if n in names]
    return hs[0] if len(hs) == 1 else None


def _vertical_velocity_bias(ctx, alpha):
    """Zero-mean test of the GNSS vertical-velocity innovation of the same instance (or None)."""
    log = ctx.log
    vel = log.stream("gnss_vel", ctx.stream.instance)
    if vel is None or vel.dim < 3:
        return None
    vctx = ctx.context_for(vel)
    if vctx.record["reason"]:
        return None
    t, nu, S, y, seg = _clean(vctx)
    if len(t) < 30:
        return None
    return zero_mean_test(nu[:, 2], S[:, 2], seg, alpha=alpha)


@register
class InnovationBias(Check):
    """What it detects
    ----------------
    An axis's innovations have a non-zero mean. The location is a Huber M-estimate (IRLS,
    c = 1.345) with per-sample scales sqrt(S), so one glitch burst cannot fake a bias; the
    standard error uses the effective sample size N_eff = N / (1 + 2 sum_k (1 - k/N) rho_k)
    (Bayley-Hammersley, summed over the initial positive autocorrelations), so correlated
    innovations do not overstate the evidence. A bias is reported when the zero-mean test rejects
    at the stream's alpha split over families and axes **and** |mean| >= 0.3 typical sqrt(S).

    Why it matters
    --------------
    A consistent filter has zero-mean innovations. A persistent offset is an error the filter
    cannot represent: it pulls the estimate towards a biased sensor and costs consistency on
    every other sensor that sees the same state.

    Example
    -------
    Magnetometer heading biased by 8 deg: heading innovation mean -0.05 rad (0.6 sigma), interval
    [-0.07, -0.03] rad with N_eff = 80 of 1600 samples.

    Fix
    ---
    Recalibrate the sensor. Heading: compass calibration or declination (PX4 ``EKF2_MAG_DECL``,
    ArduPilot ``COMPASS_DEC``), suggested = current + mean innovation (a lower bound). Position or
    height offsets: check the antenna position and the height datum. Never inflate R to hide it.
    """

    code = "EKF301"
    name = "innovation-bias"

    def run(self, ctx):
        rec = ctx.record
        if not ctx.result.evaluated:
            return []
        t, nu, S, y, seg = _clean(ctx)
        if len(t) < 30:
            return []
        alpha = _axis_alpha(ctx)
        tests = [zero_mean_test(nu[:, a], S[:, a], seg, alpha=alpha) for a in range(ctx.stream.dim)]
        biased = [a for a, b in enumerate(tests) if b.biased(alpha, MIN_BIAS_SIGMA)]
        rec["bias"] = {
            "mean": [round(b.mean, 6) for b in tests],
            "interval": [[round(b.interval[0], 6), round(b.interval[1], 6)] for b in tests],
            "mean_sigma": [round(b.mean_sigma, 3) for b in tests],
            "p_value": [b.p_value for b in tests], "n_eff": [round(b.n_eff, 1) for b in tests],
            "biased": bool(biased), "alpha": alpha,
        }
        s = ctx.stream
        if s.sensor == "gnss_vel" and biased == [2] and _sole_height_source(ctx.log, s.instance):
            # a vertical-velocity offset while one non-GNSS sensor sets the height is that sensor
            # drifting (Doppler velocity has no bias): reported on it by EKF302
            rec["bias"]["biased"] = False
            rec["bias"]["attributed_to"] = _sole_height_source(ctx.log, s.instance)
            return []
        if not biased:
            return []
        _diagnose(rec, "biased")
        parts = [f"{s.axes[a]} {tests[a].mean:+.3g} {s.units} ({tests[a].mean_sigma:+.2f} sigma, "
                 f"[{tests[a].interval[0]:+.3g}, {tests[a].interval[1]:+.3g}], N_eff {tests[a].n_eff:.0f}, "
                 f"p = {tests[a].p_value:.1e})" for a in biased]
        msg = f"{rec['sensor']} (EKF {rec['instance']}): biased innovations: " + "; ".join(parts)
        return [self.finding("warn", msg, sensor=rec["sensor"], instance=rec["instance"],
                             t_start=float(t[0]), t_end=float(t[-1]),
                             fix=_bias_fix(ctx, [tests[a].mean for a in biased], biased))]


@register
class InnovationDrift(Check):
    """What it detects
    ----------------
    An axis's innovation mean changes linearly over the flight: a Huber-robust fit nu = a + b t
    with an N_eff-inflated standard error rejects b = 0 at the stream's alpha split over families
    and axes, **and** the fitted change over the flight is at least 1 typical sqrt(S).

    Why it matters
    --------------
    A drifting sensor (barometer thermal drift, a magnetometer heating up) is consistent at the
    start of a flight and wrong at the end; a whole-flight mean hides it.

    Example
    -------
    Barometer drifting 0.05 m/s against GNSS height: the baro innovation trend is -0.04 m/s,
    a change of 3 sigma over 5 minutes. When the barometer is the only height sensor the filter
    follows it and its own innovations stay small; the drift then shows as a mean offset of the
    GNSS vertical-velocity innovation (nu_vD ~ -drift rate), and is reported on the barometer
    (not as a GNSS velocity bias): 0.2 m/s of drift gives nu_vD = -0.04 m/s on a 3-minute flight.

    Fix
    ---
    No noise parameter: stabilise the sensor (foam over the baro, warm-up before take-off) or give
    the filter a second reference for the drifting state (PX4 ``EKF2_GPS_CTRL`` height bit /
    ``EKF2_HGT_REF``, ArduPilot ``EK3_SRC1_POSZ``) so its bias estimator can track the drift.
    """

    code = "EKF302"
    name = "innovation-drift"

    def run(self, ctx):
        rec = ctx.record
        if not ctx.result.evaluated:
            return []
        t, nu, S, y, seg = _clean(ctx)
        if len(t) < 30:
            return []
        alpha = _axis_alpha(ctx)
        tests = [trend_test(t, nu[:, a], S[:, a], seg, alpha=alpha) for a in range(ctx.stream.dim)]
        bad = [a for a, tt in enumerate(tests) if tt.drifting(alpha, MIN_DRIFT_SIGMA)]
        rec["drift"] = {
            "slope_per_s": [round(tt.slope, 6) for tt in tests],
            "interval": [[round(tt.interval[0], 6), round(tt.interval[1], 6)] for tt in tests],
            "change_sigma": [round(tt.change_sigma, 3) for tt in tests],
            "p_value": [tt.p_value for tt in tests], "drifting": bool(bad), "alpha": alpha,
        }
        s = ctx.stream
        if not bad and s.sensor in HEIGHT_SOURCES and _sole_height_source(ctx.log, s.instance) == s.sensor:
            return self._via_vertical_velocity(ctx, alpha)
        if not bad:
            return []
        _diagnose(rec, "drifting")
        parts = [f"{s.axes[a]} {tests[a].slope * 60:+.3g} {s.units}/min ({tests[a].change_sigma:+.1f} sigma over "
                 f"{tests[a].span_s:.0f} s, p = {tests[a].p_value:.1e})" for a in bad]
        param = "EKF2_HGT_REF" if _is_px4(ctx) else "EK3_SRC1_POSZ"
        fix = Fix(param if s.sensor.endswith("_hgt") else None,
                  _param(ctx, param) if s.sensor.endswith("_hgt") else None, None,
                  "the innovation mean drifts during the flight: the sensor drifts (thermal, heating); "
                  "stabilise it, or fuse a second reference for the state so the filter's bias estimator can "
                  "track the drift")
        return [self.finding("warn", f"{rec['sensor']} (EKF {rec['instance']}): drifting innovations: "
                             + "; ".join(parts), sensor=rec["sensor"], instance=rec["instance"],
                             t_start=float(t[0]), t_end=float(t[-1]), fix=fix)]

    def _via_vertical_velocity(self, ctx, alpha):
        """A sole height source that drifts is followed by the filter: its own innovations stay
        small, but the filter's vertical velocity then disagrees with GNSS vertical velocity by
        the drift rate (times the share the filter follows). ``nu_vD = v_hat_D - v_gnss_D``, so
        a height drifting up at r m/s gives a mean ``nu_vD ~ -r`` (a lower bound on |r|)."""
        rec = ctx.record
        b = _vertical_velocity_bias(ctx, alpha)
        if b is None:
            return []
        rec["drift"]["via_gnss_vel_d"] = {"mean_m_s": round(b.mean, 5), "interval": [round(b.interval[0], 5),
                                                                                     round(b.interval[1], 5)],
                                          "p_value": b.p_value, "mean_sigma": round(b.mean_sigma, 3)}
        if not b.biased(alpha, MIN_BIAS_SIGMA):
            return []
        rec["drift"]["drifting"] = True
        _diagnose(rec, "drifting")
        rate = -b.mean
        s = ctx.stream
        msg = (f"{s.sensor} (EKF {s.instance}): the height source drifts by about {rate * 60:+.2f} m/min "
               f"(a lower bound): it is the only height sensor, the filter follows it, and its vertical "
               f"velocity disagrees with GNSS vertical velocity by {b.mean:+.3f} m/s "
               f"([{b.interval[0]:+.3f}, {b.interval[1]:+.3f}], p = {b.p_value:.1e})")
        param = "EKF2_HGT_REF" if _is_px4(ctx) else "EK3_SRC1_POSZ"
        fix = Fix(param, _param(ctx, param), None,
                  "the height sensor drifts (thermal drift of a barometer): stabilise it, or make GNSS height "
                  "the reference / fuse it too so the filter's height-bias estimator tracks the drift")
        t = ctx.result.time_s
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=float(t[0]),
                             t_end=float(t[-1]), fix=fix)]


# ------------------------------------------------------------------------------------------------
# EKF4xx gating, rejected fixes, glitches
# ------------------------------------------------------------------------------------------------

def _runs(flag: np.ndarray, t_s: np.ndarray, merge_s: float) -> list[tuple[int, int]]:
    """Index runs [i, j] (inclusive) of True in flag, merging runs separated by < merge_s."""
    idx = np.flatnonzero(flag)
    if not len(idx):
        return []
    runs = [[int(idx[0]), int(idx[0])]]
    for i in idx[1:]:
        if t_s[i] - t_s[runs[-1][1]] <= merge_s:
            runs[-1][1] = int(i)
        else:
            runs.append([int(i), int(i)])
    return [(a, b) for a, b in runs]


PHASES = ("ground_pre", "hover", "cruise", "air", "ground_post", "ground")


def _phases(log, t_us: np.ndarray) -> np.ndarray:
    """Flight phase per sample as an index into PHASES: ground_pre, hover, cruise, air (no
    motion), ground_post, ground (small integers: comparing object strings costs milliseconds)."""
    code = {name: i for i, name in enumerate(PHASES)}
    out = np.full(len(t_us), code["ground"], dtype=np.int8)
    if log.in_air:
        first, last = log.in_air[0][0], log.in_air[-1][1]
        out[t_us < first] = code["ground_pre"]
        out[t_us > last] = code["ground_post"]
        air = log.in_air_mask(t_us)
        out[air] = code["air"]
        if log.motion is not None and len(log.motion.time_us) > 1:
            v = log.motion.velocity_ned
            spd = np.hypot(v[:, 0], v[:, 1])
            sp = np.interp(t_us, log.motion.time_us, spd)
            out[air & (sp < 1.0)] = code["hover"]
            out[air & (sp >= 1.0)] = code["cruise"]
    return out


def _chance_rejection(gate: float | None, dim: int) -> float:
    """Probability a consistent sample fails a per-axis gate of ``gate`` sigma on any of dim axes."""
    if not gate:
        return 0.01
    p1 = 2 * dist.norm_sf(gate)
    return float(1 - (1 - p1) ** dim)


def rejections(ctx) -> dict:
    """The ``rejected`` record of a stream: every rejected fix, bursts merged, phases, re-check."""
    s = ctx.stream
    t_us = s.time_us
    t = t_us * 1e-6
    rej = np.asarray(s.rejected, bool)
    per_axis = nis_per_axis(s.innovation, s.innovation_variance)
    gate = s.gate
    with np.errstate(invalid="ignore"):
        worst = np.nanmax(np.where(np.isfinite(per_axis), per_axis, -np.inf), axis=1)
    worst[~np.isfinite(worst)] = np.nan
    ratio_logged = np.nanmax(np.where(np.isfinite(s.test_ratio), s.test_ratio, -np.inf), axis=1) \
        if s.test_ratio.size else np.full(s.n, np.nan)
    ratio_logged = np.where(np.isfinite(ratio_logged), ratio_logged, np.nan)
    dt = float(median(np.diff(t))) if s.n > 1 else 0.2
    runs = _runs(rej, t, max(1.0, 3 * dt))
    phases = _phases(ctx.log, t_us)
    intervals = []
    would_pass = 0
    for a, b in runs:
        sel = np.arange(a, b + 1)[rej[a:b + 1]]
        tr = ratio_logged[sel]
        rederived = worst[sel] / gate**2 if gate else np.full(len(sel), np.nan)
        wp = int(np.sum(rederived <= 1.0)) if gate else 0
        would_pass += wp
        intervals.append({"t_start": round(float(t[a]), 3), "t_end": round(float(t[b]), 3), "count": int(len(sel)),
                          "max_test_ratio": None if not np.isfinite(tr).any() else round(float(np.nanmax(tr)), 3),
                          "max_rederived_ratio": None if not np.isfinite(rederived).any()
                          else round(float(np.nanmax(rederived)), 3),
                          "would_pass": wp, "phase": PHASES[phases[a]]})
    idx = np.flatnonzero(rej)
    fixes = [[round(float(t[i]), 3), None if not np.isfinite(ratio_logged[i]) else round(float(ratio_logged[i]), 3),
              None if not (gate and np.isfinite(worst[i])) else round(float(worst[i] / gate**2), 3)]
             for i in idx[:MAX_LISTED_FIXES]]
    by_phase = {}
    for i, ph in enumerate(PHASES):
        m = phases == i
        if m.any():
            by_phase[ph] = {"samples": int(m.sum()), "rejected": int(rej[m].sum()),
                            "percent": round(100.0 * float(rej[m].mean()), 2)}
    return {"count": int(rej.sum()), "fraction": round(float(rej.mean()), 5) if s.n else 0.0,
            "intervals": intervals, "fixes": fixes, "fixes_truncated": bool(len(idx) > MAX_LISTED_FIXES),
            "fixes_columns": ["t_s", "test_ratio", "rederived_ratio"], "gate": gate, "gate_param": s.gate_param,
            "rederived_would_pass": would_pass, "by_phase": by_phase,
            "chance_fraction": round(_chance_rejection(gate, s.dim), 5)}


@register
class RejectedFixes(Check):
    """What it detects
    ----------------
    Every fix the autopilot rejected (failed its innovation gate) or timed out, with time, its
    test ratio and the gate; consecutive rejections are merged into intervals (gaps under 1 s or
    3 samples); the re-derived NIS is re-checked against the gate (a rejection the logged
    innovation and variance would have passed points at a logging or gate mismatch); counts and
    percentages per flight phase (ground, hover, cruise). A finding is raised when the in-air
    rejection rate exceeds what the gate rejects by chance from a consistent sensor
    (2 Phi(-gate) per axis; binomial test at the stream's alpha) and is at least 3x that chance
    rate and 2 %; it is only *info* when the rejections are glitch bursts on an otherwise
    consistent stream (EKF402): then the gate did its job. The record's ``rejected`` block lists
    every rejected fix (time, logged test ratio, re-derived ratio; the first 1000).

    Why it matters
    --------------
    A rejected fix is information the filter threw away. Few isolated rejections are the gate
    working (glitches, EKF402); many mean the filter and the sensor disagree for a long time -
    overconfidence, a delay, or a sensor fault - and the filter is running on prediction alone.

    Example
    -------
    GNSS velocity: 204 of 816 in-air fixes rejected (25 %, chance 0.0002 %) in 31 intervals, the
    longest 12 s during cruise; 0 of them would have passed on the re-derived NIS.

    Fix
    ---
    Do not widen the gate first: find why the fixes fail (the NIS, whiteness and delay findings of
    the same sensor). The gate (PX4 ``EKF2_*_GATE``, ArduPilot ``EK3_*_I_GATE``) is named with its
    current value; widening it is only right when the sensor is known good and the NIS says the
    filter is overconfident.
    """

    code = "EKF401"
    name = "rejected-fixes"

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if s.n == 0:
            rec["rejected"] = {"count": 0, "fraction": 0.0, "intervals": [], "gate": s.gate,
                               "gate_param": s.gate_param, "rederived_would_pass": 0, "by_phase": {},
                               "chance_fraction": round(_chance_rejection(s.gate, s.dim), 5)}
            return []
        info = rejections(ctx)
        rec["rejected"] = info
        from ..audit import air_samples
        air = air_samples(ctx.log, s.time_us, ctx.config.include_ground)
        n_air = int(air.sum())
        k_air = int(np.asarray(s.rejected)[air].sum())
        if n_air == 0 or k_air == 0 or s.gate is None:
            return []
        p0 = info["chance_fraction"]
        p = float(dist.binom_sf(k_air - 1, n_air, p0))
        info["in_air_p_value"] = p
        # significance AND effect: at least 3x the chance rate (and 2 %): real innovations are a
        # little heavier-tailed than Gaussian, so a 1.8 % rate at a 2.6-sigma gate is not a finding
        if p >= ctx.stream_alpha or k_air / n_air < max(0.02, 3 * p0):
            return []
        longest = max(info["intervals"], key=lambda iv: iv["t_end"] - iv["t_start"])
        severity = "warn"
        if glitch_analysis(ctx) is not None:
            severity = "info"       # the gate doing its job on glitch bursts (EKF402)
        msg = (f"{s.sensor} (EKF {s.instance}): {k_air} of {n_air} in-air fixes rejected "
               f"({100 * k_air / n_air:.1f} %, chance {100 * p0:.2g} % at a {s.gate:g}-sigma gate) in "
               f"{len(info['intervals'])} interval(s), the longest {longest['t_end'] - longest['t_start']:.1f} s "
               f"from {longest['t_start']:.1f} s; {info['rederived_would_pass']} would have passed on the "
               f"re-derived NIS")
        spans = [[iv["t_start"], iv["t_end"]] for iv in info["intervals"]]
        fix = Fix(s.gate_param, s.gate, None,
                  "find why the fixes fail before widening the gate (see this sensor's NIS, whiteness and "
                  "delay findings); widen it only if the sensor is known good")
        return [self.finding(severity, msg, sensor=s.sensor, instance=s.instance, t_start=spans[0][0],
                             t_end=spans[-1][1], spans=spans[:50], fix=fix)]


def glitch_analysis(ctx) -> dict | None:
    """Glitch bursts of a stream (EKF402's test), or None when the stream is not 'glitches'.

    Shared by EKF401 (which then reports its rejections as the gate working) and EKF402.
    """
    rec = ctx.record
    if not ctx.result.evaluated:
        return None
    r = ctx.result
    s = ctx.stream
    t, nu, S, y, seg = _used(ctx)
    rej = np.asarray(s.rejected, bool)[r.mask]
    extreme = outliers(ctx)
    # rejections count as glitch samples only when the stream rejects significantly more than
    # its gate does by chance (a 2.6-sigma heading gate rejects ~1 % of a healthy stream)
    n = len(r.nis)
    p0 = _chance_rejection(s.gate, s.dim)
    excess = bool(rej.any() and dist.binom_sf(int(rej.sum()) - 1, n, p0) < ctx.stream_alpha / FAMILIES)
    out = extreme | (rej if excess else False)
    if not extreme.any() or out.mean() > MAX_GLITCH_FRACTION:
        return None
    # one or two marginal outliers are a heavy tail (rebuilt pooled NIS), not a glitch burst
    if extreme.sum() < 3 and float(np.max(r.nis[extreme])) < 50 * rec["dof"]:
        return None
    if "non_white" in rec["diagnoses"] or "overconfident" in rec["diagnoses"]:
        return None   # the outliers belong to a stream that is inconsistent outside them too
    runs = _runs(out, t, 1.0)
    # NIS outside the bursts (with a 1 s guard) must be consistent
    guard = np.zeros(n, bool)
    for a, b in runs:
        guard |= (t >= t[a] - 1.0) & (t <= t[b] + 1.0)
    clean = ~guard
    if clean.sum() < 5 * max(r.window, 10):
        return None
    w = windowed_means(r.nis[clean], max(r.window, 10), seg[clean])
    if not len(w.mean):
        return None
    ratio = float(median(w.mean) / rec["dof"])
    if not (1 / 1.5 <= ratio <= 1.5):
        return None
    durations = [t[b] - t[a] for a, b in runs]
    span = t[-1] - t[0]
    if sum(durations) > MAX_GLITCH_FRACTION * span:
        return None
    return {"t": t, "runs": runs, "out": out, "rej": rej, "ratio": ratio}


@register
class Glitches(Check):
    """What it detects
    ----------------
    Isolated bursts of outliers on an otherwise consistent stream: samples the autopilot rejected,
    beyond its gate's chance rate, or whose NIS no consistent sample reaches (chi-square quantile
    1 - alpha/N, Bonferroni over the N samples), grouped into bursts (gaps under 1 s), while the
    NIS *outside* the bursts is consistent
    (median window mean within [1/1.5, 1.5] x dim) and the bursts are short against the time
    between them (at most a quarter of the samples and of the flight).

    Why it matters
    --------------
    Multipath jumps and brief sensor faults are what the innovation gate is for. Told apart from
    a filter that is overconfident everywhere, they call for no retuning at all - inflating R to
    absorb them would weaken the filter on every good sample.

    Example
    -------
    GNSS position: 3 bursts of 2-3 s with test ratios up to 40 (20 m jumps), all rejected; the
    other 780 samples have NIS 1.0 x dim.

    Fix
    ---
    Keep the gate (PX4 ``EKF2_GPS_P_GATE``, ArduPilot ``EK3_POS_I_GATE``; its current value is
    suggested unchanged) and do not inflate the noise; if the bursts were *fused* (not rejected),
    tighten the gate or enable the receiver checks (``EKF2_GPS_CHECK``, ``EK3_GLITCH_RAD``).
    """

    code = "EKF402"
    name = "glitches"

    def run(self, ctx):
        g = glitch_analysis(ctx)
        if g is None:
            return []
        rec, r, s = ctx.record, ctx.result, ctx.stream
        t, runs, out, rej, ratio = g["t"], g["runs"], g["out"], g["rej"], g["ratio"]
        _diagnose(rec, "glitches")
        fused = int(np.sum(out & ~rej))
        rec["glitches"] = {"bursts": len(runs), "samples": int(out.sum()), "fused": fused,
                           "clean_nis_ratio": round(ratio, 3),
                           "intervals": [[round(float(t[a]), 3), round(float(t[b]), 3)] for a, b in runs]}
        worst = float(np.nanmax(r.nis[out]) / ctx.record["dof"]) if out.any() else float("nan")
        msg = (f"{s.sensor} (EKF {s.instance}): {len(runs)} glitch burst(s), {int(out.sum())} samples "
               f"({100 * out.mean():.1f} %, {fused} of them fused), NIS up to {worst:.0f} x dim; outside the "
               f"bursts the stream is consistent (median window NIS {ratio:.2f} x dim)")
        if fused:
            fix = Fix(s.gate_param, s.gate, None,
                      "some glitch samples passed the gate and were fused: tighten the gate or enable the "
                      "receiver's own checks (EKF2_GPS_CHECK / EK3_GLITCH_RAD); do not inflate the noise")
        else:
            fix = Fix(s.gate_param, s.gate, s.gate,
                      "the gate rejected every glitch: keep it, and do not inflate the measurement noise "
                      "to absorb them")
        spans = [[float(t[a]), float(t[b])] for a, b in runs]
        return [self.finding("info", msg, sensor=s.sensor, instance=s.instance, t_start=spans[0][0],
                             t_end=spans[-1][1], spans=spans, fix=fix)]


# ------------------------------------------------------------------------------------------------
# EKF5xx timing and geometry
# ------------------------------------------------------------------------------------------------

def _interp(t_ref, x, t):
    x = np.asarray(x, float).reshape(len(t_ref), -1)
    return np.column_stack([np.interp(t, t_ref, x[:, j], left=np.nan, right=np.nan) for j in range(x.shape[1])])


def _observation(ctx, dims):
    """Observation z of the used rows: logged, else the filter's state minus the innovation."""
    s = ctx.stream
    m = ctx.result.mask
    if s.observation is not None and np.isfinite(s.observation[m][:, dims]).all(axis=1).mean() > 0.9:
        return s.observation[m][:, dims], "logged observation"
    st = ctx.log.states.get(s.instance)
    if st is None:
        return None, "no observation and no state history"
    t = s.time_us[m] * 1e-6
    ts = st.time_us * 1e-6
    if s.sensor == "gnss_vel":
        pred = _interp(ts, st.velocity_ned, t)[:, dims]
    elif s.sensor in ANGLE_SENSORS and st.yaw is not None:
        pred = _interp(ts, unwrap_angle(st.yaw), t)
    else:
        return None, "no observation logged"
    return pred - s.innovation[m][:, dims], "filter state minus innovation (observation not logged)"


def _reference(ctx, kind):
    """(t_s, ref, name, unbiased) - the signal the observation is aligned with."""
    log = ctx.log
    mo = log.motion
    st = log.states.get(ctx.stream.instance)
    if kind == "velocity":
        if mo is not None and mo.acceleration_ned is not None and len(mo.time_us) > 20:
            tm = mo.time_us * 1e-6
            acc = np.nan_to_num(mo.acceleration_ned)
            return tm, integrate(tm, acc), "IMU acceleration integrated (output predictor)", True
        if mo is not None and len(mo.time_us) > 20:
            return mo.time_us * 1e-6, mo.velocity_ned, "output-predictor velocity", False
        if st is not None:
            return st.time_us * 1e-6, st.velocity_ned, "filter velocity history", False
    if kind == "yaw":
        if mo is not None and mo.angular_rate is not None and mo.angular_rate_time_us is not None \
                and len(mo.angular_rate_time_us) > 20:
            tr = mo.angular_rate_time_us * 1e-6
            order = np.argsort(tr)
            tr = tr[order]
            return tr, integrate(tr, np.nan_to_num(mo.angular_rate[order, 2:3])), \
                "body yaw rate integrated (gyro)", True
        if st is not None and st.yaw is not None:
            return st.time_us * 1e-6, unwrap_angle(st.yaw)[:, None], "filter yaw history", False
    return None


def _delay_units(param: str | None) -> float:
    """Seconds -> parameter units (all known delay parameters are in milliseconds)."""
    return 1000.0


_DELAY_CACHE: dict = {}
HIGHPASS_S = {"velocity": 6.0, "yaw": 12.0}


def _lever_features(ctx, t):
    """(n, 2, 2) lever-arm signature of a yaw rotation for NE velocity: e = z - v ~ F @ (dx, dy)."""
    mo = ctx.log.motion
    if mo is None or mo.angular_rate is None or mo.angular_rate_time_us is None or mo.yaw is None:
        return None
    order = np.argsort(mo.angular_rate_time_us)
    wz = _interp(mo.angular_rate_time_us[order] * 1e-6, mo.angular_rate[order, 2], t)[:, 0]
    psi = _interp(mo.time_us * 1e-6, unwrap_angle(mo.yaw), t)[:, 0]
    sp, cp = np.sin(psi), np.cos(psi)
    F = np.zeros((len(t), 2, 2))
    F[:, 0, 0], F[:, 1, 0] = -wz * sp, wz * cp     # dx (forward)
    F[:, 0, 1], F[:, 1, 1] = -wz * cp, -wz * sp    # dy (right)
    return F


def _estimate_stream_delay(ctx):
    """(DelayEstimate, observation source, unbiased reference?) of a GNSS-velocity or heading stream."""
    s = ctx.stream
    cfg = ctx.config
    key = (id(ctx.log), ctx.log.sha256, s.sensor, s.instance, getattr(cfg, "include_ground", None),
           getattr(cfg, "gap_factor", None))
    if key in _DELAY_CACHE:
        return _DELAY_CACHE[key]
    res = None
    if s.sensor == "gnss_vel":
        dims = [0, 1] if s.dim >= 2 else [0]
        kind = "velocity"
    elif s.sensor in ANGLE_SENSORS:
        dims = [0]
        kind = "yaw"
    else:
        return None
    z, zsrc = _observation(ctx, dims)
    ref = _reference(ctx, kind)
    if z is not None and ref is not None:
        tr, xr, rname, unbiased = ref
        t, nu, S, y, seg = _used(ctx)
        F = None
        if kind == "velocity":
            xr = np.asarray(xr).reshape(len(tr), -1)[:, dims]
            F = _lever_features(ctx, t) if len(dims) == 2 else None
        else:
            z = unwrap_angle(z[:, 0])[:, None]
            # a scale nuisance: the body z rate is the yaw rate times cos(roll) in banked turns
            F = _interp(tr, np.asarray(xr).reshape(len(tr), -1), t)[:, :, None]
        w = 1.0 / S[:, dims]
        est = estimate_delay(t, z, tr, xr, max_shift_s=0.6, step_s=0.02,
                             highpass_s=HIGHPASS_S[kind], segment=seg, weights=w, bootstrap=200,
                             reference=rname, nuisance=F)
        res = (est, zsrc, unbiased)
    if len(_DELAY_CACHE) > 32:
        _DELAY_CACHE.clear()
    _DELAY_CACHE[key] = res
    return res


def _stream_delay_if_any(ctx) -> float | None:
    """The delay EKF501 will diagnose on this stream (GNSS via its velocity stream), else None."""
    s = ctx.stream
    if s.sensor == "gnss_pos":
        vel = ctx.log.stream("gnss_vel", s.instance)
        if vel is None:
            return None
        ctx = ctx.context_for(vel)
        if ctx.record["reason"]:
            return None
    got = _estimate_stream_delay(ctx)
    if got is None:
        return None
    est, _, unbiased = got
    lo, hi = _delay_interval(est, ctx.stream_alpha / FAMILIES)
    return est.delay_s if _delay_diagnosed(est, lo, hi, _current_delay_s(ctx), unbiased) else None


def _heading_bias(ctx):
    """(heading StreamContext, BiasTest) when a heading stream of this instance is biased, else None."""
    for name in ("heading", "ev_yaw", "gnss_yaw"):
        hs = ctx.log.stream(name, ctx.stream.instance)
        if hs is None:
            continue
        hctx = ctx.context_for(hs)
        if hctx.record["reason"]:
            continue
        t, nu, S, y, seg = _clean(hctx)
        if len(t) < 30:
            continue
        alpha = _axis_alpha(hctx)
        b = zero_mean_test(nu[:, 0], S[:, 0], seg, alpha=alpha)
        if b.biased(alpha, MIN_BIAS_SIGMA):
            return hctx, b
    return None


def _delay_interval(est, alpha):
    """delay +- t_{1-alpha/2, B-1} sd, sd = max(bootstrap, jackknife) spread over the B blocks.

    Student's t with B - 1 degrees of freedom: with few blocks (a short flight) the spread itself
    is uncertain, and the interval widens accordingly.
    """
    if not np.isfinite(est.sd_s) or est.blocks < 3:
        return float("nan"), float("nan")
    q = dist.t_ppf(1 - alpha / 2, est.blocks - 1)
    return est.delay_s - q * est.sd_s, est.delay_s + q * est.sd_s


def _delay_diagnosed(est, lo, hi, current_s: float | None = None, unbiased: bool = True) -> bool:
    """Significant, large enough, inside the searched range, and physically possible.

    A negative shift means the configured delay is too large; it cannot exceed the configured
    delay itself (the data cannot be older than zero delay) - a larger negative shift means the
    reference lags the observation (a filter that lags the motion: unmodelled dynamics), not a
    timing error.
    """
    if not (np.isfinite(est.delay_s) and np.isfinite(lo) and np.isfinite(hi)):
        return False
    edge = abs(est.delay_s) > abs(est.taus_s[-1]) - 3 * abs(est.taus_s[1] - est.taus_s[0])
    possible = est.delay_s > -(current_s if current_s is not None else 0.0) - MIN_DELAY_S
    if not unbiased and est.delay_s < 0:
        # a corrected reference (ArduPilot's output predictor) lags the motion by its own time
        # constant: a negative shift against it is the predictor's lag, not the sensor's timing
        return False
    return bool((lo > 0 or hi < 0) and abs(est.delay_s) >= MIN_DELAY_S and not est.at_edge and not edge
                and possible)


def _current_delay_s(ctx) -> float | None:
    cur = _param(ctx, ctx.stream.delay_param)
    return None if cur is None else float(cur) / 1000.0


@register
class TimeDelay(Check):
    """What it detects
    ----------------
    An uncompensated sensor delay: the observation z(t) is aligned with a reference signal r over
    candidate shifts tau in [-0.6, 0.6] s, and the shift minimising the residual
    sum_t |HP[z](t) - HP[r](t - tau)|^2 / S_t (HP removes a 6 s centred moving average from both)
    is the delay the filter does not know about. The reference is the IMU-propagated motion
    (PX4: the output predictor's NED acceleration integrated; yaw: the gyro's body-z rate
    integrated), which contains no measurement corrections, so the estimate is unbiased for a
    running filter - unlike the slope of innovation on acceleration, which under-states the lag
    because the filter absorbs part of it. Where only the filter's corrected velocity is logged
    (ArduPilot), the estimate is biased and says so (simulated: -50 ms at 50 ms, +50 ms at 300 ms;
    only positive delays are then diagnosed). The confidence interval is a block
    bootstrap over 10 s blocks. A delay is reported when its interval at the stream's alpha
    excludes zero **and** |delay| >= 25 ms. GNSS position shares the receiver's delay: its record
    carries the velocity stream's estimate. The naive Huber regression of the innovation on
    acceleration (GNSS) or yaw rate (heading) is kept as ``motion.correlated``.

    Why it matters
    --------------
    A filter that fuses a measurement at the wrong time sees motion as error: innovations grow
    with acceleration or turn rate, the NIS rises in manoeuvres, fixes are rejected exactly when
    the vehicle needs them, and the attitude is corrupted in turns.

    Example
    -------
    GNSS velocity 180 ms later than ``EKF2_GPS_DELAY`` = 110 ms: delay 0.176 s, interval
    [0.150, 0.201] s; suggested ``EKF2_GPS_DELAY`` = 286 ms.

    Fix
    ---
    Set the delay parameter to current + estimate: PX4 ``EKF2_GPS_DELAY`` / ``EKF2_MAG_DELAY``
    (ms), ArduPilot ``GPS_DELAY_MS`` / ``GPS1_DELAY_MS`` (ms; 0 means the driver's default lag,
    then start from that default). ArduPilot's magnetometer delay is fixed in the firmware: the
    finding then recommends fixing the sensor timing. Measured on 3-minute simulated PX4 flights
    (6 seeds per delay): full-rate logging, 50-300 ms delays, error within +-20 ms (rms 9-13 ms,
    no bias beyond -6 ms), diagnosed from 100 ms up (50 ms: 1 of 6); 2 Hz logging of the
    innovations, error within +-35 ms (rms 18-19 ms), diagnosed from 180 ms up (100 ms: 3 of 6).
    Healthy flights: 0 of 15 with a delay (or any other) diagnosis.
    """

    code = "EKF501"
    name = "time-delay"

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if not ctx.result.evaluated:
            return []
        if s.sensor == "gnss_pos":
            return self._from_velocity(ctx)
        got = _estimate_stream_delay(ctx)
        if got is None:
            return []
        est, zsrc, unbiased = got
        alpha = ctx.stream_alpha / FAMILIES
        lo, hi = _delay_interval(est, alpha)
        t, nu, S, y, seg = _used(ctx)
        corr = self._naive(ctx, t, nu, S, seg)
        delay_ok = _delay_diagnosed(est, lo, hi, _current_delay_s(ctx), unbiased)
        rec["motion"] = {
            "correlated": corr.get("correlated", False), "delay_s": _r(est.delay_s, 4),
            "delay_interval_s": [_r(lo, 4), _r(hi, 4)], "time_delay": delay_ok,
            "reference": est.reference, "observation": zsrc, "unbiased_reference": unbiased,
            "improvement": _r(est.improvement, 4), "samples": est.n, "blocks": est.blocks,
            "naive_slope_s": corr.get("slope_s"), "notes": list(est.notes) + (
                [] if unbiased else ["reference is the filter's own corrected output (no NED acceleration logged): "
                                     "the delay estimate is biased (simulated: -50 ms at 50 ms, +50 ms at 300 ms)"]),
        }
        if not delay_ok:
            return []
        _diagnose(rec, "time_delay")
        return [self.finding("warn", self._message(rec, est, lo, hi), sensor=s.sensor, instance=s.instance,
                             t_start=float(t[0]), t_end=float(t[-1]), fix=self._fix(ctx, est.delay_s, unbiased))]

    @staticmethod
    def _naive(ctx, t, nu, S, seg):
        mo = ctx.log.motion
        s = ctx.stream
        if mo is None:
            return {}
        alpha = ctx.stream_alpha / FAMILIES
        if s.sensor == "gnss_vel" and mo.acceleration_ned is not None:
            acc = _interp(mo.time_us * 1e-6, mo.acceleration_ned, t)
            fits = [motion_regression(nu[:, a], {"acc": acc[:, a]}, S[:, a], seg) for a in range(min(2, s.dim))]
        elif s.sensor in ANGLE_SENSORS and mo.angular_rate is not None and mo.angular_rate_time_us is not None:
            order = np.argsort(mo.angular_rate_time_us)
            rate = _interp(mo.angular_rate_time_us[order] * 1e-6, mo.angular_rate[order, 2], t)[:, 0]
            fits = [motion_regression(nu[:, 0], {"yaw_rate": rate}, S[:, 0], seg)]
        else:
            return {}
        ok = [f for f in fits if np.isfinite(f.p_value)]
        if not ok:
            return {}
        return {"correlated": any(f.correlated(alpha / len(fits), 0.05) for f in ok),
                "slope_s": _r(float(np.mean([f.coef[0] for f in ok])), 4)}

    @staticmethod
    def _message(rec, est, lo, hi):
        return (f"{rec['sensor']} (EKF {rec['instance']}): observations are {est.delay_s * 1000:+.0f} ms "
                f"late relative to {est.reference} (interval {lo * 1000:+.0f} to {hi * 1000:+.0f} ms, "
                f"{est.blocks} blocks); the residual falls by {100 * est.improvement:.0f} % at that shift")

    @staticmethod
    def _fix(ctx, delay_s, unbiased):
        s = ctx.stream
        param = s.delay_param
        cur = _param(ctx, param)
        bound = "" if unbiased else (" (approximate: the reference carries the filter's corrections; re-check after "
                                     "the change)")
        if param is None:
            return Fix(None, None, None,
                       f"the sensor's data are {delay_s * 1000:.0f} ms later than the filter assumes{bound}, and "
                       "this autopilot has no delay parameter for it (ArduPilot's magnetometer delay is fixed "
                       "at 60 ms): fix the sensor's timing or driver")
        units = _delay_units(param)
        if cur is not None and cur == 0 and not param.startswith("EKF2_") and not param.startswith("EK"):
            return Fix(param, cur, None,
                       f"{param} = 0 means the GPS driver's default lag (u-blox M8/F9: 120 ms); set it to that "
                       f"default + {delay_s * 1000:.0f} ms{bound}")
        sug = round(cur + delay_s * units, 1) if cur is not None else None
        return Fix(param, cur, sug,
                   f"the observations are {delay_s * 1000:.0f} ms later than {param} says{bound}: "
                   "set it to current + estimate")

    def _from_velocity(self, ctx):
        log = ctx.log
        s = ctx.stream
        vel = log.stream("gnss_vel", s.instance)
        if vel is None:
            return []
        vctx = ctx.context_for(vel)
        if vctx.record["reason"]:
            return []
        got = _estimate_stream_delay(vctx)
        if got is None:
            return []
        est, zsrc, unbiased = got
        lo, hi = _delay_interval(est, ctx.stream_alpha / FAMILIES)
        delay_ok = _delay_diagnosed(est, lo, hi, _current_delay_s(vctx), unbiased)
        rec = ctx.record
        rec["motion"] = {"correlated": None, "delay_s": _r(est.delay_s, 4), "delay_interval_s": [_r(lo, 4), _r(hi, 4)],
                         "time_delay": delay_ok, "reference": est.reference,
                         "notes": ["the receiver's delay, estimated from its velocity stream (gnss_vel)"]}
        if not delay_ok:
            return []
        _diagnose(rec, "time_delay")
        return []   # the finding (and the fix) is raised once, on gnss_vel


def _r(x, d):
    return None if x is None or not np.isfinite(x) else round(float(x), d)


@register
class LeverArm(Check):
    """What it detects
    ----------------
    A GNSS antenna offset the filter does not know. The GNSS velocity observation minus the
    IMU-propagated velocity (high-passed, as in EKF501) is fitted jointly with the delay to the
    lever-arm signature of a yaw rotation, e_N = -w_z (dx sin psi + dy cos psi),
    e_E = w_z (dx cos psi - dy sin psi) (weighted least squares at every candidate shift), so a
    delay and a lever arm are told apart as far as speed changes allow, and the filter's absorption
    of the error does not shrink the estimate (the innovations themselves would under-state it).
    The interval is the block-bootstrap spread. Reported when an axis's interval at the stream's
    alpha excludes zero and the offset is at least 0.2 m.

    Why it matters
    --------------
    An antenna 0.5 m from the IMU moves at 0.5 m/s relative to it in a 60 deg/s yaw: the filter
    reads that as velocity error in every turn, tilts its attitude to explain it, and looks
    non-white and overconfident in turns only.

    Example
    -------
    Antenna 0.6 m forward, ``EKF2_GPS_POS_X`` = 0: offset (+0.58, -0.02) m, p = 1e-12; suggested
    ``EKF2_GPS_POS_X`` = 0.58.

    Fix
    ---
    Measure the antenna position and set PX4 ``EKF2_GPS_POS_X/Y`` or ArduPilot ``GPS_POS1_X/Y``
    (``GPS1_POS_X/Y`` from 4.6) to current + estimate (body frame, metres, x forward, y right).
    """

    code = "EKF502"
    name = "lever-arm"

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if s.sensor != "gnss_vel" or not ctx.result.evaluated or s.dim < 2:
            return []
        got = _estimate_stream_delay(ctx)
        if got is None or got[0].coef is None or got[0].coef_sd is None:
            return []
        est = got[0]
        b, sd = np.asarray(est.coef, float), np.asarray(est.coef_sd, float)
        if not (np.all(np.isfinite(b)) and np.all(sd > 0)):
            return []
        alpha = ctx.stream_alpha / FAMILIES
        zq = dist.norm_ppf(1 - alpha / 4)          # two axes
        p = float(min(1.0, 2 * np.min(2 * dist.norm_sf(np.abs(b / sd)))))
        motion = rec.setdefault("motion", {})
        motion["lever_arm_m"] = [_r(v, 3) for v in b]
        motion["lever_arm_interval_m"] = [[_r(v - zq * e, 3), _r(v + zq * e, 3)] for v, e in zip(b, sd)]
        motion["lever_arm_p"] = p
        sig = bool(np.any(np.abs(b) > zq * sd) and float(np.hypot(*b)) >= MIN_LEVER_M)
        if not sig:
            return []
        motion["correlated"] = True
        _diagnose(rec, "non_white")   # motion-correlated innovations in turns
        if _is_px4(ctx):
            names = ("EKF2_GPS_POS_X", "EKF2_GPS_POS_Y")
        else:
            prm = ctx.log.parameters
            names = ("GPS1_POS_X", "GPS1_POS_Y") if "GPS1_POS_X" in prm else ("GPS_POS1_X", "GPS_POS1_Y")
        i = int(np.argmax(np.abs(b)))
        cur = _param(ctx, names[i])
        sug = round(cur + float(b[i]), 3) if cur is not None else None
        t = ctx.result.time_s
        msg = (f"{s.sensor} (EKF {s.instance}): the velocity observations carry a yaw-rate term like an antenna "
               f"offset of ({b[0]:+.2f}, {b[1]:+.2f}) m (x forward, y right; +-{zq * sd[0]:.2f}, +-{zq * sd[1]:.2f}) "
               f"that the filter does not know (p = {p:.1e})")
        fix = Fix(names[i], cur, sug,
                  f"set the antenna position to current + estimate ({names[0]} {b[0]:+.2f} m, {names[1]} "
                  f"{b[1]:+.2f} m); better, measure it")
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=float(t[0]),
                             t_end=float(t[-1]), fix=fix)]


# ------------------------------------------------------------------------------------------------
# EKF6xx NEES
# ------------------------------------------------------------------------------------------------

NEES_GROUPS = {"position": ("position_ned", "position_var", "gnss_pos"),
               "velocity": ("velocity_ned", "velocity_var", "gnss_vel")}


def nees_series(log, instance: int | None = None, in_air_only: bool = True):
    """Per state group: (t_s, NEES per sample, dim, note) of one instance against the log's truth.

    Only the covariance diagonal is logged, so this is sum_i e_i^2 / P_ii (cross terms ignored).
    Axes with no finite variance are left out (ArduPilot logs XKV1 for the primary core only).
    """
    if log.truth is None or not log.states:
        return {}
    if in_air_only and not log.in_air and not log.in_air_source.startswith("unknown"):
        return {}      # the vehicle never flew: like the NIS, not evaluated (bench logs: include ground)
    inst = instance if instance is not None else (log.primary[0][1] if log.primary else min(log.states))
    st = log.states.get(inst) or log.states[min(log.states)]
    tr = log.truth
    t = st.time_us
    covered = (t >= tr.time_us[0]) & (t <= tr.time_us[-1])
    keep = log.in_air_mask(t) if (in_air_only and log.in_air) else np.ones(len(t), bool)
    keep &= covered
    out = {}
    for group, (est_name, var_name, _) in NEES_GROUPS.items():
        est = getattr(st, est_name)[keep]
        var = getattr(st, var_name)[keep]
        truth = _interp(tr.time_us * 1e-6, getattr(tr, est_name), t[keep] * 1e-6)
        err = est - truth
        note = st.covariance_note
        if group == "position":
            # the truth frame's origin is not the EKF's (PX4 groundtruth: simulator origin; the EKF
            # height datum is the baro reading at start): remove a constant offset per axis, the
            # median in-air error (this absorbs a constant estimation error too: slightly optimistic)
            offset = np.array([median(c[np.isfinite(c)]) for c in np.asarray(err).T])
            where = "in the air"
            offset = np.nan_to_num(offset)
            err = err - offset
            note = (f"{note}; truth-frame offset {np.round(offset, 2).tolist()} m removed (median error "
                    f"{where})")
        axes = [j for j in range(3) if np.isfinite(var[:, j]).mean() > 0.5 and np.isfinite(err[:, j]).mean() > 0.5]
        if not axes:
            continue
        e, v = err[:, axes], var[:, axes]
        ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(v) & (v > 0), axis=1)
        if ok.sum() < 10:
            continue
        out[group] = (t[keep][ok] * 1e-6, nees(e[ok], v[ok]), len(axes), note, inst)
    return out


def nees_summary(log, config=None) -> dict | None:
    """The report's top-level ``nees`` block: time-averaged NEES per state group against truth.

    ``{"instance", "truth", "covariance", "groups": {group: {dim, samples, nees_mean, nees_ratio,
    band, windows, windows_high, windows_low, p_high, verdict, nis_ratio}}}``; None without truth.
    The windows are 1 s of state samples or longer; the band is the chi-square time-average band.
    """
    series = nees_series(log, in_air_only=not getattr(config, "include_ground", False))
    if not series:
        return None
    alpha = getattr(config, "alpha", 0.05)
    family = getattr(config, "family_alpha", 0.01)
    out = {"truth": log.truth.source, "frame": log.truth.frame_note, "groups": {}}
    for group, (t, e, dim, note, inst) in series.items():
        out["instance"] = inst
        out.setdefault("covariance", {})[group] = note
        rate = 1.0 / median(np.diff(t)) if len(t) > 1 else 1.0
        # NEES samples at the state rate are correlated over seconds: the significance of the mean
        # uses the effective sample size of the NEES series, and the windows (reported for the
        # timeline) are one correlation time long, at least 1 s
        seg = np.cumsum(np.concatenate([[0], np.diff(t) > 2.0]))
        n_eff, _ = effective_sample_size(e, seg, max_lag=int(min(len(e) // 4, 20 * rate)))
        window = int(max(round(rate), round(len(e) / max(n_eff, 1.0))))
        w = windowed_means(e, window, seg)
        band = chi2_band(window, dim, alpha)
        wlo, whi = window_bands(w.size, dim, alpha)
        hi = int(np.sum(w.mean > whi))
        lo = int(np.sum(w.mean < wlo))
        nw = len(w.mean)
        mean = float(np.mean(e))
        ratio = mean / dim
        # N_eff independent NEES values average to chi2(N_eff dim) / N_eff under consistency
        ne = max(float(n_eff), 1.0)
        p_high = float(dist.chi2_sf(ne * mean, ne * dim))
        p_low = float(dist.chi2_cdf(ne * mean, ne * dim))
        ngroups = len(series)
        verdict = "consistent"
        if p_high < family / 2 / ngroups and ratio >= 1.5:
            verdict = "overconfident"
        elif p_low < family / 2 / ngroups and ratio <= 1 / 1.5:
            verdict = "underconfident"
        sensor = NEES_GROUPS[group][2]
        nis_ratio = None
        s = log.stream(sensor, inst)
        if s is not None:
            from ..audit import air_samples, stream_nis
            air = air_samples(log, s.time_us, bool(getattr(config, "include_ground", False)))
            v, dof = stream_nis(s)
            v = v[air][np.isfinite(v[air])]
            nis_ratio = round(float(np.mean(v) / dof), 4) if len(v) else None
        out["groups"][group] = {"dim": dim, "samples": int(len(e)), "nees_mean": round(float(np.mean(e)), 4),
                                "nees_ratio": round(ratio, 4), "nees_median_ratio": round(float(median(e) / dim), 4),
                                "n_eff": round(float(n_eff), 1),
                                "band": [round(band.low, 4), round(band.high, 4)], "window": window,
                                "windows": nw, "windows_high": hi, "windows_low": lo, "p_high": p_high,
                                "p_low": p_low, "verdict": verdict, "nis_sensor": sensor, "nis_ratio": nis_ratio}
    return out


@register
class NeesOverconfident(Check):
    """What it detects
    ----------------
    Where the log carries ground truth (PX4 ``vehicle_local_position_groundtruth``, ArduPilot
    SIM/SIM2, the simulator), the normalised estimation error squared NEES = sum_i e_i^2 / P_ii of
    the states whose covariance is logged - position and velocity, diagonal of P only (cross
    terms are not logged) - is averaged over windows of at least 1 s and tested against the
    chi-square band. The errors are correlated over seconds, so the test of the time-average uses
    the effective sample size N_eff of the NEES series: N_eff x mean ~ chi2(N_eff x dim) under
    consistency (1 % per flight, split over the groups). Reported as *overconfident* when
    NEES / dim >= 1.5 and the test rejects, and as "overconfident in a direction
    no sensor sees" when the NEES ratio is more than 3x the NIS ratio of the sensor measuring the
    same states.

    Why it matters
    --------------
    NIS can only judge what a sensor measures; NEES judges the state itself. A filter can pass
    every NIS test and still be overconfident in a state the sensors do not observe well (a
    height drift between baro fixes, a velocity the position fixes only constrain slowly).

    Example
    -------
    Process noise 10x too small: position NEES ratio 6.2 (band [2.6, 3.5] per 1 s window) while the
    GNSS position NIS ratio is 1.2.

    Fix
    ---
    Raise the process noise of the states in question (PX4 ``EKF2_ACC_NOISE``, ArduPilot
    ``EK3_ACC_P_NSE``), suggested x sqrt(NEES ratio) capped at 3x; the NIS of the sensors will not
    show it. The report's top-level ``nees`` block holds the numbers (``nees_summary``).
    """

    code = "EKF601"
    name = "nees-overconfident"
    scope = "log"

    def run(self, ctx):
        summary = nees_summary(ctx.log, ctx.config)
        if summary is None:
            return []
        findings = []
        px4 = ctx.log.autopilot == "PX4" or any(k.startswith("EKF2_") for k in ctx.log.parameters)
        param = "EKF2_ACC_NOISE" if px4 else ("EK2_ACC_P_NSE" if ctx.log.estimator == "EKF2" else "EK3_ACC_P_NSE")
        cur = ctx.log.parameters.get(param)
        for group, g in summary["groups"].items():
            if g["verdict"] != "overconfident":
                continue
            nis_ratio = g["nis_ratio"]
            unseen = nis_ratio is not None and g["nees_ratio"] > 3 * max(nis_ratio, 1.0)
            factor = min(3.0, math.sqrt(g["nees_ratio"]))
            msg = (f"{group} NEES (EKF {summary.get('instance')}, {g['dim']} states, diagonal of P): "
                   f"mean {g['nees_mean']:.2f} = {g['nees_ratio']:.2f} x dim; {g['windows_high']} of {g['windows']} "
                   f"windows above the band {g['band']}")
            if unseen:
                msg += (f"; the {g['nis_sensor']} NIS ratio is only {nis_ratio:.2f}: overconfident in a direction "
                        "no sensor sees")
            fix = Fix(param, cur, round(cur * factor, 4) if cur is not None else None,
                      f"the filter's {group} covariance is {g['nees_ratio']:.1f}x too small against truth; raise the "
                      f"process noise by sqrt(NEES ratio) = {factor:.2f} (capped at 3x)")
            msg += f" (truth: {summary['truth']}; a frame or clock mismatch between truth and the EKF also inflates NEES)"
            findings.append(self.finding("warn", msg, fix=fix))
        return findings
