"""EKF instance selection: every change of the primary instance with its evidence (the report's
``selection`` block, read by the EKF7xx checks in ``auditor/checks/selection.py``).

PX4 runs several EKF2 instances (multi-EKF) and ``estimator_selector_status`` picks the primary;
ArduPilot runs one EKF3 core per IMU ("lanes") and switches the primary core (XKF4.PI) when
another core's error score is lower.  Built from the model's :class:`~parsers.model.SelectionHistory`
(or the ``primary`` step function) and the streams' test ratios, so it works on any log that holds
the selection, with or without innovation topics.
"""

from __future__ import annotations

import numpy as np

EVIDENCE_WINDOW_S = 5.0     # outgoing instance's ratios are read over this long before a switch
WHIPSAW_GAP_S = 30.0        # switches closer than this belong to one episode
WHIPSAW_MIN_SWITCHES = 3    # an episode with this many switches is a whipsaw


def _ratio_evidence(log, instance: int, t_us: int) -> list[dict]:
    """Each stream of ``instance`` over the window before ``t_us``: its largest and median squared
    test ratio (NIS/gate^2 of the worst axis, > 1 fails the gate) and how many samples failed,
    largest first."""
    out = []
    lo = t_us - int(EVIDENCE_WINDOW_S * 1e6)
    for s in log.streams:
        if s.instance != instance or not s.n:
            continue
        m = (s.time_us >= lo) & (s.time_us <= t_us)
        if not m.any():                  # no sample in the window (reshape(0, -1) cannot infer)
            continue
        tr = s.test_ratio[m].reshape(int(m.sum()), -1)
        ok = np.isfinite(tr).any(axis=1)
        r = np.nanmax(tr[ok], axis=1) if ok.any() else np.zeros(0)   # the worst axis of each sample
        if not len(r):
            continue
        out.append({"sensor": s.sensor, "max_test_ratio": round(float(r.max()), 4),
                    "median_test_ratio": round(float(np.median(r)), 4),
                    "over_gate": int((r > 1).sum()), "samples": int(len(r)), "nis_kind": s.nis_kind})
    out.sort(key=lambda e: -e["max_test_ratio"])
    return out


def _row_before(sel, t_us: int) -> int | None:
    i = int(np.searchsorted(sel.time_us, t_us, side="left")) - 1
    return i if i >= 0 else None


def _why(ev: list[dict], selector: dict, frm: int) -> str:
    parts = []
    high = [e for e in ev if e["max_test_ratio"] >= 0.25]   # sqrt ratio >= 0.5: PX4's own "amber"
    if high:
        parts.append(", ".join(f"{e['sensor']} test ratio up to {e['max_test_ratio']:.2f}"
                               + (f" ({e['over_gate']} over the gate)" if e["over_gate"] else "")
                               for e in high[:3]) + f" on EKF {frm} in the {EVIDENCE_WINDOW_S:g} s before")
    if selector.get("from_healthy") is False:
        parts.append(f"the selector marked EKF {frm} unhealthy")
    c_from, c_to = selector.get("from_combined_test_ratio"), selector.get("to_combined_test_ratio")
    if c_from is not None and c_to is not None:
        parts.append(f"selector combined test ratio {c_from:.2f} (from) vs {c_to:.2f} (to)")
    e_from, e_to = selector.get("from_error_score"), selector.get("to_error_score")
    if e_from is not None and e_to is not None:
        parts.append(f"error score {e_from:.2f} (from) vs {e_to:.2f} (to)")
    if not parts:
        return "no ratio of the outgoing instance was high before the switch: the log does not show why"
    return "; ".join(parts)


def lane_switches(log) -> list[dict]:
    """Every change of the primary instance: time (s), from, to, in air, and the evidence."""
    sel = log.selection
    if sel is not None and len(sel.primary) > 1:
        change = np.flatnonzero(sel.primary[1:] != sel.primary[:-1]) + 1
        steps = [(int(sel.time_us[i]), int(sel.primary[i - 1]), int(sel.primary[i])) for i in change]
    else:
        steps = [(t, a[1], b) for a, (t, b) in zip(log.primary, log.primary[1:]) if a[1] != b]
    out = []
    for t_us, frm, to in steps:
        selector = {}
        if sel is not None:
            i = _row_before(sel, t_us)
            for name, col in (("combined_test_ratio", sel.combined_test_ratio),
                              ("relative_test_ratio", sel.relative_test_ratio), ("healthy", sel.healthy),
                              ("error_score", sel.error_score)):
                if col is None or i is None:
                    continue
                for side, inst in (("from", frm), ("to", to)):
                    if 0 <= inst < col.shape[1] and np.isfinite(col[i, inst]):
                        v = col[i, inst]
                        selector[f"{side}_{name}"] = bool(v) if name == "healthy" else round(float(v), 4)
        ev = _ratio_evidence(log, frm, t_us)
        # the autopilot's own words: ArduPilot "EKF primary changed" / ERR EKF_PRIMARY near the switch
        said = [e.text for e in log.events if e.kind == "lane_switch" and abs(e.time_us - t_us) <= 2_000_000]
        out.append({"t_s": round(t_us * 1e-6, 3), "from": frm, "to": to,
                    "in_air": bool(log.in_air_mask(np.array([t_us]))[0]) if log.in_air else None,
                    "evidence": ev, "selector": selector, "messages": said[:5], "why": _why(ev, selector, frm)})
    return out


def whipsaw_episodes(switches: list[dict]) -> list[dict]:
    """Runs of switches each within WHIPSAW_GAP_S of the previous one, with at least
    WHIPSAW_MIN_SWITCHES switches: [{t_start, t_end, count, instances}]."""
    episodes, run = [], []
    for sw in switches:
        if run and sw["t_s"] - run[-1]["t_s"] > WHIPSAW_GAP_S:
            episodes.append(run)
            run = []
        run.append(sw)
    if run:
        episodes.append(run)
    return [{"t_start": r[0]["t_s"], "t_end": r[-1]["t_s"], "count": len(r),
             "instances": sorted({x["from"] for x in r} | {x["to"] for x in r})}
            for r in episodes if len(r) >= WHIPSAW_MIN_SWITCHES]


def selection_summary(log) -> dict | None:
    """The log-level ``selection`` block of the result (None when the log has no selection)."""
    sel = log.selection
    if sel is None and len(log.primary) <= 1:
        return None
    switches = lane_switches(log)
    counter = None
    if sel is not None and sel.changed_count is not None and len(sel.changed_count):
        counter = int(sel.changed_count[-1] - sel.changed_count[0])
    return {"source": sel.source if sel is not None else "primary",
            "instances_available": sel.instances_available if sel is not None else None,
            "initial_primary": int(sel.primary[0]) if sel is not None else int(log.primary[0][1]),
            "switches": switches, "switch_count": len(switches), "counter_switches": counter,
            "whipsaw": whipsaw_episodes(switches)}
