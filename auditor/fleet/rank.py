"""``fleet rank``: the flights to look at first, each with a one-line reason.

Score of a flight (higher = look first), a sum of documented terms:

* ``4 x max |log2 effect|`` over its evaluated sensors (any EKF instance): 4 points per doubling
  (or halving) of the NIS against chi2 - the worst inconsistency;
* ``2 x log2(1 + longest burst of rejected fixes in s)`` over its sensors;
* ``1 x`` the number of distinct diagnoses (overconfident, biased, non_white, time_delay, ...);
* ``3 x`` fail findings ``+ 1 x`` warn findings, the fleet findings (FLTxxx) included;
* ``10`` when the log could not be audited (unreadable, timeout, killed worker): someone has to
  look at the file.

A healthy flight scores about 0-1; one sensor 3x overconfident with its findings about 12.
"""

from __future__ import annotations

import math

import numpy as np

W_EFFECT, W_BURST, W_DIAG, W_FAIL, W_WARN, W_ERROR = 4.0, 2.0, 1.0, 3.0, 1.0, 10.0


def rank(store, top: int | None = None, con=None) -> list[dict]:
    """Flights ordered by score: dicts with rank, sha256, path, vehicle_id, score, reason, status.
    ``con``: an open :meth:`Store.connect` connection to use (else one is opened and closed)."""
    own = con is None
    con = store.connect(("sensors", "findings")) if own else con
    try:
        flights = con.execute("SELECT sha256, path, vehicle_id, airframe, status, error, start_utc FROM flights").df()
        sensors = con.execute("SELECT sha256, sensor, instance, verdict, effect, diagnoses, rejected_longest_s "
                              "FROM sensors").df()
        findings = con.execute("SELECT sha256, severity, origin, code, sensor FROM findings").df()
    finally:
        if own:
            con.close()
    worst, burst, diags, counts = _per_flight(sensors, findings)
    out = []
    for f in flights.itertuples(index=False):
        terms: list[tuple[float, str]] = []
        if f.status in ("error", "failed"):
            terms.append((W_ERROR, f"not audited: {_short(f.error)}"))
        if f.sha256 in worst:
            w = worst[f.sha256]
            terms.append((W_EFFECT * w.lg, f"{w.sensor} (EKF {w.instance}) {w.verdict}: NIS effect {w.effect:.3g}"))
        if f.sha256 in burst:
            w = burst[f.sha256]
            terms.append((W_BURST * math.log2(1 + w.rejected_longest_s),
                          f"{w.sensor} rejected fixes for {w.rejected_longest_s:.1f} s in a row"))
        if diags.get(f.sha256):
            terms.append((W_DIAG * len(diags[f.sha256]), "diagnoses " + ", ".join(diags[f.sha256])))
        n_fail, n_warn, fleet = counts.get(f.sha256, (0, 0, []))
        if n_fail or n_warn:
            terms.append((W_FAIL * n_fail + W_WARN * n_warn,
                          f"{n_fail} fail, {n_warn} warn findings" + (f" (fleet: {', '.join(fleet)})" if fleet else "")))
        score = sum(t for t, _ in terms)
        reason = "; ".join(text for _, text in sorted(terms, key=lambda t: -t[0])[:3]) or "nothing found"
        out.append({"sha256": f.sha256, "path": f.path, "vehicle_id": f.vehicle_id, "airframe": f.airframe,
                    "status": f.status, "score": round(score, 3), "reason": reason})
    out.sort(key=lambda r: (-r["score"], r["path"]))
    for i, r in enumerate(out, 1):
        r["rank"] = i
    return out[:top] if top else out


def _per_flight(sensors, findings):
    """Per sha256, each computed once over the whole table (a per-flight pandas filter costs a
    millisecond, 25 s over 3,180 flights): the sensor row of the worst |log2 effect|, the row of
    the longest rejected burst, the sorted distinct diagnoses, and (fail, warn, fleet codes)."""
    worst, burst, diags, counts = {}, {}, {}, {}
    if len(sensors):
        ev = sensors[(sensors["verdict"] != "not_evaluated") & (sensors["effect"] > 0)].copy()
        if len(ev):
            ev["lg"] = np.abs(np.log2(ev["effect"].to_numpy(float)))
            for r in ev.loc[ev.groupby("sha256")["lg"].idxmax()].itertuples(index=False):
                worst[r.sha256] = r
        rej = sensors[sensors["rejected_longest_s"].fillna(0) > 0]
        if len(rej):
            for r in rej.loc[rej.groupby("sha256")["rejected_longest_s"].idxmax()].itertuples(index=False):
                burst[r.sha256] = r
        for sha, ds in zip(sensors["sha256"], sensors["diagnoses"]):
            if ds is not None and len(ds):
                diags.setdefault(sha, set()).update(ds)
        diags = {k: sorted(v) for k, v in diags.items()}
    if len(findings):
        sev = findings.groupby(["sha256", "severity"]).size().unstack(fill_value=0)
        fleet = findings[findings["origin"] == "fleet"].groupby("sha256")["code"].agg(lambda c: sorted(set(c)))
        for sha, row in sev.iterrows():
            counts[sha] = (int(row.get("fail", 0)), int(row.get("warn", 0)), fleet.get(sha, []))
    return worst, burst, diags, counts


def _short(text) -> str:
    text = str(text or "unknown error")
    return text if len(text) <= 120 else text[:117] + "..."
