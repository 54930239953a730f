"""EKF instance selection and lane switches (EKF7xx).

PX4 runs several EKF2 instances (multi-EKF) and ``estimator_selector_status`` picks the primary;
ArduPilot runs one EKF3 core per IMU ("lanes") and switches the primary core (XKF4.PI) when
another core's error score is lower.  A switch changes the estimate the vehicle flies on; its
cause is in the outgoing instance's test ratios.  These checks read only the model's
:class:`~parsers.model.SelectionHistory` (or the ``primary`` step function) and the streams, so
they run on any log that holds the selection, with or without innovation topics.
"""

from __future__ import annotations

import numpy as np

from . import Check, register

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


@register
class LaneSwitch(Check):
    """What it detects
    ----------------
    Every change of the primary EKF instance: PX4 ``estimator_selector_status.primary_instance``
    (multi-EKF), ArduPilot XKF4/NKF4 ``PI`` (EKF3/EKF2 lanes). For each switch: the time, the
    instance it left and the one it took, whether the vehicle was in the air, and the evidence
    for why: the outgoing instance's test ratios over the 5 s before (largest first, with the
    samples over the gate), PX4's selector view (combined and relative test ratio, healthy flag of
    both instances) or ArduPilot's error score. ``instance_changed_count`` (PX4) is compared with
    the switches seen, as a decimated selector log can hide some. One finding per switch; *info*
    on the ground, *warn* in the air. The result's ``selection`` block holds all of it.

    Why it matters
    --------------
    A switch is the autopilot's own verdict that the flying estimate had gone bad: the vehicle's
    position, velocity and attitude jump to another filter's. Its cause (a sensor the outgoing
    instance disagreed with, an IMU fault) is the thing to fix; the switch itself only contained it.

    Example
    -------
    12.4 s: primary EKF 0 -> 1 (in air): gnss_vel test ratio up to 1.86 (7 over the gate) on EKF 0
    in the 5 s before; selector combined test ratio 1.21 (from) vs 0.32 (to).

    Fix
    ---
    Follow the evidence: the outgoing instance's sensor with the high ratios (its NIS, delay and
    rejection findings) or its IMU (vibration, clipping). PX4 ``EKF2_SEL_ERR_RED`` and ArduPilot
    ``EK3_ERR_THRESH`` set how readily the selector switches; raising them hides symptoms.
    """

    code = "EKF701"
    name = "lane-switch"
    scope = "log"

    def run(self, ctx):
        summary = selection_summary(ctx.log)
        if not summary:
            return []
        out = []
        for sw in summary["switches"]:
            where = "in air" if sw["in_air"] else ("on the ground" if sw["in_air"] is False else "in-air unknown")
            out.append(self.finding("warn" if sw["in_air"] else "info",
                                    f"{sw['t_s']:.1f} s: primary EKF {sw['from']} -> {sw['to']} ({where}): {sw['why']}",
                                    instance=sw["from"], t_start=sw["t_s"], t_end=sw["t_s"]))
        counter = summary["counter_switches"]
        if counter is not None and counter > summary["switch_count"]:
            out.append(self.finding("info", f"the selector counted {counter} instance changes but the log "
                                            f"shows {summary['switch_count']}: the selector topic is decimated, "
                                            "some switches are not in the log"))
        return out


@register
class LaneSwitchWhipsaw(Check):
    """What it detects
    ----------------
    Repeated switching of the primary EKF instance: at least 3 switches each within 30 s of the
    previous one. Reported with the number of switches, the instances involved and the spans.

    Why it matters
    --------------
    One switch contains a fault; switching back and forth means no instance is trusted for long:
    the instances disagree persistently (a shared sensor that half of them reject, IMUs with
    different vibration or bias), and every switch is a jump in the estimate the controllers
    fly on.

    Example
    -------
    15 primary-instance switches between EKF 0 and 1 from 212.0 s to 488.5 s (3 episodes).

    Fix
    ---
    Find what the instances disagree on (EKF701's evidence per switch: the same sensor each time
    points at that sensor; alternating IMUs at vibration or a failing IMU). Do not silence it
    with the selector thresholds (PX4 ``EKF2_SEL_ERR_RED``, ``EKF2_SEL_IMU_*``; ArduPilot
    ``EK3_ERR_THRESH``, ``EK3_AFFINITY``) before the cause is known.
    """

    code = "EKF702"
    name = "lane-switch-whipsaw"
    scope = "log"

    def run(self, ctx):
        summary = selection_summary(ctx.log)
        if not summary or not summary["whipsaw"]:
            return []
        eps = summary["whipsaw"]
        n = sum(e["count"] for e in eps)
        insts = sorted({i for e in eps for i in e["instances"]})
        spans = [[e["t_start"], e["t_end"]] for e in eps]
        msg = (f"{n} primary-instance switches between EKF {', '.join(map(str, insts))} from "
               f"{spans[0][0]:.1f} s to {spans[-1][1]:.1f} s ({len(eps)} episode(s) of >= "
               f"{WHIPSAW_MIN_SWITCHES} switches less than {WHIPSAW_GAP_S:g} s apart)")
        return [self.finding("warn", msg, t_start=spans[0][0], t_end=spans[-1][1], spans=spans)]
