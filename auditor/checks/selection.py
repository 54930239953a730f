"""EKF instance selection and lane switches (EKF7xx).

A switch changes the estimate the vehicle flies on; its cause is in the outgoing instance's test
ratios.  Both checks read the engine's ``selection`` evidence (:mod:`auditor.engine.lanes`: every
switch with its evidence, the whipsaw episodes), which is also the report's ``selection`` block.
"""

from __future__ import annotations

from ..engine.lanes import WHIPSAW_GAP_S, WHIPSAW_MIN_SWITCHES
from .base import Check, register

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
    needs = ("selection",)

    def run(self, ctx):
        summary = ctx.evidence("selection")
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
    needs = ("selection",)

    def run(self, ctx):
        summary = ctx.evidence("selection")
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
