"""Timing and geometry (EKF5xx): uncompensated sensor delays and unknown antenna lever arms."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..engine import interp_columns
from ..stats.delay import DelayEstimate, estimate_delay, integrate, motion_regression, unwrap_angle
from ..stats import distributions as dist
from ..stats.heading import euler_yaw_rate, quat_matrix
from .base import Check, Fix, evidence, register
from .common import ANGLE_SENSORS, diagnose, family_alpha, is_px4, param, rounded
from .thresholds import (
    DELAY_BLOCK_S, DELAY_BOOTSTRAP, DELAY_STEP_S, HIGHPASS_S, MAX_DECIMATED_HZ, MAX_DELAY_SHIFT_S, MIN_DELAY_S,
    LEVER_HIGHPASS_S, LEVER_POS_HIGHPASS_S, MIN_LEVER_M, MIN_YAW_DELAY_RATE_HZ,
)

#: delay-parameter units per second: every known delay parameter (PX4 ``EKF2_*_DELAY``, ArduPilot
#: ``GPS*_DELAY_MS``) is in milliseconds
DELAY_PARAM_PER_S = 1000.0


class StreamDelay(NamedTuple):
    """The delay estimate of a stream, what its observation is, and whether the reference is
    the IMU-propagated motion (unbiased) or the filter's own corrected output."""

    estimate: DelayEstimate
    observation: str
    unbiased: bool
    lever: DelayEstimate | None = None   # GNSS velocity: the delay fit with the yaw-only lever-arm nuisance


def _observation(ctx, dims):
    """Observation z of the used rows: logged, else the filter's state minus the innovation."""
    s = ctx.stream
    m = ctx.evaluation.mask
    # PX4 logs the GNSS position observation as latitude / longitude: the local position is the
    # filter's prediction minus the innovation
    if s.observation is not None and s.sensor != "gnss_pos" \
            and np.isfinite(s.observation[m][:, dims]).all(axis=1).mean() > 0.9:
        return s.observation[m][:, dims], "logged observation"
    st = ctx.log.states.get(s.instance)
    if st is None:
        return None, "no observation and no state history"
    t = s.time_us[m] * 1e-6
    ts = st.time_us * 1e-6
    dts = float(np.median(np.diff(ts))) if len(ts) > 1 else 1.0
    if s.sensor == "gnss_vel":
        x = st.velocity_ned[:, dims]
    elif s.sensor == "gnss_pos":
        x = st.position_ned[:, dims]
    elif s.sensor in ANGLE_SENSORS and st.yaw is not None:
        x = unwrap_angle(st.yaw)[:, None]
    else:
        return None, "no observation logged"
    if dts <= 0.02:
        # states at the filter rate are logged after the step's fusion: the prediction the
        # innovation was formed against is the state one step earlier propagated by one step,
        # extrapolated from the step before (the earlier state alone lags the motion by a step:
        # simulated heading read +10 ms late)
        pred = 2 * interp_columns(ts, x, t - dts) - interp_columns(ts, x, t - 2 * dts)
    else:
        pred = interp_columns(ts, x, t)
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
    if kind == "position":
        # the velocity reference integrated once more: the position the IMU alone propagates
        # (its drift is a slow curve the high-pass removes)
        got = _reference(ctx, "velocity")
        if got is None:
            return None
        tv, v, name, unbiased = got
        return tv, integrate(tv, np.asarray(v).reshape(len(tv), -1)), f"{name}, integrated", unbiased
    if kind == "yaw":
        if mo is not None and mo.angular_rate is not None and mo.angular_rate_time_us is not None \
                and len(mo.angular_rate_time_us) > 20:
            tr = mo.angular_rate_time_us * 1e-6
            order = np.argsort(tr)
            tr = tr[order]
            if st is not None and st.attitude is not None and np.isfinite(st.attitude).all(axis=1).mean() > 0.9:
                # the heading rate, not the body z rate (which reads cos(bank) low in turns)
                okq = np.isfinite(st.attitude).all(axis=1)
                q = interp_columns(st.time_us[okq] * 1e-6, st.attitude[okq], tr)
                psi_dot = np.nan_to_num(euler_yaw_rate(mo.angular_rate[order], q))
                return tr, integrate(tr, psi_dot[:, None]), "heading rate from the gyro and attitude, integrated", True
            return tr, integrate(tr, np.nan_to_num(mo.angular_rate[order, 2:3])), \
                "body yaw rate integrated (gyro)", True
        if st is not None and st.yaw is not None:
            return st.time_us * 1e-6, unwrap_angle(st.yaw)[:, None], "filter yaw history", False
    return None


def _lever_features(ctx, t):
    """(n, 2, 2) lever-arm signature of a yaw rotation for NE velocity: e = z - v ~ F @ (dx, dy)
    (the delay's nuisance: two coefficients cost the delay estimate little)."""
    mo = ctx.log.motion
    if mo is None or mo.angular_rate is None or mo.angular_rate_time_us is None or mo.yaw is None:
        return None
    order = np.argsort(mo.angular_rate_time_us)
    wz = interp_columns(mo.angular_rate_time_us[order] * 1e-6, mo.angular_rate[order, 2], t)[:, 0]
    psi = interp_columns(mo.time_us * 1e-6, unwrap_angle(mo.yaw), t)[:, 0]
    sp, cp = np.sin(psi), np.cos(psi)
    F = np.zeros((len(t), 2, 2))
    F[:, 0, 0], F[:, 1, 0] = -wz * sp, wz * cp     # dx (forward)
    F[:, 0, 1], F[:, 1, 1] = -wz * cp, -wz * sp    # dy (right)
    return F


def _body_lever_features(ctx, t, position: bool = False):
    """(n, 2, 3) full lever-arm signature for NE velocity, e = z - v ~ F @ (x, y, z): the antenna
    at body offset r moves at R (w x r) relative to the IMU (body rates w, logged attitude R);
    ``position``: the signature R r of the NE position instead. None where no attitude or 3-axis
    rate is logged. Beside the yaw term it carries the roll- and
    pitch-rate terms (a vertical offset in a roll, a forward one in a pitch) that the yaw-only form
    leaves in the residual: simulated 90 s flights, true velocity as reference, spread of the
    forward offset 0.32 m against 0.52 m yaw-only."""
    mo = ctx.log.motion
    st = ctx.log.states.get(ctx.stream.instance)
    if mo is None or mo.angular_rate is None or mo.angular_rate_time_us is None or st is None \
            or st.attitude is None or np.asarray(mo.angular_rate).reshape(len(mo.angular_rate), -1).shape[1] != 3 \
            or np.isfinite(st.attitude).all(axis=1).mean() <= 0.9:
        return None
    order = np.argsort(mo.angular_rate_time_us)
    w = interp_columns(mo.angular_rate_time_us[order] * 1e-6, mo.angular_rate[order], t)
    ok = np.isfinite(st.attitude).all(axis=1)
    q = interp_columns(st.time_us[ok] * 1e-6, st.attitude[ok], t)
    good = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    R = np.full((len(t), 3, 3), np.nan)
    R[good] = quat_matrix(q[good])
    if position:
        return R[:, :2, :].copy()
    return np.stack([np.einsum("nij,nj->ni", R, np.cross(w, e))[:, :2] for e in np.eye(3)], axis=2)


@evidence("delay", needs=("rows",))
def stream_delay(ctx) -> StreamDelay | None:
    """The delay estimate of a GNSS-velocity or heading stream (None for other sensors, or when
    the log has no observation or reference to align)."""
    s = ctx.stream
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
    if z is None or ref is None:
        return None
    tr, xr, rname, unbiased = ref
    rows = ctx.evidence("rows")
    F = None
    if kind == "velocity":
        xr = np.asarray(xr).reshape(len(tr), -1)[:, dims]
        F = _lever_features(ctx, rows.t) if len(dims) == 2 else None
    else:
        z = unwrap_angle(z[:, 0])[:, None]
        # a scale nuisance: the body z rate is the yaw rate times cos(roll) in banked turns
        F = interp_columns(tr, np.asarray(xr).reshape(len(tr), -1), rows.t)[:, :, None]
    w = 1.0 / rows.S[:, dims]
    est = estimate_delay(rows.t, z, tr, xr, max_shift_s=MAX_DELAY_SHIFT_S, step_s=DELAY_STEP_S,
                         highpass_s=HIGHPASS_S[kind], segment=rows.seg, weights=w, bootstrap=DELAY_BOOTSTRAP,
                         reference=rname, nuisance=F, block_s=DELAY_BLOCK_S)
    lever = est if F is not None and kind == "velocity" else None
    return StreamDelay(est, zsrc, unbiased, lever)


class LeverEstimate(NamedTuple):
    """The antenna offset (body x, y, z, m) the GNSS streams imply, its least-squares spread, and
    the estimate of each stream that went into it (``parts``: name -> (coef, sd)); ``coef`` and
    ``sd`` have 2 entries (x, y) where only the yaw-rate term could be fitted."""

    coef: np.ndarray
    sd: np.ndarray
    parts: dict


def _lever_refit(t, z, ref, seg, w, delay_s, F, highpass_s):
    """(coef, sd) of the lever-arm nuisance ``F`` refitted at ``delay_s`` (a grid of +-3 steps
    around it: the least-squares spread needs the curvature), or None."""
    tr, xr, rname, _ = ref
    fit = estimate_delay(t - delay_s, z, tr, xr, max_shift_s=3 * DELAY_STEP_S, step_s=DELAY_STEP_S,
                         highpass_s=highpass_s, segment=seg, weights=w, bootstrap=1, reference=rname,
                         nuisance=F, block_s=DELAY_BLOCK_S)
    if fit.coef is None or fit.coef_ls_sd is None:
        return None
    b, sd = np.asarray(fit.coef, float), np.asarray(fit.coef_ls_sd, float)
    return (b, sd) if np.all(np.isfinite(b)) and np.all(sd > 0) else None


@evidence("lever", needs=("delay", "rows", "rows_outside_bursts"))
def lever_estimate(ctx) -> LeverEstimate | None:
    """The antenna offset of the receiver of a GNSS velocity or position stream (one estimate per
    receiver, from both streams), or None where it cannot be fitted."""
    s = ctx.stream
    vctx = ctx if s.sensor == "gnss_vel" else ctx.peer("gnss_vel") if s.sensor == "gnss_pos" else None
    if vctx is None or vctx.stream.dim < 2 or not vctx.evaluation.evaluated:
        return None
    got = vctx.evidence("delay")
    if got is None or got.lever is None or not np.isfinite(got.estimate.delay_s):
        return None
    delay = got.estimate.delay_s
    parts = {}
    rows = vctx.evidence("rows")
    F3 = _body_lever_features(vctx, rows.t)
    if F3 is None:
        # no attitude: the yaw-only (x, y) signature fitted jointly with the delay
        if got.lever.coef is None or got.lever.coef_ls_sd is None:
            return None
        parts["velocity"] = (np.asarray(got.lever.coef, float)[:2], np.asarray(got.lever.coef_ls_sd, float)[:2])
    else:
        # the full (x, y, z) signature refitted at the delay found: as the delay's own nuisance its
        # roll and pitch terms cost the delay accuracy (simulated 2 Hz GNSS: 57 % found against 72 %)
        z, _ = _observation(vctx, [0, 1])
        ref = _reference(vctx, "velocity")
        if z is not None and ref is not None:
            xr = np.asarray(ref[1]).reshape(len(ref[0]), -1)[:, :2]
            fit = _lever_refit(rows.t, z, (ref[0], xr) + ref[2:], rows.seg, 1.0 / rows.S[:, :2], delay, F3,
                               LEVER_HIGHPASS_S)
            if fit is not None:
                parts["velocity"] = fit
        pos = _position_lever(vctx, delay)
        if pos is not None:
            parts["position"] = pos
    if not parts:
        return None
    k = min(len(b) for b, _ in parts.values())
    info = sum(1.0 / sd[:k] ** 2 for _, sd in parts.values())
    coef = sum(b[:k] / sd[:k] ** 2 for b, sd in parts.values()) / info
    return LeverEstimate(coef, 1.0 / np.sqrt(info), parts)


def _position_lever(vctx, delay_s):
    """(coef, sd) of the antenna offset from the receiver's NE positions against the IMU-propagated
    position, or None (no position stream, no IMU reference, no attitude)."""
    pctx = vctx.peer("gnss_pos")
    if pctx is None or not pctx.evaluation.evaluated or pctx.stream.dim < 2 or pctx.record.reason:
        return None
    ref = _reference(vctx, "position")
    if ref is None or not ref[3]:
        # only the filter's corrected output: it follows the antenna's position, hiding the offset
        return None
    prow = pctx.evidence("rows")
    rows = pctx.evidence("rows_outside_bursts")       # a position glitch is not a lever arm
    z, _ = _observation(pctx, [0, 1])
    if z is None:
        return None
    keep = np.isin(prow.t, rows.t)
    F = _body_lever_features(pctx, rows.t, position=True)
    if F is None:
        return None
    xr = np.asarray(ref[1]).reshape(len(ref[0]), -1)[:, :2]
    return _lever_refit(rows.t, z[keep], (ref[0], xr) + ref[2:], rows.seg, 1.0 / rows.S[:, :2], delay_s, F,
                        LEVER_POS_HIGHPASS_S)


def delay_interval(est: DelayEstimate, alpha: float, *, decimated: bool = False,
                   one_sided: bool = False) -> tuple[float, float]:
    """delay +- t_{q, dof} sd: the interval the diagnosis is tested on.

    ``sd`` is the nonlinear-least-squares spread (residual noise over the cost's curvature,
    ``dof`` = effective residual samples). On a decimated stream (logged slower than
    ``MAX_DECIMATED_HZ``) the logged samples are too sparse for that noise model (simulated
    GNSS at 2 Hz: its spread 26 ms against 44 ms seed to seed), so the wider of it and the block
    resampling spread (``blocks - 1`` dof) is used. ``one_sided``: only a positive delay can be
    diagnosed (no configured delay to be too large, or a corrected reference), so the test is
    one-sided at ``alpha`` and the interval is the two-sided one at ``2 alpha``.
    """
    sd, dof = est.sd_s, est.dof
    if decimated and np.isfinite(est.sd_resampled_s) and est.sd_resampled_s > sd:
        sd, dof = est.sd_resampled_s, est.blocks - 1
    if not (np.isfinite(sd) and np.isfinite(dof)) or est.blocks < 3:
        return float("nan"), float("nan")
    q = dist.t_ppf(1 - (alpha if one_sided else alpha / 2), dof)
    return est.delay_s - q * sd, est.delay_s + q * sd


def stream_interval(ctx, est: DelayEstimate, unbiased: bool) -> tuple[float, float]:
    """:func:`delay_interval` of a stream at its alpha: decimated by its logged rate, one-sided
    where :func:`delay_diagnosed` cannot diagnose a negative delay."""
    return delay_interval(est, family_alpha(ctx), decimated=(ctx.record.rate_hz or 0.0) < MAX_DECIMATED_HZ,
                          one_sided=one_sided(ctx, unbiased))


def one_sided(ctx, unbiased: bool) -> bool:
    """Only a positive delay can be diagnosed on this stream: no configured delay that could be
    too large (the data cannot be newer than the filter assumes), or a corrected reference."""
    cur = configured_delay_s(ctx)
    return not unbiased or cur is None or cur <= 0


def delay_diagnosed(est: DelayEstimate, lo: float, hi: float, current_s: float | None = None,
                    unbiased: bool = True) -> bool:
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


def configured_delay_s(ctx) -> float | None:
    """The stream's delay parameter in the log, in seconds (None when it has none)."""
    cur = param(ctx.log, ctx.stream.delay_param)
    return None if cur is None else float(cur) / DELAY_PARAM_PER_S


def diagnosed_delay(ctx) -> float | None:
    """The delay (s) EKF501 diagnoses on this stream (GNSS position: its velocity stream's), else
    None. ``ctx`` must declare the ``delay`` evidence."""
    if ctx.stream.sensor == "gnss_pos":
        ctx = ctx.peer("gnss_vel")
        if ctx is None or ctx.record.reason:
            return None
    got = ctx.evidence("delay")
    if got is None:
        return None
    lo, hi = stream_interval(ctx, got.estimate, got.unbiased)
    diagnosed = delay_diagnosed(got.estimate, lo, hi, configured_delay_s(ctx), got.unbiased)
    return got.estimate.delay_s if diagnosed else None


@register
class TimeDelay(Check):
    """What it detects
    ----------------
    An uncompensated sensor delay: the observation z(t) is aligned with a reference signal r over
    candidate shifts tau in [-${MAX_DELAY_SHIFT_S}, ${MAX_DELAY_SHIFT_S}] s, and the shift minimising the residual
    sum_t |HP[z](t) - HP[r](t - tau)|^2 / S_t (HP removes a ${HIGHPASS_VELOCITY_S} s centred moving average from
    both; ${HIGHPASS_YAW_S} s for yaw) is the delay the filter does not know about. The reference is the
    IMU-propagated motion
    (PX4: the output predictor's NED acceleration integrated; yaw: the heading rate
    (q sin(roll) + r cos(roll)) / cos(pitch) from the gyro and the logged attitude, integrated; the
    body-z rate alone where no attitude is logged), which contains no measurement corrections, so the estimate is unbiased for a
    running filter - unlike the slope of innovation on acceleration, which under-states the lag
    because the filter absorbs part of it. Where only the filter's corrected velocity is logged
    (ArduPilot), the estimate is biased and says so (simulated: -50 ms at 50 ms, +50 ms at 300 ms;
    only positive delays are then diagnosed). The interval is delay +- t sd with the spread of
    nonlinear least squares, sd^2 = 2 sigma^2 / H (sigma^2 the weighted residual variance
    inflated by N / N_eff, H the cost's curvature at the minimum; Student's t with the effective
    residual samples as degrees of freedom): a delay shows only in manoeuvres, so a short flight
    has a few informative blocks, too few for a resampling spread (which under-states it by their
    leverage or scatters with few degrees of freedom), while the noise level is measured on every
    sample. On a stream logged slower than ${MAX_DECIMATED_HZ} Hz the sparse samples break that
    noise model, and the wider of it and the block-bootstrap / jackknife spread over
    ${DELAY_BLOCK_S} s blocks (t with blocks - 1 degrees of freedom) is used. A heading logged slower than
    ${MIN_YAW_DELAY_RATE_HZ} Hz gets no delay estimate: the record says "not estimable at this rate". A delay is
    reported when its interval at the stream's alpha excludes zero **and** |delay| >= ${MIN_DELAY_MS} ms. Where
    only a later sensor can be diagnosed (no configured delay that could be too large, e.g.
    ``EKF2_MAG_DELAY`` = 0, or a corrected reference) the test is one-sided at the stream's alpha
    (``motion.one_sided``; the interval shown is then the two-sided one at twice the alpha). GNSS position shares the receiver's delay: its record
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
    finding then recommends fixing the sensor timing. Measured on 90 s simulated flights
    (benchmarks/accuracy.py, 20 seeds per cell; ULog full rate / ULog 2 Hz / DataFlash 10 Hz /
    DataFlash 25 Hz): GNSS 180 ms late, diagnosed on 100 / 72 / 100 / 95 % of flights, mean
    absolute error 14 / 35 / 13 / 15 ms; magnetometer 150 ms late, 95 / - / 95 / 95 %, error
    21 / - / 21 / 20 ms, "not estimable at this rate" at 2 Hz (the Cramer-Rao bound of these
    flights' turns is then 57 ms rms, against 26 ms at 10 Hz). Healthy flights: no delay diagnosis.
    """

    code = "EKF501"
    name = "time-delay"
    needs = ("delay", "rows")

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if not ctx.evaluation.evaluated:
            return []
        if s.sensor == "gnss_pos":
            return self._from_velocity(ctx)
        got = ctx.evidence("delay")
        if got is None:
            return []
        est, unbiased = got.estimate, got.unbiased
        lo, hi = stream_interval(ctx, est, unbiased)
        rows = ctx.evidence("rows")
        corr = self._naive(ctx, rows)
        delay_ok = delay_diagnosed(est, lo, hi, configured_delay_s(ctx), unbiased)
        rec.evidence.setdefault("motion", {}).update({
            "correlated": corr.get("correlated", False), "delay_s": rounded(est.delay_s, 4),
            "delay_interval_s": [rounded(lo, 4), rounded(hi, 4)], "time_delay": delay_ok,
            "reference": est.reference, "observation": got.observation, "unbiased_reference": unbiased,
            "improvement": rounded(est.improvement, 4), "samples": est.n, "blocks": est.blocks,
            "delay_sd_s": rounded(est.sd_s, 4), "delay_sd_resampled_s": rounded(est.sd_resampled_s, 4),
            "one_sided": one_sided(ctx, unbiased),
            "naive_slope_s": corr.get("slope_s"), "notes": list(est.notes) + (
                [] if unbiased else ["reference is the filter's own corrected output (no NED acceleration logged): "
                                     "the delay estimate is biased (simulated: -50 ms at 50 ms, +50 ms at 300 ms)"]),
        })
        if s.sensor in ANGLE_SENSORS and (rec.rate_hz or 0.0) < MIN_YAW_DELAY_RATE_HZ:
            # a compass delay of tens of ms moves the heading by a fraction of a degree between
            # samples 500 ms apart: what the alignment finds at this rate is noise, not a delay
            rec.evidence["motion"].update({
                "delay_s": None, "delay_interval_s": [None, None], "time_delay": False, "estimable": False,
                "reason": f"not estimable at this rate: {s.sensor} logged at {rec.rate_hz:g} Hz (needs "
                          f">= {MIN_YAW_DELAY_RATE_HZ:g} Hz; the logged samples are too far apart to resolve "
                          "a delay of tens of ms)"})
            return []
        rec.evidence["motion"]["estimable"] = True
        if not delay_ok:
            return []
        diagnose(rec, "time_delay")
        return [self.finding("warn", self._message(rec, est, lo, hi), sensor=s.sensor, instance=s.instance,
                             t_start=float(rows.t[0]), t_end=float(rows.t[-1]),
                             fix=self._repair(ctx, est.delay_s, unbiased))]

    @staticmethod
    def _naive(ctx, rows):
        """The naive Huber regression of the innovation on acceleration or yaw rate."""
        mo = ctx.log.motion
        s = ctx.stream
        if mo is None:
            return {}
        t, nu, S, seg = rows.t, rows.nu, rows.S, rows.seg
        if s.sensor == "gnss_vel" and mo.acceleration_ned is not None:
            acc = interp_columns(mo.time_us * 1e-6, mo.acceleration_ned, t)
            fits = [motion_regression(nu[:, a], {"acc": acc[:, a]}, S[:, a], seg) for a in range(min(2, s.dim))]
        elif s.sensor in ANGLE_SENSORS and mo.angular_rate is not None and mo.angular_rate_time_us is not None:
            order = np.argsort(mo.angular_rate_time_us)
            rate = interp_columns(mo.angular_rate_time_us[order] * 1e-6, mo.angular_rate[order, 2], t)[:, 0]
            fits = [motion_regression(nu[:, 0], {"yaw_rate": rate}, S[:, 0], seg)]
        else:
            return {}
        ok = [f for f in fits if np.isfinite(f.p_value)]
        if not ok:
            return {}
        return {"correlated": any(f.correlated(family_alpha(ctx) / len(fits), 0.05) for f in ok),
                "slope_s": rounded(float(np.mean([f.coef[0] for f in ok])), 4)}

    @staticmethod
    def _message(rec, est, lo, hi):
        return (f"{rec.sensor} (EKF {rec.instance}): observations are {est.delay_s * 1000:+.0f} ms "
                f"late relative to {est.reference} (interval {lo * 1000:+.0f} to {hi * 1000:+.0f} ms, "
                f"{est.blocks} blocks); the residual falls by {100 * est.improvement:.0f} % at that shift")

    @staticmethod
    def _repair(ctx, delay_s, unbiased) -> Fix:
        s = ctx.stream
        name = s.delay_param
        cur = param(ctx.log, name)
        bound = "" if unbiased else (" (approximate: the reference carries the filter's corrections; re-check after "
                                     "the change)")
        if name is None:
            return Fix(None, None, None,
                       f"the sensor's data are {delay_s * 1000:.0f} ms later than the filter assumes{bound}, and "
                       "this autopilot has no delay parameter for it (ArduPilot's magnetometer delay is fixed "
                       "at 60 ms): fix the sensor's timing or driver")
        if cur is not None and cur == 0 and not name.startswith("EKF2_") and not name.startswith("EK"):
            return Fix(name, cur, None,
                       f"{name} = 0 means the GPS driver's default lag (u-blox M8/F9: 120 ms); set it to that "
                       f"default + {delay_s * 1000:.0f} ms{bound}")
        sug = round(cur + delay_s * DELAY_PARAM_PER_S, 1) if cur is not None else None
        return Fix(name, cur, sug,
                   f"the observations are {delay_s * 1000:.0f} ms later than {name} says{bound}: "
                   "set it to current + estimate")

    def _from_velocity(self, ctx):
        """GNSS position shares the receiver's delay: record the velocity stream's estimate."""
        vel = ctx.peer("gnss_vel")
        if vel is None or vel.record.reason:
            return []
        got = vel.evidence("delay")
        if got is None:
            return []
        est = got.estimate
        lo, hi = stream_interval(vel, est, got.unbiased)
        delay_ok = delay_diagnosed(est, lo, hi, configured_delay_s(vel), got.unbiased)
        rec = ctx.record
        # update, not replace: EKF502 records the receiver's lever arm in the same place
        rec.evidence.setdefault("motion", {}).update({
            "correlated": rec.evidence.get("motion", {}).get("correlated"), "delay_s": rounded(est.delay_s, 4),
            "delay_interval_s": [rounded(lo, 4), rounded(hi, 4)], "time_delay": delay_ok, "reference": est.reference,
            "notes": ["the receiver's delay, estimated from its velocity stream (gnss_vel)"]})
        if not delay_ok:
            return []
        diagnose(rec, "time_delay")
        return []   # the finding (and the fix) is raised once, on gnss_vel


@register
class LeverArm(Check):
    """What it detects
    ----------------
    A GNSS antenna offset the filter does not know. At the delay EKF501 finds, the GNSS velocity
    observation minus the IMU-propagated velocity (both high-passed over ${LEVER_HIGHPASS_S} s) is fitted by
    weighted least squares to the lever-arm signature e_NE = [R (w x r)]_NE of the body rates w
    and the logged attitude R, for r = (x, y, z) (z a nuisance: a vertical offset shows in rolls).
    The receiver's position fixes carry the offset too, as R r: the NE position (the filter's
    prediction minus the innovation) minus the IMU-propagated position (the acceleration integrated
    twice), both high-passed over ${LEVER_POS_HIGHPASS_S} s (the double integral drifts beyond that), is fitted
    to R r the same way (glitch bursts left out), and the two independent estimates are combined
    by their inverse variances. Where no attitude is logged, the yaw-only signature
    e_N = -w_z (x sin psi + y cos psi), e_E = w_z (x cos psi - y sin psi) fitted jointly with the
    delay (over its ${HIGHPASS_VELOCITY_S} s high-pass) is used alone; where only the filter's corrected output is
    logged (ArduPilot: no NED acceleration), so is the velocity fit (the filter's position follows
    the antenna, hiding the offset from the position fit). Aligned with the IMU, not the filter's
    output, the estimate is not shrunk by the filter's absorption of the error (the innovations
    themselves would under-state it). Each interval is the least-squares spread,
    sigma^2 (F^T W F)^-1 with the residual variance inflated by N / N_eff (the block bootstrap
    over-states it where a few turns carry the information). Reported when an axis's interval at
    the stream's alpha (Bonferroni over x and y) excludes zero and the horizontal offset is at least
    ${MIN_LEVER_M} m; the velocity and the position stream of the receiver carry the same estimate and are
    both diagnosed ``non_white``, the finding and the fix are raised once, on the velocity stream.

    What it cannot see: the signal is |w| |r| against the GNSS velocity noise, and the heading's
    turn within ${LEVER_POS_HIGHPASS_S} s against the position noise. Simulated 90 s flights turn at 2.6-6.9 deg/s
    rms yaw rate (7-18 deg/s all axes): a 0.6 m offset moves the antenna by 0.045-0.09 m/s rms
    against 0.3 m/s noise. The Cramer-Rao bound of the forward offset from the velocities is
    0.13-0.28 m (median 0.17 m), 0.15-0.35 m after the ${LEVER_HIGHPASS_S} s high-pass, which the velocity fit
    attains; with the positions after their ${LEVER_POS_HIGHPASS_S} s high-pass the bound is 0.12-0.28 m (median
    0.156 m) and the combined fit reaches 0.13-0.31 m (median 0.172 m; rms of (estimate - truth) /
    sd 0.97 / 1.07 forward / right on 40 healthy seeds, 1.15 / 1.20 on 20 with the offset). The
    positions would hold far more (0.02 m on a perfect reference: the offset turns with the
    heading against 0.5 m noise), but only against an antenna-free position of the vehicle at
    periods of tens of seconds, which no log has: the IMU integrated twice drifts, and the filter's
    position follows the antenna. At the family alpha an estimator at the bound finds 0.6 m on
    47 % of such flights (this one: 40 %); 90 % needs about 0.8 m. 1.5 m, or longer flights with
    more turns, are found. On ArduPilot logs the velocity observation is rebuilt from the XKF1
    state (10-25 Hz) minus the innovation, which adds 0.16-0.22 m/s rms of error to the 0.3 m/s
    noise (simulated), so the offset's spread is about 0.27 m there.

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
    needs = ("lever",)

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if s.sensor not in ("gnss_vel", "gnss_pos") or not ctx.evaluation.evaluated or s.dim < 2:
            return []
        est = ctx.evidence("lever")
        if est is None:
            return []
        b, sd = est.coef[:2], est.sd[:2]   # (x, y): z is a nuisance
        zq = dist.norm_ppf(1 - family_alpha(ctx) / 4)          # two axes
        p = float(min(1.0, 2 * np.min(2 * dist.norm_sf(np.abs(b / sd)))))
        motion = rec.evidence.setdefault("motion", {})
        motion["lever_arm_m"] = [rounded(v, 3) for v in b]
        motion["lever_arm_interval_m"] = [[rounded(v - zq * e, 3), rounded(v + zq * e, 3)] for v, e in zip(b, sd)]
        motion["lever_arm_p"] = p
        motion["lever_arm_from"] = {name: {"m": [rounded(v, 3) for v in pb[:2]],
                                           "sd_m": [rounded(v, 3) for v in ps[:2]]}
                                    for name, (pb, ps) in est.parts.items()}
        sig = bool(np.any(np.abs(b) > zq * sd) and float(np.hypot(*b)) >= MIN_LEVER_M)
        if not sig:
            return []
        motion["correlated"] = True
        # motion-correlated innovations in turns: the offset rotates with the vehicle in both streams
        diagnose(rec, "non_white")
        if s.sensor == "gnss_pos":
            return []   # the finding (and the fix) is raised once, on gnss_vel
        if is_px4(ctx.log):
            names = ("EKF2_GPS_POS_X", "EKF2_GPS_POS_Y")
        else:
            prm = ctx.log.parameters
            names = ("GPS1_POS_X", "GPS1_POS_Y") if "GPS1_POS_X" in prm else ("GPS_POS1_X", "GPS_POS1_Y")
        i = int(np.argmax(np.abs(b)))
        cur = param(ctx.log, names[i])
        sug = round(cur + float(b[i]), 3) if cur is not None else None
        t = ctx.evaluation.time_s
        src = " and ".join(est.parts)
        msg = (f"{s.sensor} (EKF {s.instance}): the GNSS {src} carry a rotation term like an antenna "
               f"offset of ({b[0]:+.2f}, {b[1]:+.2f}) m (x forward, y right; +-{zq * sd[0]:.2f}, +-{zq * sd[1]:.2f}) "
               f"that the filter does not know (p = {p:.1e})")
        repair = Fix(names[i], cur, sug,
                     f"set the antenna position to current + estimate ({names[0]} {b[0]:+.2f} m, {names[1]} "
                     f"{b[1]:+.2f} m); better, measure it")
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=float(t[0]),
                             t_end=float(t[-1]), fix=repair)]
