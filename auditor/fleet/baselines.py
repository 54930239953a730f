"""Fleet baselines, outlier flights and per-vehicle trends (the FLTxxx findings, see :mod:`.rules`).

Read from the store after a run: the primary EKF instance's evaluated sensor rows of every
audited flight. Two metrics per sensor: the NIS ``effect`` (on the log scale: it is a ratio) and
the delay estimate ``motion_delay_s`` (seconds). Results are written back to the store as whole
files: ``baselines`` (one row per airframe x sensor x metric), ``trends`` (one row per vehicle x
sensor x metric tested) and the fleet findings (``findings`` rows with ``origin = 'fleet'``).
"""

from __future__ import annotations

import itertools
import math
import re

import numpy as np

from ..stats.trend import bh_adjust, mann_kendall, robust_scale, theil_sen
from . import rules as R
from .store import records

METRICS = {  # column -> (label, transform, inverse, outlier rule, trend rule, least departure)
    "effect": ("effect", np.log, np.exp, R.NisOutlier, R.NisTrend),
    "motion_delay_s": ("delay", lambda x: x, lambda x: x, R.DelayOutlier, R.DelayTrend),
}


#: the sensors columns :func:`analyse` and :func:`largest_groups` read
SENSOR_COLUMNS = ("sha256", "sensor", "primary", "verdict", *METRICS)


def _usable(rows: list[dict], m: str) -> list[dict]:
    """The rows with a finite ``m`` (and, for the effect, a positive one: it is logged)."""
    return [r for r in rows if r[m] is not None and math.isfinite(r[m]) and (m != "effect" or r[m] > 0)]


def _groups(rows: list[dict], *keys: str) -> list[tuple[tuple, list[dict]]]:
    """``(key values, rows)`` per distinct value of ``keys``, in key order; rows keep their order
    within a group, and a row with a None key is in no group."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        k = tuple(r[c] for c in keys)
        if None not in k:
            groups.setdefault(k, []).append(r)
    return sorted(groups.items(), key=lambda kv: kv[0])


def _frames(con) -> tuple[list[dict] | None, list[str]]:
    """One row per audited flight x sensor (primary EKF instance, evaluated): sha256, sensor, the
    metrics, vehicle_id, airframe ("unknown" when not known), path, start_us (UTC start in
    microseconds, or None), ordered by sha256 and sensor; aggregated by DuckDB."""
    cols = {r[0] for r in con.execute("DESCRIBE sensors").fetchall()}
    metrics = [m for m in METRICS if m in cols]
    if not metrics:
        return None, []
    # one value per flight x sensor: the mean of its primary rows (a flight whose primary changed has two)
    q = (f"SELECT s.sha256, s.sensor, {', '.join(f'avg(s.{m}) AS {m}' for m in metrics)}, f.vehicle_id, "
         "coalesce(f.airframe, 'unknown') AS airframe, f.path, epoch_us(f.start_utc) AS start_us "
         "FROM sensors s JOIN flights f USING (sha256) "
         "WHERE s.\"primary\" AND s.verdict <> 'not_evaluated' AND f.status IN ('pass', 'warn', 'fail') "
         "GROUP BY ALL ORDER BY s.sha256, s.sensor")
    return (records(con, q) or None), metrics


def _finding(rule, sha, row, severity, message) -> dict:
    return {"sha256": sha, "vehicle_id": row["vehicle_id"], "airframe": row["airframe"], "origin": "fleet",
            "code": rule.code, "name": rule.name, "severity": severity, "sensor": row["sensor"],
            "instance": None, "t_start": None, "t_end": None, "message": message, "spans": "[]",
            "fix_param": None, "fix_current": None, "fix_suggested": None, "fix_why": None}


def _fmt(metric: str, v: float) -> str:
    return f"{v:.3g}" if metric == "effect" else f"{1000 * v:+.0f} ms"


def largest_groups(con) -> tuple[int, int]:
    """(flights of the largest airframe x sensor, of the largest vehicle x sensor) among the rows a
    baseline or a trend may use: why there is none, when there is none."""
    rows, metrics = _frames(con)
    if rows is None:
        return 0, 0
    ok = _usable(rows, "effect") if "effect" in metrics else rows
    return tuple(max((len(g) for _, g in _groups(ok, key, "sensor")), default=0) for key in ("airframe", "vehicle_id"))


def baselines(flights: list[dict], metrics) -> tuple[list[dict], list[dict]]:
    """(baseline rows, outlier findings) per airframe x sensor x metric."""
    rows, findings = [], []
    for (frame, sensor), g in _groups(flights, "airframe", "sensor"):
        for m in metrics:
            label, fwd, inv, rule, _ = METRICS[m]
            ok = _usable(g, m)
            if len(ok) < R.MIN_BASELINE_FLIGHTS:
                continue
            x = fwd(np.array([r[m] for r in ok], float))
            med = float(np.median(x))
            mad = robust_scale(x)
            z = (x - med) / mad if mad > 0 else np.zeros_like(x)
            if m == "effect":
                big = np.abs(x - med) >= np.log(R.OUTLIER_MIN_RATIO)
            else:
                big = np.abs(x - med) >= R.OUTLIER_MIN_DELAY_S
            out = (np.abs(z) > R.OUTLIER_Z) & big
            rows.append({"airframe": frame, "sensor": sensor, "metric": label, "flights": int(len(ok)),
                         "vehicles": len({r["vehicle_id"] for r in ok} - {None}), "median": float(inv(med)),
                         "mad": mad, "scale": "log" if m == "effect" else "linear",
                         "low": float(inv(med - R.OUTLIER_Z * mad)), "high": float(inv(med + R.OUTLIER_Z * mad)),
                         "outliers": int(out.sum()), "values": [float(r[m]) for r in ok]})
            for r, zi in zip(itertools.compress(ok, out), z[out]):
                findings.append(_finding(rule, r["sha256"], r, "warn",
                                         f"{sensor} {label} {_fmt(m, r[m])} is an outlier among {len(ok)} {frame} "
                                         f"flights (fleet median {_fmt(m, inv(med))}, robust z {zi:+.1f}, "
                                         f"beyond {R.OUTLIER_Z})"))
    return rows, findings


def flight_order(g: list[dict]) -> list[dict]:
    """A vehicle's flights in time order: UTC start where known, then the path (natural order of
    numbered file names); a stable sort."""
    def natural(p):
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p)]
    return sorted(g, key=lambda r: ((0, r["start_us"]) if r["start_us"] is not None else (1, 0), natural(r["path"])))


def trends(flights: list[dict], metrics) -> tuple[list[dict], list[dict]]:
    """(trend rows, trend findings): Mann-Kendall per vehicle x sensor x metric, BH over all."""
    tests = []
    for (vehicle, sensor), g in _groups(flights, "vehicle_id", "sensor"):
        g = flight_order(g)
        for m in metrics:
            label, fwd, inv, _, rule = METRICS[m]
            ok = _usable(g, m)
            if len(ok) < R.MIN_TREND_FLIGHTS:
                continue
            y = fwd(np.array([r[m] for r in ok], float))
            tau, p = mann_kendall(y)
            if not np.isfinite(p):
                continue
            slope, icpt = theil_sen(y)
            tests.append(dict(vehicle=vehicle, sensor=sensor, m=m, label=label, rule=rule, ok=ok, y=y,
                              tau=float(tau), p=float(p), slope=float(slope), icpt=float(icpt)))
    if not tests:
        return [], []
    adj = bh_adjust([t["p"] for t in tests])
    rows, findings = [], []
    for t, q in zip(tests, adj):
        m, ok = t["m"], t["ok"]
        first, last = t["icpt"], t["icpt"] + t["slope"] * (len(ok) - 1)
        worse = abs(last) > abs(first)
        significant = bool(q <= R.TREND_FDR)
        inv = METRICS[m][2]
        rows.append({"vehicle_id": t["vehicle"], "sensor": t["sensor"], "metric": t["label"],
                     "flights": int(len(ok)), "kendall_tau": t["tau"], "p_value": t["p"], "p_adjusted": float(q),
                     "tests": len(tests), "theil_sen_slope": t["slope"], "scale": "log" if m == "effect" else "linear",
                     "fitted_first": float(inv(first)), "fitted_last": float(inv(last)), "significant": significant,
                     "worse": worse, "latest_sha256": ok[-1]["sha256"],
                     "shas": [r["sha256"] for r in ok], "values": [float(r[m]) for r in ok]})
        if not significant:
            continue
        direction = "rising" if t["slope"] > 0 else "falling"
        step = (f"x{np.exp(t['slope']):.2f} per flight, {inv(first):.2f} -> {inv(last):.2f}" if m == "effect"
                else f"{1000 * t['slope']:+.1f} ms per flight")
        row = {"vehicle_id": t["vehicle"], "airframe": ok[-1]["airframe"], "sensor": t["sensor"]}
        findings.append(_finding(t["rule"], ok[-1]["sha256"], row, "warn" if worse else "info",
                                 f"{t['sensor']} {t['label']} {direction} over the last {len(ok)} flights of vehicle "
                                 f"{t['vehicle']} (Mann-Kendall tau {t['tau']:+.2f}, p = {t['p']:.2g}, "
                                 f"BH-adjusted {q:.2g} over {len(tests)} tests; Theil-Sen {step})"))
    return rows, findings


def analyse(store, con=None) -> dict:
    """Compute and write baselines, trends and the fleet findings; returns counts. ``con``: an open
    :meth:`Store.connect` connection with ``flights`` and ``sensors`` to use (else one is opened
    and closed)."""
    own = con is None
    con = store.connect(("sensors",), memory=("flights",)) if own else con
    try:
        flights, metrics = _frames(con)
    finally:
        if own:
            con.close()
    base, out_f, trend, trend_f = [], [], [], []
    if flights is not None:
        base, out_f = baselines(flights, metrics)
        trend, trend_f = trends(flights, metrics)
    store.write_fleet("findings", out_f + trend_f)
    store.write_fleet("baselines", base)
    store.write_fleet("trends", trend)
    return {"baselines": len(base), "outliers": len(out_f), "trends": len(trend), "trend_findings": len(trend_f)}
