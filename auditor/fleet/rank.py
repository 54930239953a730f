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

W_EFFECT, W_BURST, W_DIAG, W_FAIL, W_WARN, W_ERROR = 4.0, 2.0, 1.0, 3.0, 1.0, 10.0


def rank(store, top: int | None = None, con=None) -> list[dict]:
    """Flights ordered by score: dicts with rank, sha256, path, vehicle_id, score, reason, status.
    ``con``: an open :meth:`Store.connect` connection to use (else one is opened and closed)."""
    own = con is None
    con = store.connect() if own else con
    try:
        flights = con.execute("SELECT sha256, path, vehicle_id, airframe, status, error, start_utc FROM flights").df()
        sensors = con.execute("SELECT sha256, sensor, instance, verdict, effect, diagnoses, rejected_longest_s "
                              "FROM sensors").df()
        findings = con.execute("SELECT sha256, severity, origin, code, sensor FROM findings").df()
    finally:
        if own:
            con.close()
    by_sensor = {k: g for k, g in sensors.groupby("sha256")} if len(sensors) else {}
    by_finding = {k: g for k, g in findings.groupby("sha256")} if len(findings) else {}
    out = []
    for f in flights.itertuples(index=False):
        terms: list[tuple[float, str]] = []
        if f.status in ("error", "failed"):
            terms.append((W_ERROR, f"not audited: {_short(f.error)}"))
        s = by_sensor.get(f.sha256)
        if s is not None:
            ev = s[(s["verdict"] != "not_evaluated") & (s["effect"] > 0)]
            if len(ev):
                lg = ev["effect"].map(lambda e: abs(math.log2(e)))
                w = ev.loc[lg.idxmax()]
                terms.append((W_EFFECT * lg.max(), f"{w['sensor']} (EKF {w['instance']}) {w['verdict']}: "
                                                    f"NIS effect {w['effect']:.3g}"))
            longest = s["rejected_longest_s"].fillna(0)
            if len(longest) and longest.max() > 0:
                w = s.loc[longest.idxmax()]
                terms.append((W_BURST * math.log2(1 + longest.max()),
                              f"{w['sensor']} rejected fixes for {longest.max():.1f} s in a row"))
            diags = sorted({d for ds in s["diagnoses"] if ds is not None for d in ds})
            if diags:
                terms.append((W_DIAG * len(diags), "diagnoses " + ", ".join(diags)))
        g = by_finding.get(f.sha256)
        if g is not None:
            n_fail, n_warn = int((g["severity"] == "fail").sum()), int((g["severity"] == "warn").sum())
            fleet = sorted(set(g.loc[g["origin"] == "fleet", "code"]))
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


def _short(text) -> str:
    text = str(text or "unknown error")
    return text if len(text) <= 120 else text[:117] + "..."
