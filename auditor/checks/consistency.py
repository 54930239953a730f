"""NIS consistency checks (EKF1xx)."""

from __future__ import annotations

import math

import numpy as np

from ..stats.bias import median
from ..stats.consistency import nis_per_axis
from .base import Check, Fix, register


def _noise_fix(ctx, effect: float, what: str) -> Fix:
    """Scale the sensor's noise parameter by sqrt(effect): the effect (median NIS over the median of
    chi2(dof)) estimates the factor S is off by, so R scaled by it (the noise sd by its root) makes S match."""
    s = ctx.stream
    param = s.noise_param
    current = ctx.log.parameters.get(param) if param else None
    suggested = None
    if current is not None:
        suggested = round(current * math.sqrt(effect), 4)
    why = (f"the innovations are {math.sqrt(effect):.2f}x the size the filter predicted ({what}); "
           f"scaling the measurement noise by sqrt(effect) = {math.sqrt(effect):.2f} makes S match. "
           "If the sensor itself is healthy and the excess comes from the prediction, raise process "
           "noise instead (see the whiteness and bias findings).")
    return Fix(param=param, current=current, suggested=suggested, why=why)


def _span_text(spans) -> str:
    if not spans:
        return ""
    parts = [f"{a:.1f}-{b:.1f} s" for a, b in spans[:4]]
    more = f" and {len(spans) - 4} more" if len(spans) > 4 else ""
    return " during " + ", ".join(parts) + more


def _verdict_finding(check: Check, ctx, verdict: str) -> list:
    """The finding of a stream whose NIS verdict is ``verdict``, with its spans and noise fix."""
    rec = ctx.record
    if rec.verdict != verdict:
        return []
    ev = ctx.evaluation
    high = verdict == "overconfident"
    spans = ev.window_spans(ev.win_mean > ev.win_high if high else ev.win_mean < ev.win_low)
    effect = rec.effect
    size = (f"S too small by {effect:.2f}x" if high else f"S too large by {1 / max(effect, 1e-9):.2f}x")
    count = rec.windows_high if high else rec.windows_low
    msg = (f"{rec.sensor} (EKF {rec.instance}): median NIS {effect:.3g}x that of chi2({rec.dof}) "
           f"({size}; mean NIS {rec.nis_mean:.3g}); {count} of {rec.windows} windows of "
           f"{rec.window} samples {'above' if high else 'below'} the band {rec.nis_band} "
           f"(p = {rec.p_high if high else rec.p_low:.1e}){_span_text(spans)}")
    return [check.finding("fail" if high else "warn", msg, sensor=rec.sensor, instance=rec.instance,
                          t_start=spans[0][0] if spans else None, t_end=spans[-1][1] if spans else None,
                          spans=spans, fix=_noise_fix(ctx, effect, verdict))]


@register
class NisOverconfident(Check):
    """What it detects
    ----------------
    The filter's innovations are larger than the innovation variance S it predicted: the windowed
    mean NIS (nu^T S^-1 nu averaged over N samples) lies above the two-sided chi-square band
    [chi2_{a/2}(N k)/N, chi2_{1-a/2}(N k)/N] in significantly more windows than the band's own
    false-alarm rate allows (binomial test, per-flight false alarm ${FAMILY_ALPHA_PCT} %, split over the
    sensors), and the effect size (median NIS over the median of chi2(dof)) is at least ${MIN_EFFECT}.

    Why it matters
    --------------
    An overconfident filter believes its estimate more than it should: it shrinks its covariance,
    gates out good measurements, and fails silently when a sensor drops out. It is the failure mode
    a tight covariance hides.

    Example
    -------
    GNSS position with EKF2_GPS_P_NOISE claimed 3x too small: NIS mean 18 for dim 2 (ratio 9),
    40 of 42 windows above [1.484, 2.591].

    Fix
    ---
    Raise the measurement noise by sqrt(effect) (PX4 ``EKF2_*_NOISE``, ArduPilot
    ``EK3_*_M_NSE``/``EK2_*_NOISE``), or, when the whiteness check shows correlated innovations,
    raise the process noise or fix the model instead. Fix safety: a faulty sensor (glitches,
    multipath) also inflates NIS; check the gating findings before inflating R. When the windows
    above the band are glitch bursts on a stream consistent outside them (EKF402), the finding is
    only *info* and suggests no noise change.
    """

    code = "EKF101"
    name = "nis-overconfident"
    needs = ("glitches",)

    def run(self, ctx):
        out = _verdict_finding(self, ctx, "overconfident")
        g = ctx.evidence("glitches") if out else None
        if g is not None:
            # the windows above the band hold the glitch bursts (EKF402), the rest is consistent:
            # inflating R would weaken the filter on every good sample
            f = out[0]
            f.severity = "info"
            f.message += (f"; the excess is {len(g.runs)} glitch burst(s) (EKF402): outside them the stream is "
                          f"consistent (median window NIS {g.ratio:.2f} x dim)")
            f.fix = Fix(None, None, None, "the excess NIS is the glitch bursts, not the noise level: keep the "
                        "measurement noise (see EKF402 for the gate)")
        return out


@register
class NisUnderconfident(Check):
    """What it detects
    ----------------
    The innovations are smaller than the predicted variance S: the windowed mean NIS lies below
    the chi-square band in significantly more windows than chance allows, and the effect size
    (median NIS over the median of chi2(dof)) is at most 1 / ${MIN_EFFECT}.

    Why it matters
    --------------
    An underconfident filter throws information away: it weights the sensor too little, reacts
    late, and its gate is too wide to reject glitches. No existing log tool can see this, because
    they only threshold large test ratios.

    Example
    -------
    Barometer with EKF2_BARO_NOISE set 3x too large: NIS mean 0.11 for dim 1.

    Fix
    ---
    Lower the measurement noise by sqrt(effect) (``EKF2_*_NOISE``, ``EK3_*_M_NSE``).
    Fix safety: a sensor whose reported accuracy is pessimistic (GNSS ``hacc``/``sacc``) drives R
    above the parameter; lowering the parameter then has no effect.
    """

    code = "EKF102"
    name = "nis-underconfident"

    def run(self, ctx):
        return _verdict_finding(self, ctx, "underconfident")


@register
class TestRatioMismatch(Check):
    """What it detects
    ----------------
    The NIS re-derived from the logged innovation and variance disagrees with the autopilot's own
    test ratio: per axis NIS_i should equal test_ratio_i x gate^2 (PX4 aid sources), or the max
    over axes where only that is logged. A systematic ratio means the gate parameter read from
    the log is not the gate the firmware used (changed in flight, hard-coded, or clamped); a
    scattered mismatch means a logging quirk (values from different EKF updates).

    Why it matters
    --------------
    Every statistic here rests on reading nu and S correctly. A mismatch is reported, never
    silently ignored: either the gate is wrong (so are rejection re-checks) or the log's streams
    are not what they claim.

    Example
    -------
    ``EKF2_GPS_P_GATE`` = 5 in the parameters, but the logged ratios imply a gate of 3.0.

    Fix
    ---
    No tuning change: check the gate parameter history (in-flight changes) and the logging
    profile. The finding names the gate the data implies.
    """

    code = "EKF103"
    name = "test-ratio-mismatch"

    def run(self, ctx):
        s = ctx.stream
        if s.nis_kind != "per_axis" or s.gate is None or s.test_ratio_kind in ("none", "pooled"):
            return []
        per_axis = nis_per_axis(s.innovation, s.innovation_variance)
        if s.test_ratio_kind == "max_over_axes":
            # element j holds the max over axes j .. (next logged element - 1)
            logged = np.isfinite(s.test_ratio).any(axis=0)
            cols = list(np.flatnonzero(logged)) + [s.dim]
            derived = np.full_like(per_axis, np.nan)
            for a, b in zip(cols[:-1], cols[1:]):
                derived[:, a] = np.nanmax(per_axis[:, a:b], axis=1)
        else:
            derived = per_axis
        expected = s.test_ratio * s.gate**2
        ok = np.isfinite(expected) & np.isfinite(derived) & (derived > 1e-6) & (expected > 1e-6)
        if ok.sum() < 10:
            return []
        ratio = derived[ok] / expected[ok]
        rel = np.abs(ratio - 1)
        bad_fraction = float(np.mean(rel > 0.05))
        median_ratio = float(median(ratio))
        if abs(median_ratio - 1) > 0.05:
            implied = s.gate * math.sqrt(median_ratio)
            msg = (f"{s.sensor} (EKF {s.instance}): re-derived NIS is {median_ratio:.2f}x test_ratio x gate^2 "
                   f"on {int(ok.sum())} samples: the data imply a gate of {implied:.2f} sigma, the log's "
                   f"{s.gate_param} gives {s.gate:.2f}")
            return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance,
                                 fix=Fix(s.gate_param, s.gate, round(implied, 3),
                                         "the gate the firmware applied differs from the parameter read "
                                         "from the log; check in-flight parameter changes"))]
        if bad_fraction > 0.1:
            msg = (f"{s.sensor} (EKF {s.instance}): re-derived NIS disagrees with test_ratio x gate^2 by more "
                   f"than 5 % on {bad_fraction:.0%} of {int(ok.sum())} samples (logging quirk: innovation, "
                   "variance and ratio logged from different EKF updates)")
            return [self.finding("info", msg, sensor=s.sensor, instance=s.instance)]
        return []
