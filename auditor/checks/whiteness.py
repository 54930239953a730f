"""Whiteness (EKF2xx): are the normalised innovations uncorrelated in time?"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..stats.bias import effective_sample_size
from ..stats.distributions import chi2_sf
from ..stats.whiteness import VarianceRatio, Whiteness, acf_shape, variance_ratio, whiteness
from .base import Check, Fix, evidence, register
from .bias import bias_fix
from .common import ANGLE_SENSORS, axis_alpha, diagnose, family_alpha, param, process_noise_param, rounded
from .rows import Rows
from .thresholds import (MAX_DECIMATED_HZ, MAX_NOISE_FACTOR, MIN_RHO, MIN_RHO_FLAGGED, MIN_TAU_INT, MIN_VARIANCE_RATIO,
                         VR_HORIZON_S)
from .timing import diagnosed_delay


@dataclass
class WhitenessEvidence:
    """The per-axis whiteness tests of one stream (on its rows outside glitch bursts)."""

    rows: Rows
    alpha: float                                 # Ljung-Box alpha per axis
    per_axis: list[dict]                         # the record's ``whiteness.per_axis`` entries
    bad: list[tuple[int, Whiteness, float]]      # (axis, test, N/N_eff) of the non-white axes
    notes: list[str]
    vr_alpha: float = float("nan")               # variance-ratio alpha per test (axes + pooled)
    pooled: dict | None = None                   # the variance-ratio test pooled over the axes
    vr: dict[int, VarianceRatio] = field(default_factory=dict)   # per axis

    @property
    def non_white(self) -> bool:
        return bool(self.bad)

    @property
    def by_variance_ratio(self) -> bool:
        """Non-white only by the variance-ratio test (a long tail of small correlations)."""
        return bool(self.bad) and all(self.per_axis[a]["by"] == "variance_ratio" for a, _, _ in self.bad)


def _p(p: float) -> float | None:
    """A p-value for the record: unrounded (they span many decades), None when not computed."""
    return float(p) if np.isfinite(p) else None


def _pooled(tests: list[VarianceRatio]) -> VarianceRatio | None:
    """Axes pooled: ``sum dof_a VR_a / sum dof_a``, null ``chi2(sum dof) / sum dof`` (independent axes)."""
    ok = [v for v in tests if np.isfinite(v.vr) and np.isfinite(v.dof)]
    if len(ok) < 2:
        return None
    dof = float(sum(v.dof for v in ok))
    vr = float(sum(v.dof * v.vr for v in ok)) / dof
    return VarianceRatio(vr, ok[0].m, ok[0].seconds, dof, float(chi2_sf(max(vr, 0.0) * dof, dof)),
                         int(sum(v.n for v in ok)))


@evidence("whiteness", needs=("rows_outside_bursts",))
def whiteness_tests(ctx) -> WhitenessEvidence | None:
    """Ljung-Box, N/N_eff and the variance ratio per axis, with the non-white decision.

    The whiteness family's alpha is split (Bonferroni) in two halves: Ljung-Box per axis, and the
    variance-ratio tests (one per axis plus one pooled over the axes). None: stream not evaluated.
    """
    rec = ctx.record
    if not ctx.evaluation.evaluated:
        return None
    rows = ctx.evidence("rows_outside_bursts")
    y, seg = rows.y, rows.seg
    dim = ctx.stream.dim
    alpha = axis_alpha(ctx) / 2
    vr_alpha = family_alpha(ctx) / 2 / (dim + (dim > 1))
    flagged = rec.verdict in ("overconfident", "underconfident")
    min_rho = MIN_RHO_FLAGGED if flagged else MIN_RHO
    m = max(2, int(round(VR_HORIZON_S * rec.rate_hz))) if rec.rate_hz else 10
    per_axis, bad, notes, vrs = [], [], [], {}
    for a in range(dim):
        w = whiteness(y[:, a], seg, rec.rate_hz, decimated=ctx.stream.rate_note)
        if a == 0:
            notes = list(w.notes)
            if rec.rate_hz and rec.rate_hz < MAX_DECIMATED_HZ:
                notes.append(f"a slowly varying error (process noise too small) adds to the variance ratio in "
                             f"proportion to the samples per {VR_HORIZON_S:g} s sum ({m} here): a lag a full-rate "
                             f"log shows can stay below the {MIN_VARIANCE_RATIO:g}x effect at this rate")
        n_eff, _ = effective_sample_size(y[:, a], seg)
        tau = w.n / max(n_eff, 1.0)
        vr = vrs[a] = variance_ratio(y[:, a], m, seg, rec.rate_hz)
        significant = bool(np.isfinite(w.p_value) and w.p_value < alpha)
        effect = w.max_abs_rho >= min_rho or (not flagged and tau >= MIN_TAU_INT)
        # a lagging state error adds a small positive correlation at every lag: the variance ratio
        # sums them (a wrong R already flagged by NIS colours the innovations the same way: not here)
        by_vr = (not flagged and np.isfinite(vr.p_value) and vr.p_value < vr_alpha and vr.vr >= MIN_VARIANCE_RATIO)
        non_white = (significant and effect) or by_vr
        per_axis.append({"axis": ctx.stream.axes[a], "ljung_box": round(float(w.ljung_box), 3),
                         "ljung_box_p": float(w.p_value), "breach_fraction": round(w.breach_fraction, 3),
                         "shape": w.shape, "rho1": round(float(np.nan_to_num(w.rho[0])), 3),
                         "max_abs_rho": round(w.max_abs_rho, 3), "tau_int": round(float(tau), 2),
                         "lags": w.lags, "variance_ratio": rounded(vr.vr, 3), "variance_ratio_p": _p(vr.p_value),
                         "white": not non_white,
                         "by": None if not non_white else ("ljung_box" if significant and effect else "variance_ratio")})
        if non_white:
            bad.append((a, w, tau))
    pooled = _pooled(list(vrs.values())) if dim > 1 else None
    pooled_rec = None
    if pooled is not None:
        hit = (not flagged and pooled.p_value < vr_alpha and pooled.vr >= MIN_VARIANCE_RATIO)
        pooled_rec = {"variance_ratio": rounded(pooled.vr, 3), "p": _p(pooled.p_value),
                      "dof": rounded(pooled.dof, 1), "non_white": bool(hit)}
        if hit and not bad:
            # the axes together: report the axis that carries most of the excess
            a = max(vrs, key=lambda i: np.nan_to_num(vrs[i].vr))
            w = whiteness(y[:, a], seg, rec.rate_hz, decimated=ctx.stream.rate_note)
            per_axis[a]["white"], per_axis[a]["by"] = False, "variance_ratio"
            bad.append((a, w, per_axis[a]["tau_int"]))
    return WhitenessEvidence(rows=rows, alpha=alpha, per_axis=per_axis, bad=bad, notes=notes, vr_alpha=vr_alpha,
                             pooled=pooled_rec, vr=vrs)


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
    The normalised innovations nu/sqrt(S) of an axis are autocorrelated, by either of two tests
    sharing the whiteness family's alpha (per-flight ${FAMILY_ALPHA_PCT} % split over streams and test
    families; half to each test, Bonferroni):

    * Ljung-Box: Q = N(N+2) sum_k rho_k^2/(N-k) over lags up to about 3 s of samples rejects
      whiteness at alpha / 2 / axes, **and** the effect is substantial: some |rho_k| >= ${MIN_RHO}, or the
      integrated autocorrelation time N/N_eff >= ${MIN_TAU_INT}. When the NIS verdict already flags the
      stream, |rho| >= ${MIN_RHO_FLAGGED} is required (a mis-sized R alone colours the innovations mildly).
    * Variance ratio (Lo-MacKinlay): the variance of sums of ${VR_HORIZON_S} s of normalised innovations
      over what S claims for them, VR = 1 + 2 sum_k (1 - k/m) rho_k, is at least ${MIN_VARIANCE_RATIO} (the
      NIS effect threshold, on the ${VR_HORIZON_S} s average) and significant against its scaled chi-square
      null at alpha / 2 / (axes + 1), per axis or with the axes pooled; only on streams the NIS
      verdict does not already flag. This is the test for process noise too small: the filter
      lags a slowly varying state error, which adds the same small positive correlation at every
      lag; Ljung-Box squares those and spreads them over its lags, the variance ratio adds them.

    Lag products are never formed across a data gap. The shape is named: slowly decaying positive tail (unmodelled bias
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
    Ljung-Box p = 1e-40, while the NIS ratio is only 1.2. Or, accelerometer process noise 10x too
    small on a 90 s flight: barometer innovations with rho_k about 0.1 at every lag (Ljung-Box
    misses it) but 5 s sums varying 3x what S claims (variance ratio p = 1e-7).

    Fix
    ---
    When the same instance's heading is biased (EKF301), GNSS and heading non-whiteness is traced
    to it and the fix is the compass. When EKF501 finds a delay, the fix is the delay parameter.
    Otherwise, decaying tail: raise the process noise driving the observed states (PX4 ``EKF2_ACC_NOISE`` /
    ``EKF2_GYR_NOISE``, ArduPilot ``EK3_ACC_P_NSE`` / ``EK3_GYRO_P_NSE``); the suggestion scales it
    by sqrt(max(N/N_eff, VR)), capped at ${MAX_NOISE_FACTOR}x. Lag 1 only: check the sensor delay (EKF5xx). Oscillating:
    find the periodic source (vibration, lever arm, control loop) - no noise parameter fixes it.
    On real receivers GNSS position noise is itself time-correlated; then raising the GNSS noise
    is the conservative alternative. At low logging rates (2 Hz) short correlations are invisible:
    the record's ``notes`` say so.
    """

    code = "EKF201"
    name = "innovations-not-white"
    needs = ("whiteness", "delay", "heading_bias")

    def run(self, ctx):
        rec = ctx.record
        wt = ctx.evidence("whiteness")
        if wt is None:
            return []
        t = wt.rows.t
        per_axis, bad = wt.per_axis, wt.bad
        worst = min(per_axis, key=lambda e: e["ljung_box_p"] if np.isfinite(e["ljung_box_p"]) else 1.0)
        rec.evidence["whiteness"] = {
            "ljung_box_p": worst["ljung_box_p"], "breach_fraction": max(e["breach_fraction"] for e in per_axis),
            "shape": (max(bad, key=lambda b: b[1].max_abs_rho)[1].shape if bad else "white"),
            "white": not bad, "alpha": wt.alpha, "per_axis": per_axis, "notes": wt.notes,
            "variance_ratio_alpha": wt.vr_alpha, "variance_ratio_s": VR_HORIZON_S, "pooled": wt.pooled,
        }
        if not bad:
            return []
        diagnose(rec, "non_white")
        a, w, tau = max(bad, key=lambda b: b[1].max_abs_rho)
        shape = acf_shape(w.rho, w.band, min_rho=0.1)     # the shape of a long tail of small rho too
        rec.evidence["whiteness"]["shape"] = shape
        axes = ", ".join(ctx.stream.axes[b[0]] for b in bad)
        msg = (f"{rec.sensor} (EKF {rec.instance}): innovations not white on {axes}: "
               f"rho_1 = {w.rho[0]:.2f}, max |rho| = {w.max_abs_rho:.2f} over {w.lags} lags, "
               f"N/N_eff = {tau:.1f}, Ljung-Box p = {w.p_value:.1e}, shape {shape}")
        vr = wt.vr.get(a)
        if vr is not None and np.isfinite(vr.vr):
            pool = f" (axes pooled {wt.pooled['variance_ratio']:.2f}, p = {wt.pooled['p']:.1e})" if wt.pooled else ""
            msg += (f"; {VR_HORIZON_S:g} s sums vary {vr.vr:.2f}x what S claims (variance ratio, "
                    f"p = {vr.p_value:.1e}){pool}")
        vr_factor = float(np.nan_to_num(vr.vr)) if vr is not None else 1.0
        severity = "warn"
        s = ctx.stream
        slow = shape in ("decaying", "other", "white")
        if slow and rec.verdict == "underconfident":
            # correlated AND smaller than S: coloured sensor noise covered by an inflated R - the
            # usual, safe compromise (real GNSS and baro); not a reason to raise Q
            severity = "info"
            repair = Fix(s.noise_param, param(ctx.log, s.noise_param), None,
                         "the innovations are time-correlated but smaller than S: the sensor's noise is coloured "
                         "(GNSS and baro errors wander) and the measurement noise is inflated to cover it; keep "
                         "it unless the filter visibly lags the vehicle (see the delay and NEES findings)")
        elif slow and (delay := diagnosed_delay(ctx)) is not None:
            cur = param(ctx.log, s.delay_param)
            repair = Fix(s.delay_param, cur, round(cur + 1000 * delay, 1) if cur is not None else None,
                         f"the correlation comes with an uncompensated delay of {1000 * delay:.0f} ms (EKF501): "
                         "set the delay first, then re-check whiteness before touching the process noise")
        elif slow and (s.sensor.startswith("gnss") or s.sensor in ANGLE_SENSORS) and \
                (hb := ctx.evidence("heading_bias")) is not None:
            heading, b = hb
            repair = bias_fix(heading.log, heading.stream, [b.mean], [0])
            if s.sensor in ANGLE_SENSORS:
                lead = ("the heading innovations are correlated because they carry a constant offset that the "
                        "filter keeps absorbing and losing again with every manoeuvre (EKF301). ")
            else:
                lead = (f"the GNSS innovations follow the manoeuvres because the heading is biased by "
                        f"{math.degrees(-b.mean):+.1f} deg (EKF301 on {heading.stream.sensor}): a yaw error turns "
                        "the accelerometer's thrust into the wrong direction. ")
            repair.why = lead + "Fix the heading first: " + repair.why
        elif slow:
            name = process_noise_param(ctx.log, s.sensor)
            cur = param(ctx.log, name)
            factor = float(min(MAX_NOISE_FACTOR, math.sqrt(max(tau, vr_factor, 1.0))))
            repair = Fix(name, cur, round(cur * factor, 4) if cur is not None else None,
                         f"a slowly decaying positive autocorrelation means the filter lags a slowly varying "
                         f"error it believes cannot happen; raising the process noise by sqrt(max(N/N_eff, "
                         f"variance ratio)) = {factor:.2f} lets it follow (a first step: the lag shrinks as Q "
                         f"grows, re-check after the change). If the sensor's own noise is time-correlated "
                         f"(real GNSS), raise {s.noise_param} instead.")
        elif shape == "lag1":
            repair = Fix(s.delay_param, param(ctx.log, s.delay_param), None,
                         "a large lag-1 correlation alone is the signature of a one-step timing error or a "
                         "slightly wrong process noise; see the time-delay check (EKF501) for the estimate")
        else:
            period = _dominant_period(w.rho, rec.rate_hz)
            ptxt = f" with a period of about {period:.2f} s" if period else ""
            msg += ptxt
            repair = Fix(None, None, None,
                         f"an oscillating autocorrelation{ptxt} is an unmodelled periodic dynamic (vibration "
                         f"aliasing, an antenna lever arm rotating with the vehicle, a control-loop "
                         f"oscillation); no noise parameter fixes it: find and model or remove the source")
        return [self.finding(severity, msg, sensor=rec.sensor, instance=rec.instance,
                             t_start=float(t[0]), t_end=float(t[-1]), fix=repair)]
