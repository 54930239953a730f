"""EKF303 heading error: the compass's heading error with its interval, from what the filter
cannot hide (GNSS velocity against the rotated acceleration, the compass-free GSF yaw).

The statistics are :mod:`auditor.stats.heading`; this module picks the log's signals
(the ``heading_error`` evidence) and turns the estimate into a diagnosis and a fix.
"""

from __future__ import annotations

import math

import numpy as np

from ..engine import air_samples, segments
from ..stats.bias import zero_mean_test
from ..stats.heading import YawError, angle_offset, combine, compass_error, yaw_error_from_velocity
from .base import Check, Fix, evidence, register
from .common import diagnose, family_alpha, is_px4, rounded
from .thresholds import (
    GSF_BLOCK_S, HEADING_HIGHPASS_S, MIN_BIAS_ROWS, MIN_HEADING_ERROR_DEG, ORIENTATION_ERROR_DEG,
)
from .timing import _lever_features, _observation


@evidence("heading_error", needs=("rows", "rows_outside_bursts"))
def heading_error(ctx) -> dict | None:
    """The filter's yaw error estimates (GNSS velocity, GSF yaw) and the heading innovation's mean
    for a heading stream, ``{"yaw_error": [YawError], "innovation": BiasTest}``; None when neither
    estimate is possible (no GNSS velocity with the filter's NED acceleration, no GSF yaw)."""
    log, s = ctx.log, ctx.stream
    if s.sensor != "heading" or not ctx.evaluation.evaluated:
        return None
    estimates: list[YawError] = []
    vctx = ctx.peer("gnss_vel")
    mo = log.motion
    if vctx is not None and vctx.stream.dim >= 2 and not vctx.record.reason and mo is not None \
            and mo.acceleration_ned is not None and len(mo.time_us) > 20:
        z, _ = _observation(vctx, [0, 1])
        rows = vctx.evidence("rows")
        if z is not None and len(rows.t) >= MIN_BIAS_ROWS:
            tm = mo.time_us * 1e-6
            est = yaw_error_from_velocity(rows.t, z, tm, np.nan_to_num(mo.acceleration_ned[:, :2]),
                                          weights=1.0 / rows.S[:, :2], segment=rows.seg,
                                          lever=_lever_features(vctx, rows.t), highpass_s=HEADING_HIGHPASS_S)
            if est.ok:
                estimates.append(est)
    st = log.states.get(s.instance)
    if st is not None and st.gsf_yaw is not None and st.yaw is not None:
        air = air_samples(log, st.time_us, ctx.config.include_ground) & np.isfinite(st.gsf_yaw)
        if air.sum() >= MIN_BIAS_ROWS:
            seg = segments(st.time_us[air], log.in_air, ctx.config.gap_factor)
            var = st.gsf_yaw_var[air] if st.gsf_yaw_var is not None else None
            est = angle_offset(st.time_us[air] * 1e-6, st.yaw[air], st.gsf_yaw[air], var, seg, block_s=GSF_BLOCK_S,
                               source="gsf_yaw", corr_s=GSF_BLOCK_S / 2)
            if est.ok:
                estimates.append(est)
    r = ctx.evidence("rows_outside_bursts")
    if not estimates or len(r.t) < MIN_BIAS_ROWS:
        return None
    return {"yaw_error": estimates, "innovation": zero_mean_test(r.nu[:, 0], r.S[:, 0], r.seg)}


def _deg(x):
    return None if x is None or not np.isfinite(x) else round(math.degrees(x), 3)


@register
class HeadingError(Check):
    """What it detects
    ----------------
    A compass heading error (a declination-like constant offset, a compass mounted rotated, a
    mis-calibration) even where the filter has absorbed it into its yaw and the heading
    innovations look small. The heading innovation only shows the part the filter did not follow:
    ``nu_psi = psi_hat - psi_mag = eps - b`` (``eps`` the filter's yaw error, ``b`` the compass's).
    ``eps`` is estimated from what the compass does not touch: the GNSS velocity against the
    filter's own NED acceleration, whose rotation by the yaw error shows as a component along the
    acceleration rotated by 90 degrees (fitted jointly with the delay and the lever arm, block
    bootstrap spread), and, where logged, the compass-free Gaussian-sum yaw (GSF) against the
    filter's yaw (Huber mean, ${GSF_BLOCK_S} s batch-means standard error; on a flight too short for three
    batches, the error of the mean of a Gauss-Markov error with the GSF's logged variance and half that
    correlation time); the two are combined by inverse variance. The
    compass error is ``b = eps - mean(nu_psi)`` with the variances added. It is reported, as a
    ``biased`` heading, when its interval at the stream's alpha excludes zero **and** |b| >=
    ${MIN_HEADING_ERROR_DEG} deg. Math in ``auditor/stats/heading.py``.

    Why it matters
    --------------
    A heading error turns every acceleration into the wrong direction: the GNSS velocity and
    position innovations grow in manoeuvres and look non-white or overconfident, position holds
    drift in circles ("toilet bowling"), and the filter may reject good GNSS fixes.

    Example
    -------
    Compass reading 5 deg high on a 90 s flight with turns: heading innovation mean -0.9 deg, filter
    yaw error +4.1 deg (GNSS velocity), compass error +5.0 deg, interval [+3.4, +6.6] deg; suggested
    ``EKF2_MAG_DECL`` 0 -> -5.0 deg.

    Fix
    ---
    Up to ${ORIENTATION_ERROR_DEG} deg: correct the declination (PX4 ``EKF2_MAG_DECL`` in degrees, ArduPilot
    ``COMPASS_DEC`` in radians; suggested = current - error) or recalibrate the compass. PX4 with
    ``EKF2_DECL_TYPE`` bit 0 set takes the declination from its world magnetic model and
    overwrites ``EKF2_MAG_DECL``: then recalibrate (and check for local magnetic interference)
    instead. Beyond ${ORIENTATION_ERROR_DEG} deg: check the compass orientation (PX4 ``CAL_MAG0_ROT``, ArduPilot
    ``COMPASS_ORIENT``).
    """

    code = "EKF303"
    name = "heading-error"
    needs = ("heading_error",)

    def run(self, ctx):
        rec, s = ctx.record, ctx.stream
        ev = ctx.evidence("heading_error")
        if ev is None:
            return []
        eps = combine(ev["yaw_error"], "filter yaw error")
        bt = ev["innovation"]
        b = compass_error(eps, bt.mean, bt.stderr, max(bt.n_eff - 1.0, 1.0), bt.n)
        alpha = family_alpha(ctx)
        lo, hi = b.interval(alpha) if b.ok else (float("nan"), float("nan"))
        found = bool(b.ok and (lo > 0 or hi < 0) and abs(math.degrees(b.value)) >= MIN_HEADING_ERROR_DEG)
        rec.evidence["heading_error"] = {
            "compass_error_deg": _deg(b.value), "interval_deg": [_deg(lo), _deg(hi)], "alpha": alpha,
            "p_value": b.p_value(), "filter_yaw_error_deg": _deg(eps.value), "filter_yaw_error_sd_deg": _deg(eps.sd),
            "innovation_mean_deg": _deg(bt.mean), "innovation_se_deg": _deg(bt.stderr),
            "sources": [{"source": e.source, "yaw_error_deg": _deg(e.value), "sd_deg": _deg(e.sd), "n": e.n}
                        for e in ev["yaw_error"]],
            "biased": found,
        }
        if not found:
            return []
        diagnose(rec, "biased")
        deg = math.degrees(b.value)
        srcs = ", ".join(f"{e.source} {math.degrees(e.value):+.1f} deg" for e in ev["yaw_error"])
        msg = (f"{s.sensor} (EKF {s.instance}): the compass heading is off by {deg:+.1f} deg "
               f"(interval {math.degrees(lo):+.1f} to {math.degrees(hi):+.1f} deg, p = {b.p_value():.1e}): "
               f"the filter's yaw is off by {math.degrees(eps.value):+.1f} deg ({srcs}) and the heading "
               f"innovation mean is only {math.degrees(bt.mean):+.1f} deg, the part the filter did not absorb")
        t = ctx.evaluation.time_s
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=float(t[0]),
                             t_end=float(t[-1]), fix=_fix(ctx, b.value))]


def _fix(ctx, b_rad: float) -> Fix:
    """Declination (small error) or compass orientation (large error); b = psi_mag - psi."""
    params = ctx.log.parameters
    px4 = is_px4(ctx.log)
    deg = math.degrees(b_rad)
    if abs(deg) > ORIENTATION_ERROR_DEG:
        param = "CAL_MAG0_ROT" if px4 else "COMPASS_ORIENT"
        return Fix(param, params.get(param), None,
                   f"a {deg:+.0f} deg heading error is more than a calibration leaves: check that the compass "
                   f"orientation ({param}) matches how it is mounted, then recalibrate")
    if px4:
        param, cur = "EKF2_MAG_DECL", params.get("EKF2_MAG_DECL")
        sug = None if cur is None else round(cur - deg, 2)
        why = (f"the compass reads {deg:+.1f} deg against the true heading: set the declination to current - "
               "error, or recalibrate the compass")
        if int(params.get("EKF2_DECL_TYPE", 0)) & 1:
            sug = None
            why = (f"the compass reads {deg:+.1f} deg against the true heading; EKF2_DECL_TYPE bit 0 makes PX4 take "
                   "the declination from its world magnetic model (overwriting EKF2_MAG_DECL), so recalibrate "
                   "the compass and look for magnetic interference near it")
        return Fix(param, cur, sug, why)
    param, cur = "COMPASS_DEC", params.get("COMPASS_DEC")
    return Fix(param, cur, None if cur is None else round(cur - b_rad, 4),
               f"the compass reads {deg:+.1f} deg against the true heading: set COMPASS_DEC (radians) to current - "
               "error (with COMPASS_AUTODEC = 0), or recalibrate the compass")
