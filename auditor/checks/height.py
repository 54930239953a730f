"""EKF304 height-source drift: baro, GNSS and range-finder height against each other and against the
filter's height, from the sensors' raw readings (``FlightLog.heights``), not the innovations.

The statistics are :mod:`auditor.stats.height`.
"""

from __future__ import annotations

import numpy as np

from ..engine import air_samples, segments
from ..stats.height import HeightDrift, on_times, relative_drift
from .base import Check, Fix, register
from .common import diagnose, is_px4
from .thresholds import MIN_HEIGHT_CHANGE_M, MIN_HEIGHT_DRIFT_M_S
#: which sensor drifts when two disagree: the one that has a drift mechanism (a barometer's
#: thermal drift; a range finder over sloping ground), GNSS height being the absolute reference
SUSPECT_ORDER = ("baro_hgt", "rng_hgt", "gnss_hgt")


GNSS_DELAY_PARAMS = ("EKF2_GPS_DELAY", "GPS1_DELAY_MS", "GPS_DELAY_MS")


def _gnss_delay_s(log) -> float:
    """The receiver's configured delay (ms parameters): a GNSS fix is logged when it arrives and
    describes an instant that much earlier; in a 2 m/s climb 110 ms are 0.2 m, and the climb at the
    start and the descent at the end would otherwise read as a drift."""
    for name in GNSS_DELAY_PARAMS:
        v = log.parameters.get(name)
        if v is not None and v > 0:
            return float(v) / 1000.0
    return 0.0


def _air(log, h, include_ground: bool):
    t_us = h.time_us - (int(round(_gnss_delay_s(log) * 1e6)) if h.sensor == "gnss_hgt" else 0)
    keep = air_samples(log, t_us, include_ground) & np.isfinite(h.height_m)
    return t_us[keep] * 1e-6, h.height_m[keep], h.variance[keep]


def _ekf_height(log):
    """(t_s, up-positive height) of the primary instance's states, or None."""
    if not log.states:
        return None
    inst = log.primary[0][1] if log.primary else min(log.states)
    st = log.states.get(inst) or log.states[min(log.states)]
    h = -np.asarray(st.position_ned[:, 2], float)
    ok = np.isfinite(h)
    return st.time_us[ok] * 1e-6, h[ok], inst


def _v_up(log, t_s):
    """The vertical velocity (up positive) at ``t_s`` from the logged motion, or None: the nuisance
    term that absorbs a timing error between two height sensors."""
    mo = log.motion
    if mo is None or len(mo.time_us) < 2:
        return None
    v = -np.interp(t_s, mo.time_us * 1e-6, np.nan_to_num(mo.velocity_ned[:, 2]), left=np.nan, right=np.nan)
    return v if np.isfinite(v).mean() > 0.9 else None


def _record(d: HeightDrift, vs: str) -> dict:
    r = (lambda x, k=5: None if x is None or not np.isfinite(x) else round(float(x), k))
    return {"against": vs, "rate_m_s": r(d.rate), "interval_m_s": [r(d.interval[0]), r(d.interval[1])],
            "change_m": r(d.change_m, 3), "p_value": d.p_value, "samples": d.n, "n_eff": r(d.n_eff, 1),
            "span_s": r(d.span_s, 1)}


def height_drifts(log, cfg, alpha: float) -> dict[str, dict[str, HeightDrift]]:
    """Drift of every raw height sensor against every other one and against the filter's height:
    ``{sensor: {reference: HeightDrift}}`` (reference ``"ekf"`` for the filter), on the sparser
    series' times, in-air samples only."""
    raw = {h.sensor: _air(log, h, cfg.include_ground) for h in log.heights}
    raw = {k: v for k, v in raw.items() if len(v[0]) >= 30}
    out: dict[str, dict[str, HeightDrift]] = {}
    names = sorted(raw)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (ta, ha, va), (tb, hb, vb) = raw[a], raw[b]
            swap = len(ta) > len(tb)                # evaluate on the sparser series
            (t1, h1, v1, n1), (t2, h2, v2, n2) = ((tb, hb, vb, b), (ta, ha, va, a)) if swap else \
                ((ta, ha, va, a), (tb, hb, vb, b))
            seg = segments((t1 * 1e6).astype(np.int64), log.in_air, cfg.gap_factor)
            d = relative_drift(t1, h1, t2, h2, v1, v2, segment=seg, alpha=alpha, v_up=_v_up(log, t1))
            out.setdefault(n1, {})[n2] = d
            out.setdefault(n2, {})[n1] = HeightDrift(-d.rate, (-d.interval[1], -d.interval[0]), -d.change_m,
                                                      d.p_value, d.n, d.n_eff, d.span_s)
    ekf = _ekf_height(log)
    if ekf is not None:
        te, he, _ = ekf
        for a, (ta, ha, va) in raw.items():
            seg = segments((ta * 1e6).astype(np.int64), log.in_air, cfg.gap_factor)
            if not np.isfinite(on_times(te, he, ta, 1.0)).any():
                continue
            out.setdefault(a, {})["ekf"] = relative_drift(ta, ha, te, he, segment=seg, alpha=alpha)
    return out


def _significant(d: HeightDrift, alpha: float) -> bool:
    return bool(np.isfinite(d.p_value) and d.p_value < alpha and abs(d.rate) >= MIN_HEIGHT_DRIFT_M_S
                and abs(d.change_m) >= MIN_HEIGHT_CHANGE_M)


@register
class HeightSourceDrift(Check):
    """What it detects
    ----------------
    A height sensor drifting against the others: baro, GNSS and range-finder heights (the sensors'
    own readings, whether fused or not) are compared pairwise and with the filter's height over the
    in-air time. For each pair the difference ``h_a - h_b = c + r t + e`` gives the drift rate r
    (Huber fit, N_eff-inflated interval; math in ``auditor/stats/height.py``); GNSS fixes are
    placed at their arrival time minus the configured receiver delay, and a term in the vertical
    velocity absorbs what timing error is left (an uncompensated delay would otherwise read as a
    drift between the climb and the descent). A sensor is
    ``drifting`` when its drift against a reference is significant at the per-flight alpha split
    over the pairs, **and** at least ${MIN_HEIGHT_DRIFT_M_S} m/s **and** ${MIN_HEIGHT_CHANGE_M} m over the flight. When baro and GNSS
    disagree the barometer is named (thermal drift; GNSS height has no drift mechanism), unless a
    range finder agrees with the barometer and not with GNSS. This finds a baro drifting where it is
    the only fused height source: the filter follows it, the baro innovations stay clean, and only
    the raw GNSS height (and GNSS vertical velocity) disagree. Each sensor record of the drifting
    sensor carries the rates in ``height_sources``.

    Why it matters
    --------------
    A drifting height source moves the vehicle's altitude with it: an altitude hold that slowly
    climbs or sinks, a landing detected early or late, terrain clearance lost on a long flight.

    Example
    -------
    Barometer drifting +0.05 m/s: baro against GNSS +0.049 m/s (interval [+0.041, +0.058] m/s,
    +3.1 m over 64 s in the air), against the filter's height +0.001 m/s (the filter follows it).

    Fix
    ---
    Stabilise the barometer (foam over it, shielded from prop wash and sunlight; warm up before
    take-off), or fuse GNSS height too so the filter's height-bias estimator tracks the drift: PX4
    ``EKF2_GPS_CTRL`` bit 1 (suggested: current | 2), or GNSS as the height reference
    (``EKF2_HGT_REF`` = 1); ArduPilot ``EK3_SRC1_POSZ`` = 3 (GPS) where the receiver's vertical
    accuracy allows.
    """

    code = "EKF304"
    name = "height-source-drift"
    scope = "log"

    def run(self, ctx):
        log, cfg = ctx.log, ctx.config
        if len(log.heights) < 2:
            return []
        n_pairs = max(1, len(log.heights) * (len(log.heights) - 1) // 2)
        alpha = cfg.family_alpha / n_pairs
        drifts = height_drifts(log, cfg, alpha)
        recs = {}
        for ev in ctx.evaluations:
            recs.setdefault(ev.record.sensor, []).append(ev.record)
        for sensor, against in drifts.items():
            for rec in recs.get(sensor, []):
                rec.evidence["height_sources"] = {"alpha": alpha,
                                                  "drift": [_record(d, ref) for ref, d in against.items()]}
        suspect = self._suspect(drifts, alpha)
        if suspect is None:
            return []
        sensor, ref = suspect
        d = drifts[sensor][ref]
        for rec in recs.get(sensor, []):
            rec.evidence["height_sources"]["drifting"] = True
            diagnose(rec, "drifting")
        ekf = drifts[sensor].get("ekf")
        follow = ""
        if ekf is not None and np.isfinite(ekf.rate):
            follow = (f"; against the filter's height {ekf.rate:+.3f} m/s"
                      + (" (the filter follows it)" if abs(ekf.rate) < 0.5 * abs(d.rate) else ""))
        msg = (f"{sensor}: drifts {d.rate:+.3f} m/s against {ref} (interval {d.interval[0]:+.3f} to "
               f"{d.interval[1]:+.3f} m/s, {d.change_m:+.1f} m over {d.span_s:.0f} s in the air, p = {d.p_value:.1e})"
               + follow)
        t0 = min(float(h.time_us[0]) for h in log.heights) * 1e-6
        t1 = max(float(h.time_us[-1]) for h in log.heights) * 1e-6
        return [self.finding("warn", msg, sensor=sensor, t_start=t0, t_end=t1, fix=self._fix(log, sensor))]

    @staticmethod
    def _suspect(drifts, alpha):
        """(drifting sensor, reference) or None: see the class docstring for who is named."""
        bad = {(a, b) for a, against in drifts.items() for b, d in against.items()
               if b != "ekf" and _significant(d, alpha)}
        if not bad:
            return None
        counts = {s: sum(1 for a, _ in bad if a == s) for s in drifts}
        worst = max(counts.values())
        for s in SUSPECT_ORDER:
            if counts.get(s) == worst:
                ref = next(b for a, b in sorted(bad) if a == s)
                return s, ref
        return None

    @staticmethod
    def _fix(log, sensor):
        p = log.parameters
        px4 = is_px4(log)
        if sensor != "baro_hgt":
            return Fix(None, None, None, f"the {sensor} height drifts against the other height sensors: check its "
                                         "mounting and, for a range finder, the terrain under the flight")
        if px4:
            cur = p.get("EKF2_GPS_CTRL")
            if cur is not None and not int(cur) & 2:
                return Fix("EKF2_GPS_CTRL", cur, float(int(cur) | 2),
                           "the barometer drifts: shield it (foam, out of prop wash and sun) and fuse GNSS height too "
                           "(EKF2_GPS_CTRL bit 1), so the filter's baro-bias estimator tracks the drift")
            return Fix("EKF2_HGT_REF", p.get("EKF2_HGT_REF"), None,
                       "the barometer drifts although GNSS height is fused: shield the barometer, or make GNSS the "
                       "height reference (EKF2_HGT_REF = 1)")
        return Fix("EK3_SRC1_POSZ", p.get("EK3_SRC1_POSZ"), None,
                   "the barometer drifts: shield it (foam, out of prop wash and sun); with a good receiver, GNSS as "
                   "the height source (EK3_SRC1_POSZ = 3) removes the drift")
