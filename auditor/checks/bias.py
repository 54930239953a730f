"""Bias and drift (EKF3xx): a non-zero or changing innovation mean."""

from __future__ import annotations

import math
from typing import NamedTuple

from parsers.model import FlightLog, InnovationStream

from ..engine import StreamContext
from ..stats.bias import BiasTest, trend_test, zero_mean_test
from .base import Check, Fix, evidence, register
from .common import ANGLE_SENSORS, HEIGHT_SOURCES, axis_alpha, diagnose, fmt_axes, is_px4, param
from .thresholds import MIN_BIAS_ROWS, MIN_BIAS_SIGMA, MIN_DRIFT_SIGMA


@evidence("bias", needs=("rows_outside_bursts",))
def bias_tests(ctx) -> list[BiasTest] | None:
    """Zero-mean test per axis at the axis alpha (None: not evaluated or too few rows)."""
    if not ctx.evaluation.evaluated:
        return None
    r = ctx.evidence("rows_outside_bursts")
    if len(r.t) < MIN_BIAS_ROWS:
        return None
    alpha = axis_alpha(ctx)
    return [zero_mean_test(r.nu[:, a], r.S[:, a], r.seg, alpha=alpha) for a in range(ctx.stream.dim)]


class HeadingBias(NamedTuple):
    """A biased heading stream of the instance: its context and its zero-mean test."""

    heading: StreamContext
    test: BiasTest


@evidence("heading_bias", needs=("bias",))
def heading_bias(ctx) -> HeadingBias | None:
    """The biased heading stream of this instance (heading, ev_yaw, gnss_yaw, in that order), else None."""
    for name in ANGLE_SENSORS:
        heading = ctx.peer(name)
        if heading is None or heading.record.reason:
            continue
        tests = heading.evidence("bias")
        if tests is None:
            continue
        if tests[0].biased(axis_alpha(heading), MIN_BIAS_SIGMA):
            return HeadingBias(heading, tests[0])
    return None


def bias_fix(log: FlightLog, s: InnovationStream, means, axes_idx) -> Fix:
    """The repair of a bias: the declination for a heading, the calibration otherwise."""
    if s.sensor in ANGLE_SENSORS:
        mu = float(means[0])
        if is_px4(log):
            name, unit = "EKF2_MAG_DECL", math.degrees(1)
        else:
            name, unit = "COMPASS_DEC", 1.0
        cur = param(log, name)
        # nu = predicted - observed: the observation reads high by -mu; the declination correction
        # adds to the observation, so it must change by +mu (a lower bound: the filter absorbs part)
        sug = round(cur + mu * unit, 4) if cur is not None else None
        return Fix(name, cur, sug,
                   f"the heading observations are offset by {math.degrees(-mu):+.1f} deg from the filter's "
                   "yaw (seen against GNSS velocity): recalibrate the compass (or correct the declination); "
                   "the suggested declination is a lower bound because the filter absorbs part of the offset")
    return Fix(None, None, None,
               f"a constant offset of the {s.sensor} innovations ({fmt_axes(means, [s.axes[i] for i in axes_idx], ' ' + s.units)}) "
               "is a calibration or reference error the filter cannot model (sensor offset, antenna "
               "position, height datum); fix the sensor calibration - inflating its noise only hides it")


def sole_height_source(log: FlightLog, instance: int) -> str | None:
    """The one non-GNSS height source fused by this instance when GNSS height is not fused."""
    names = {s.sensor for s in log.streams if s.instance == instance}
    if "gnss_hgt" in names:
        return None
    hs = [n for n in HEIGHT_SOURCES if n in names]
    return hs[0] if len(hs) == 1 else None


def _vertical_velocity_bias(ctx, alpha):
    """Zero-mean test of the GNSS vertical-velocity innovation of the same instance (or None)."""
    vel = ctx.peer("gnss_vel")
    if vel is None or vel.stream.dim < 3 or vel.record.reason:
        return None
    r = vel.evidence("rows_outside_bursts")
    if len(r.t) < MIN_BIAS_ROWS:
        return None
    return zero_mean_test(r.nu[:, 2], r.S[:, 2], r.seg, alpha=alpha)


@register
class InnovationBias(Check):
    """What it detects
    ----------------
    An axis's innovations have a non-zero mean. The location is a Huber M-estimate (IRLS,
    c = 1.345) with per-sample scales sqrt(S), so one glitch burst cannot fake a bias; the
    standard error uses the effective sample size N_eff = N / (1 + 2 sum_k (1 - k/N) rho_k)
    (Bayley-Hammersley, summed over the initial positive autocorrelations), so correlated
    innovations do not overstate the evidence. A bias is reported when the zero-mean test rejects
    at the stream's alpha split over families and axes **and** |mean| >= ${MIN_BIAS_SIGMA} typical sqrt(S).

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
    needs = ("bias", "rows_outside_bursts")

    def run(self, ctx):
        rec = ctx.record
        tests = ctx.evidence("bias")
        if tests is None:
            return []
        t = ctx.evidence("rows_outside_bursts").t
        alpha = axis_alpha(ctx)
        biased = [a for a, b in enumerate(tests) if b.biased(alpha, MIN_BIAS_SIGMA)]
        rec.evidence["bias"] = {
            "mean": [round(b.mean, 6) for b in tests],
            "interval": [[round(b.interval[0], 6), round(b.interval[1], 6)] for b in tests],
            "mean_sigma": [round(b.mean_sigma, 3) for b in tests],
            "p_value": [b.p_value for b in tests], "n_eff": [round(b.n_eff, 1) for b in tests],
            "biased": bool(biased), "alpha": alpha,
        }
        s = ctx.stream
        if s.sensor == "gnss_vel" and biased == [2] and sole_height_source(ctx.log, s.instance):
            # a vertical-velocity offset while one non-GNSS sensor sets the height is that sensor
            # drifting (Doppler velocity has no bias): reported on it by EKF302
            rec.evidence["bias"]["biased"] = False
            rec.evidence["bias"]["attributed_to"] = sole_height_source(ctx.log, s.instance)
            return []
        if not biased:
            return []
        diagnose(rec, "biased")
        parts = [f"{s.axes[a]} {tests[a].mean:+.3g} {s.units} ({tests[a].mean_sigma:+.2f} sigma, "
                 f"[{tests[a].interval[0]:+.3g}, {tests[a].interval[1]:+.3g}], N_eff {tests[a].n_eff:.0f}, "
                 f"p = {tests[a].p_value:.1e})" for a in biased]
        msg = f"{rec.sensor} (EKF {rec.instance}): biased innovations: " + "; ".join(parts)
        return [self.finding("warn", msg, sensor=rec.sensor, instance=rec.instance,
                             t_start=float(t[0]), t_end=float(t[-1]),
                             fix=bias_fix(ctx.log, s, [tests[a].mean for a in biased], biased))]


@register
class InnovationDrift(Check):
    """What it detects
    ----------------
    An axis's innovation mean changes linearly over the flight: a Huber-robust fit nu = a + b t
    with an N_eff-inflated standard error rejects b = 0 at the stream's alpha split over families
    and axes, **and** the fitted change over the flight is at least ${MIN_DRIFT_SIGMA} typical sqrt(S).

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
    needs = ("rows_outside_bursts",)

    def run(self, ctx):
        rec = ctx.record
        if not ctx.evaluation.evaluated:
            return []
        r = ctx.evidence("rows_outside_bursts")
        if len(r.t) < MIN_BIAS_ROWS:
            return []
        alpha = axis_alpha(ctx)
        tests = [trend_test(r.t, r.nu[:, a], r.S[:, a], r.seg, alpha=alpha) for a in range(ctx.stream.dim)]
        bad = [a for a, tt in enumerate(tests) if tt.drifting(alpha, MIN_DRIFT_SIGMA)]
        rec.evidence["drift"] = {
            "slope_per_s": [round(tt.slope, 6) for tt in tests],
            "interval": [[round(tt.interval[0], 6), round(tt.interval[1], 6)] for tt in tests],
            "change_sigma": [round(tt.change_sigma, 3) for tt in tests],
            "p_value": [tt.p_value for tt in tests], "drifting": bool(bad), "alpha": alpha,
        }
        s = ctx.stream
        if not bad and s.sensor in HEIGHT_SOURCES and sole_height_source(ctx.log, s.instance) == s.sensor:
            return self._via_vertical_velocity(ctx, alpha)
        if not bad:
            return []
        diagnose(rec, "drifting")
        parts = [f"{s.axes[a]} {tests[a].slope * 60:+.3g} {s.units}/min ({tests[a].change_sigma:+.1f} sigma over "
                 f"{tests[a].span_s:.0f} s, p = {tests[a].p_value:.1e})" for a in bad]
        name = "EKF2_HGT_REF" if is_px4(ctx.log) else "EK3_SRC1_POSZ"
        height = s.sensor.endswith("_hgt")
        repair = Fix(name if height else None, param(ctx.log, name) if height else None, None,
                     "the innovation mean drifts during the flight: the sensor drifts (thermal, heating); "
                     "stabilise it, or fuse a second reference for the state so the filter's bias estimator can "
                     "track the drift")
        return [self.finding("warn", f"{rec.sensor} (EKF {rec.instance}): drifting innovations: "
                             + "; ".join(parts), sensor=rec.sensor, instance=rec.instance,
                             t_start=float(r.t[0]), t_end=float(r.t[-1]), fix=repair)]

    def _via_vertical_velocity(self, ctx, alpha):
        """A sole height source that drifts is followed by the filter: its own innovations stay
        small, but the filter's vertical velocity then disagrees with GNSS vertical velocity by
        the drift rate (times the share the filter follows). ``nu_vD = v_hat_D - v_gnss_D``, so
        a height drifting up at r m/s gives a mean ``nu_vD ~ -r`` (a lower bound on |r|)."""
        rec = ctx.record
        b = _vertical_velocity_bias(ctx, alpha)
        if b is None:
            return []
        drift = rec.evidence["drift"]
        drift["via_gnss_vel_d"] = {"mean_m_s": round(b.mean, 5), "interval": [round(b.interval[0], 5),
                                                                               round(b.interval[1], 5)],
                                   "p_value": b.p_value, "mean_sigma": round(b.mean_sigma, 3)}
        if not b.biased(alpha, MIN_BIAS_SIGMA):
            return []
        drift["drifting"] = True
        diagnose(rec, "drifting")
        rate = -b.mean
        s = ctx.stream
        msg = (f"{s.sensor} (EKF {s.instance}): the height source drifts by about {rate * 60:+.2f} m/min "
               f"(a lower bound): it is the only height sensor, the filter follows it, and its vertical "
               f"velocity disagrees with GNSS vertical velocity by {b.mean:+.3f} m/s "
               f"([{b.interval[0]:+.3f}, {b.interval[1]:+.3f}], p = {b.p_value:.1e})")
        name = "EKF2_HGT_REF" if is_px4(ctx.log) else "EK3_SRC1_POSZ"
        repair = Fix(name, param(ctx.log, name), None,
                     "the height sensor drifts (thermal drift of a barometer): stabilise it, or make GNSS height "
                     "the reference / fuse it too so the filter's height-bias estimator tracks the drift")
        t = ctx.evaluation.time_s
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=float(t[0]),
                             t_end=float(t[-1]), fix=repair)]
