"""Streams that carry only the autopilot's test ratios (PX4 ``estimator_status``, telemetry logs).

``LOG005`` says what such a log cannot show; ``EKF403`` reports the exceedances of a low-pass
filtered test ratio, which is not a rejection count (see ``parsers/ulog/status.py``).
"""

from __future__ import annotations

import numpy as np

from ..engine import air_samples
from .base import Check, register


def _ratio_only(s) -> bool:
    return s.n > 0 and not np.isfinite(s.innovation).any()


@register
class RatiosOnly(Check):
    """What it detects
    ----------------
    Streams (sensor x EKF instance) whose log holds the autopilot's test ratio but no innovation:
    PX4 logs whose logger profile kept ``estimator_status`` without any innovation topic, and
    MAVLink telemetry logs (``EKF_STATUS_REPORT`` / ``ESTIMATOR_STATUS``), ArduPilot logs with XKF4
    but no XKF3. Names the streams and what cannot be known from them; their sensor records carry
    ``ratios_only: true``.

    Why it matters
    --------------
    A test ratio is enough for a NIS verdict when it is one sensor's (height, airspeed) and, against
    the distribution of a maximum, when it is the worst of several axes; it is never enough for
    whiteness, bias, delay or lever-arm estimates, which need the signed innovation per axis. A
    quiet report on those must not read as "no delay, no bias".

    Example
    -------
    EKF 0, 1: gnss_vel, gnss_pos, baro_hgt, mag from estimator_status test ratios only: no per-axis
    values, no whiteness, bias or delay estimate.

    Fix
    ---
    Log the innovation topics: PX4 ``SDLOG_PROFILE`` bit 0 (default set) with ``EKF2_LOG_VERBOSE``
    = 1 (v1.16+), or an SD-card ``etc/logging/logger_topics.txt`` with
    ``estimator_aid_src_*``; ArduPilot: the on-board DataFlash log (``LOG_BITMASK``, ``EK3_LOG_LEVEL``
    = 0) rather than the telemetry log.
    """

    code = "LOG005"
    name = "ratios-only"
    scope = "log"

    def run(self, ctx):
        evs = [ev for ev in ctx.evaluations if _ratio_only(ev.stream)]
        if not evs:
            return []
        for ev in evs:     # marked in the record, so a reader (diff, web) knows what it cannot hold
            ev.record.evidence["ratios_only"] = True
        streams = [ev.stream for ev in evs]
        by_inst: dict[int, list[str]] = {}
        for s in streams:
            by_inst.setdefault(s.instance, []).append(s.sensor)
        what = "; ".join(f"EKF {i}: {', '.join(v)}" for i, v in sorted(by_inst.items()))
        source = ("telemetry (MAVLink) test ratios" if ctx.log.format == "tlog"
                  else f"{streams[0].provenance.topic} test ratios")
        kinds = {s.nis_kind for s in streams}
        extra = ""
        if "worst_axis" in kinds:
            extra += "; maxima over axes are compared with the distribution of a maximum"
        if "filtered" in kinds:
            extra += "; low-pass filtered ratios give no verdict, only exceedances (EKF403)"
        return [self.finding("info", f"{what} from {source} only: no per-axis values, no innovation or "
                                     f"variance, so no whiteness, bias, delay or lever-arm estimate{extra}")]


@register
class FilteredRatioExceeded(Check):
    """What it detects
    ----------------
    A low-pass filtered test ratio over 1: PX4 ``estimator_status`` ratios since PR #23287 (the
    ``hdg_test_ratio`` firmware) are ``sqrt(|filtered signed NIS / gate^2|)`` with a 0.5 s time
    constant. A value over 1 means the innovations stayed of one sign and beyond the gate for
    about half a second or more. Reported with the fraction of in-air samples over 1, the
    intervals and the largest value, when at least 1 % of the in-air samples exceed it.

    Why it matters
    --------------
    On a consistent filter the signed NIS averages to zero and the filtered ratio stays far below
    1; a sustained excess is a persistent disagreement between the filter and the sensor (a bias,
    a delay, a fault), during which the firmware most likely rejected the sensor. It is not a
    count of rejected fixes, and no NIS verdict can be drawn from it.

    Example
    -------
    gnss_vel (EKF 1): filtered test ratio over 1 on 6.2 % of 2210 in-air samples in 14 intervals,
    the longest 3.4 s from 312.0 s; largest 2.0 (sqrt of the clamp 4).

    Fix
    ---
    Log the innovation topics to see which axis and why (``LOG005``); meanwhile treat the sensor
    as suspect over those intervals: check its health, delay and the vehicle's vibration.
    """

    code = "EKF403"
    name = "filtered-ratio-exceeded"

    def run(self, ctx):
        s = ctx.stream
        if s.nis_kind != "filtered" or not s.n:
            return []
        air = air_samples(ctx.log, s.time_us, ctx.config.include_ground)
        r = s.test_ratio[:, 0]
        over = air & (r > 1.0)
        n_air = int(air.sum())
        ex = {"count": int(over.sum()), "samples": n_air,
              "fraction": round(float(over.sum() / n_air), 4) if n_air else None}
        ctx.record.evidence["exceedances"] = ex
        if n_air == 0 or over.sum() < 0.01 * n_air:
            return []
        t = s.time_us * 1e-6
        idx = np.flatnonzero(over)
        spans, start = [], idx[0]
        for a, b in zip(idx[:-1], idx[1:]):
            if b != a + 1 or t[b] - t[a] > 1.0:
                spans.append([round(float(t[start]), 3), round(float(t[a]), 3)])
                start = b
        spans.append([round(float(t[start]), 3), round(float(t[idx[-1]]), 3)])
        longest = max(spans, key=lambda sp: sp[1] - sp[0])
        ex["intervals"] = spans[:200]
        msg = (f"{s.sensor} (EKF {s.instance}): filtered test ratio over 1 on "
               f"{100 * over.sum() / n_air:.1f} % of {n_air} in-air samples in {len(spans)} interval(s), the "
               f"longest {longest[1] - longest[0]:.1f} s from {longest[0]:.1f} s; largest "
               f"{np.sqrt(np.nanmax(r[air])):.2f} (sqrt): sustained one-sided innovations beyond the gate, "
               "not a count of rejected fixes")
        return [self.finding("warn", msg, sensor=s.sensor, instance=s.instance, t_start=spans[0][0],
                             t_end=spans[-1][1], spans=spans[:50])]
