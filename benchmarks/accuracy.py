"""Accuracy of the auditor on simulated flights with known faults: what it can and cannot see.

For every scenario x format x logging rate, over N seeds (default 20):

* detection: share of (flight, faulty sensor) pairs where the auditor reports one of the injected
  diagnoses (or an acceptable secondary one) on that sensor; "flights": share of flights where it
  does so on at least one faulty sensor (a fault of the filter itself, too little process noise,
  shows on several streams; one of them naming it tells the user);
* false alarms: share of (flight, honest sensor) pairs with any verdict other than consistent or
  any diagnosis, unless the report marks that sensor's diagnoses as consequences of another
  stream's root fault (``consequence_of``, EKF901); those are counted apart ("as consequence");
  the healthy scenario's rows are the false-alarm rate on honest flights;
* for delay scenarios, the mean absolute error of the delay the auditor estimates
  (``motion.delay_s``), when it estimates one;
* for heading-bias and baro-drift scenarios, the error of the estimate against the injected value
  (``heading_error.compass_error_deg``: mean absolute error in degrees; the baro's drift against
  GNSS height in ``height_sources``: mean relative error).

It uses only the library API: ``audit(open_log(path)).to_dict()``, and it degrades gracefully: when a sensor
has no ``diagnoses`` list, only its ``verdict`` (overconfident / underconfident) counts.

    python benchmarks/accuracy.py                 # 20 seeds, 90 s flights, 2 workers
    python benchmarks/accuracy.py --seeds 5 --scenarios healthy gnss_delay --json out.json
    python benchmarks/accuracy.py --scenarios overconfident:sensor=baro_hgt   # a scenario with knobs
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: (format, rate) combinations, in table order
COMBOS = (("ulog", "full"), ("ulog", "2hz"), ("dataflash", "10hz"), ("dataflash", "25hz"))
OK_VERDICTS = {"consistent", "not_evaluated", "ok", None}


def _diagnoses(rec: dict) -> set[str] | None:
    d = rec.get("diagnoses")
    if d is None:
        return None
    out = set()
    for x in d:
        if isinstance(x, str):
            out.add(x)
        elif isinstance(x, dict):
            out.add(str(x.get("code") or x.get("kind") or x.get("diagnosis") or x.get("name")))
    return out


def _seen(rec: dict) -> set[str]:
    """What the auditor says about one sensor, as a set of diagnosis words."""
    d = _diagnoses(rec)
    if d is None:                         # older contract: the verdict is the only diagnosis
        v = rec.get("verdict")
        return {v} if v in ("overconfident", "underconfident") else set()
    return d


def _alarm(rec: dict) -> bool:
    return (rec.get("verdict") not in OK_VERDICTS or bool(_seen(rec))) and not rec.get("consequence_of")


def _explained(rec: dict) -> bool:
    """Inconsistent, but marked as a consequence of another stream's root fault."""
    return bool(rec.get("consequence_of")) and (rec.get("verdict") not in OK_VERDICTS or bool(rec.get("consequences")))


def _estimate_error(rec: dict, magnitude: dict):
    """(kind, error) of the auditor's estimate of an injected heading bias or baro drift, or None."""
    if "bias_deg" in magnitude:
        est = (rec.get("heading_error") or {}).get("compass_error_deg")
        return None if est is None else ("deg", abs(float(est) - magnitude["bias_deg"]))
    if "drift_m_s" in magnitude:
        for d in (rec.get("height_sources") or {}).get("drift", []):
            if d.get("against") == "gnss_hgt" and d.get("rate_m_s") is not None:
                return "rel", abs(float(d["rate_m_s"]) - magnitude["drift_m_s"]) / magnitude["drift_m_s"]
    return None


def _delay(rec: dict):
    m = rec.get("motion") or {}
    v = m.get("delay_s") if isinstance(m, dict) else None
    return None if v is None else float(v)


def _knobs(spec: str) -> tuple[str, dict]:
    """``"overconfident:sensor=baro_hgt,factor=3"`` -> ("overconfident", {"sensor": "baro_hgt", "factor": "3"})."""
    name, _, rest = spec.partition(":")
    return name, dict(kv.split("=", 1) for kv in rest.split(",") if kv)


def run_one(task: tuple) -> list[dict]:
    """One scenario and seed: simulate once per autopilot, write every combo, audit each."""
    spec, seed, duration, combos = task
    scenario, knobs = _knobs(spec)
    from auditor import audit
    from auditor.sim import run_scenario, write_log
    from parsers import open_log

    rows = []
    sims = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fmt, rate in combos:
            ap = "px4" if fmt == "ulog" else "ardupilot"
            if ap not in sims:
                sims[ap] = run_scenario(scenario, ap, duration, seed, **knobs)
            path = os.path.join(tmp, f"{fmt}_{rate}.{'ulg' if fmt == 'ulog' else 'bin'}")
            label = write_log(sims[ap], path, fmt, rate, truth_json=False)
            row = {"scenario": spec, "seed": seed, "format": fmt, "rate": rate, "error": None, "sensors": {}}
            try:
                report = audit(open_log(path)).to_dict()
            except Exception as exc:                       # a broken auditor still gives a table
                row["error"] = f"{type(exc).__name__}: {exc}"
                rows.append(row)
                continue
            recs = {r["sensor"]: r for r in report.get("sensors", []) if r.get("instance", 0) == 0}
            faults = {f["sensor"]: f for f in label["faults"]}
            for sensor in label["faulty_sensors"] + label["healthy_sensors"]:
                rec = recs.get(sensor)
                f = faults.get(sensor)
                entry = {"present": rec is not None, "faulty": f is not None}
                if rec is not None:
                    seen = _seen(rec)
                    entry["seen"] = sorted(seen)
                    entry["alarm"] = _alarm(rec)
                    entry["explained"] = _explained(rec)
                    if f is not None:
                        entry["detected"] = bool(seen & set(f["diagnoses"] + f["acceptable"]))
                        true_delay = f["magnitude"].get("delay_s")
                        est = _delay(rec)
                        if true_delay is not None and est is not None:
                            entry["delay_err"] = abs(est - true_delay)
                        got = _estimate_error(rec, f["magnitude"])
                        if got is not None:
                            entry["estimate_err"] = list(got)
                row["sensors"][sensor] = entry
            rows.append(row)
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    table = {}
    for r in rows:
        key = (r["scenario"], r["format"], r["rate"])
        t = table.setdefault(key, {"flights": 0, "errors": 0, "det": [], "fa": [], "delay": [], "missing": 0,
                                   "expl": [], "est": [], "est_kind": None, "flight_det": []})
        t["flights"] += 1
        if r["error"]:
            t["errors"] += 1
            continue
        faulty = [e for e in r["sensors"].values() if e["present"] and e["faulty"]]
        if faulty:
            t["flight_det"].append(any(e["detected"] for e in faulty))
        for e in r["sensors"].values():
            if not e["present"]:
                t["missing"] += 1
                continue
            if e["faulty"]:
                t["det"].append(e["detected"])
                if "delay_err" in e:
                    t["delay"].append(e["delay_err"])
                if "estimate_err" in e:
                    t["est_kind"] = e["estimate_err"][0]
                    t["est"].append(e["estimate_err"][1])
            else:
                t["fa"].append(e["alarm"])
                t["expl"].append(e.get("explained", False))
    out = []
    for (sc, fmt, rate), t in table.items():
        mean = (lambda xs: sum(xs) / len(xs) if xs else None)
        out.append({"scenario": sc, "format": fmt, "rate": rate, "flights": t["flights"], "errors": t["errors"],
                    "detection": mean(t["det"]), "flight_detection": mean(t["flight_det"]), "false_alarm": mean(t["fa"]),
                    "delay_mae_s": mean(t["delay"]), "delay_n": len(t["delay"]), "missing_streams": t["missing"],
                    "as_consequence": mean(t["expl"]), "estimate_mae": mean(t["est"]), "estimate_kind": t["est_kind"],
                    "estimate_n": len(t["est"])})
    return out


def print_table(summary: list[dict], seeds: int, duration: float, elapsed: float) -> None:
    def pct(x):
        return "   -" if x is None else f"{100 * x:4.0f}%"
    print(f"\nekf-auditor accuracy on simulated flights: {seeds} seeds x {duration:.0f} s per cell "
          f"({elapsed:.0f} s wall)")
    print(f"{'scenario':20s} {'format':9s} {'rate':5s} {'flights':>7s} {'detect':>7s} {'flights':>7s} {'false alarm':>11s} "
          f"{'as conseq.':>10s} {'delay MAE':>14s} {'estimate MAE':>16s} {'notes'}")
    for s in summary:
        delay = "-" if s["delay_mae_s"] is None else f"{1000 * s['delay_mae_s']:.0f} ms (n={s['delay_n']})"
        est = "-"
        if s.get("estimate_mae") is not None:
            est = (f"{s['estimate_mae']:.2f} deg" if s["estimate_kind"] == "deg" else
                   f"{100 * s['estimate_mae']:.0f} %") + f" (n={s['estimate_n']})"
        notes = []
        if s["errors"]:
            notes.append(f"{s['errors']} audit errors")
        if s["missing_streams"]:
            notes.append(f"{s['missing_streams']} streams missing")
        det = "   n/a" if s["scenario"] == "healthy" else pct(s["detection"])
        fdet = "   n/a" if s["scenario"] == "healthy" else pct(s.get("flight_detection"))
        print(f"{s['scenario']:20s} {s['format']:9s} {s['rate']:5s} {s['flights']:7d} {det:>7s} {fdet:>7s} "
              f"{pct(s['false_alarm']):>11s} {pct(s.get('as_consequence')):>10s} {delay:>14s} {est:>16s} "
              f"{'; '.join(notes)}")
    print("detect: injected diagnosis found on the faulty sensor (per flight and faulty sensor); flights: found on "
          "at least one faulty sensor of the flight; false alarm: any non-consistent verdict or "
          "diagnosis on an honest sensor not marked as a consequence of another stream's fault (the healthy rows "
          "are flights with no fault at all); as conseq.: honest sensors whose inconsistency the report attributes "
          "to the faulty one; estimate MAE: heading error (deg) or baro drift rate (relative) against the injected "
          "value.")


def main(argv=None) -> int:
    from auditor.sim import SCENARIOS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=90.0, help="flight length, s (>= 60)")
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--combos", nargs="*", default=[f"{f}:{r}" for f, r in COMBOS],
                    help="format:rate pairs (default all: " + " ".join(f"{f}:{r}" for f, r in COMBOS) + ")")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="also write the per-cell summary and raw rows here")
    args = ap.parse_args(argv)
    combos = tuple(tuple(c.split(":")) for c in args.combos)
    tasks = [(sc, seed, args.duration, combos) for sc in args.scenarios for seed in range(args.seeds)]
    t0 = time.time()
    rows = []
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for i, res in enumerate(pool.imap_unordered(run_one, tasks), 1):
            rows.extend(res)
            if i % 10 == 0 or i == len(tasks):
                print(f"\r{i}/{len(tasks)} flights ({time.time() - t0:.0f} s)", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    order = {(sc, f, r): (i, j) for i, sc in enumerate(args.scenarios) for j, (f, r) in enumerate(combos)}
    summary = sorted(summarise(rows), key=lambda s: order[(s["scenario"], s["format"], s["rate"])])
    print_table(summary, args.seeds, args.duration, time.time() - t0)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
