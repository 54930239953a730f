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
#: the sensors columns :func:`rank` reads (in this order)
SENSOR_COLUMNS = ("sha256", "sensor", "instance", "verdict", "effect", "rejected_longest_s", "diagnoses")


def rank(store, top: int | None = None, con=None) -> list[dict]:
    """Flights ordered by score: dicts with rank, sha256, path, vehicle_id, score, reason, status.
    ``con``: an open :meth:`Store.connect` connection to use (else one is opened and closed)."""
    own = con is None
    con = store.connect(("sensors", "findings")) if own else con
    try:
        flights = con.execute("SELECT sha256, path, vehicle_id, airframe, status, error FROM flights").fetchall()
        worst, burst, diags, counts = _per_flight(con)
    finally:
        if own:
            con.close()
    out = []
    for sha, path, vehicle_id, airframe, status, error in flights:
        terms: list[tuple[float, str]] = []
        if status in ("error", "failed"):
            terms.append((W_ERROR, f"not audited: {_short(error)}"))
        if sha in worst:
            lg, sensor, instance, verdict, effect = worst[sha]
            terms.append((W_EFFECT * lg, f"{sensor} (EKF {instance}) {verdict}: NIS effect {effect:.3g}"))
        if sha in burst:
            longest, sensor = burst[sha]
            terms.append((W_BURST * math.log2(1 + longest), f"{sensor} rejected fixes for {longest:.1f} s in a row"))
        if diags.get(sha):
            terms.append((W_DIAG * len(diags[sha]), "diagnoses " + ", ".join(diags[sha])))
        n_fail, n_warn, fleet = counts.get(sha, (0, 0, []))
        if n_fail or n_warn:
            terms.append((W_FAIL * n_fail + W_WARN * n_warn,
                          f"{n_fail} fail, {n_warn} warn findings" + (f" (fleet: {', '.join(fleet)})" if fleet else "")))
        score = sum(t for t, _ in terms)
        reason = "; ".join(text for _, text in sorted(terms, key=lambda t: -t[0])[:3]) or "nothing found"
        out.append({"sha256": sha, "path": path, "vehicle_id": vehicle_id, "airframe": airframe,
                    "status": status, "score": round(score, 3), "reason": reason})
    out.sort(key=lambda r: (-r["score"], r["path"], r["sha256"]))    # ties: the same order every run
    for i, r in enumerate(out, 1):
        r["rank"] = i
    return out[:top] if top else out


def _per_flight(con):
    """Per sha256: (|log2 effect|, sensor, instance, verdict, effect) of the sensor row of the worst
    |log2 effect|, (seconds, sensor) of the longest rejected burst, the sorted distinct diagnoses,
    and (fail, warn, fleet codes). One read of each table (a query through the sensors view reads
    every file again), plain rows: the fleet client does not import pandas (0.45 s). Of rows that
    tie, the first by sensor and instance wins."""
    worst, burst, diags = {}, {}, {}
    rows = con.execute(f"SELECT {', '.join(SENSOR_COLUMNS)} FROM sensors ORDER BY sha256, sensor, instance").fetchall()
    ev = [r for r in rows if r[3] != "not_evaluated" and r[4] is not None and r[4] > 0]
    lgs = np.abs(np.log2(np.array([r[4] for r in ev], float))).tolist()
    for (sha, sensor, instance, verdict, effect, *_), lg in zip(ev, lgs):
        if sha not in worst or lg > worst[sha][0]:
            worst[sha] = (lg, sensor, instance, verdict, effect)
    for sha, sensor, _, _, _, longest, ds in rows:
        if longest is not None and longest > 0 and (sha not in burst or longest > burst[sha][0]):
            burst[sha] = (longest, sensor)
        if ds:
            diags.setdefault(sha, set()).update(ds)
    diags = {sha: sorted(ds) for sha, ds in diags.items()}
    counts = {sha: (n_fail, n_warn, sorted(fleet or [])) for sha, n_fail, n_warn, fleet in con.execute(
        "SELECT sha256, count(*) FILTER (WHERE severity = 'fail'), count(*) FILTER (WHERE severity = 'warn'), "
        "list(DISTINCT code) FILTER (WHERE origin = 'fleet') FROM findings GROUP BY sha256").fetchall()}
    return worst, burst, diags, counts


def _short(text) -> str:
    text = str(text or "unknown error")
    return text if len(text) <= 120 else text[:117] + "..."
