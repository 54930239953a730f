"""EKF901 root cause: one fault that disturbs several streams is named once, the other streams'
diagnoses are marked as its consequences.

Runs after every stream check (scope ``post``) and reads what they wrote: each stream's
``diagnoses`` and evidence. A consequence's diagnoses move from ``diagnoses`` (the stream's own
faults) to ``consequences`` and the record gets ``consequence_of``; its findings become ``info``
and say what they follow from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parsers.model import hold_onto

from ..engine import air_samples, segments
from ..stats.coupling import shared_error, trailing_mean
from .base import Check, register
from .thresholds import MIN_SHARED_R, SHARED_ALPHA, SHARED_MEMORY_S

#: other height streams a vertical state error must show in with the baro's sign
OTHER_HEIGHTS = ("gnss_hgt", "rng_hgt", "ev_hgt")

#: diagnosis -> the finding codes that report it (downgraded on a consequence stream)
CODES = {"overconfident": ("EKF101",), "non_white": ("EKF201",), "biased": ("EKF301",),
         "drifting": ("EKF302",), "time_delay": ("EKF501",)}


@dataclass(frozen=True)
class Rule:
    """``root`` showing one of ``root_diagnoses`` explains ``follows`` diagnoses on ``streams``."""

    root: str
    root_diagnoses: frozenset
    streams: tuple
    follows: frozenset
    why: str
    motion_model: bool = False     # root is the prediction model, seen through ``root``
    slow_only: bool = False        # only a non-whiteness found by the variance ratio alone follows


RULES = (
    Rule("heading", frozenset({"biased"}), ("gnss_vel", "gnss_pos"),
         frozenset({"non_white", "overconfident", "biased", "time_delay"}),
         "a heading error turns the accelerometer's thrust into the wrong direction, so the GNSS innovations "
         "follow the manoeuvres; fix the heading first"),
    Rule("gnss_vel", frozenset({"time_delay"}), ("gnss_pos",), frozenset({"non_white", "overconfident"}),
         "the receiver's delay shows in its position as well; fix the delay first"),
    Rule("gnss_vel", frozenset({"time_delay"}), ("heading",), frozenset({"non_white"}),
         "the filter corrects its yaw against late velocities in every turn, so the heading wanders with the "
         "turns too; fix the delay first", slow_only=True),
    Rule("baro_hgt", frozenset({"drifting"}), ("gnss_vel",), frozenset({"biased"}),
         "the filter follows the drifting barometer, so its vertical velocity disagrees with GNSS"),
    Rule("gnss_vel", frozenset({"overconfident", "non_white"}), ("baro_hgt",), frozenset({"non_white", "overconfident"}),
         "the prediction (IMU and process noise) misses the vehicle's motion: GNSS velocity and the barometer "
         "both follow the accelerations; fix the process noise / motion model, not the barometer", True),
    Rule("gnss_vel", frozenset({"overconfident"}), ("baro_hgt",), frozenset({"non_white"}),
         "the filter over-trusts the GNSS velocity and follows its noise; integrated, that noise is a slowly "
         "wandering height error the barometer sees as a long tail of small correlations; fix the GNSS noise first",
         slow_only=True),
)


def _slow_only(rec) -> bool:
    """Non-white by the variance ratio alone (EKF201): a slow error, no large correlation at any lag."""
    per_axis = (rec.evidence.get("whiteness") or {}).get("per_axis") or []
    bad = [e for e in per_axis if not e.get("white", True)]
    return bool(bad) and all(e.get("by") == "variance_ratio" for e in bad)


def shares_state_error(log, baro, vel) -> tuple[bool, dict | None]:
    """Do the baro innovations carry the same vertical error as the GNSS vertical velocity's?

    H0: the normalised baro innovations ``x`` (held onto the GNSS times, in air) are independent
    of the mean of the normalised GNSS vertical-velocity innovations over the last
    ``SHARED_MEMORY_S`` seconds ``y`` (the velocity error a height error accumulates; samples the
    filter rejected are left out of the mean). Test: Fisher's z of their correlation with
    Bartlett's ``n_eff = n / (1 + 2 sum_k rho_x(k) rho_y(k))`` (``auditor.stats.coupling``), two
    sided at ``SHARED_ALPHA``; a shared error also needs ``r >= MIN_SHARED_R`` (positive: both
    innovations are predicted - observed of the same vertical state). A vertical state error shows
    with the same sign in every height innovation: where another height stream is logged (``OTHER_HEIGHTS``)
    and its innovations move significantly *against* the baro's (same test, r < 0), baro and that
    sensor disagree with each other - an error of one of them, not of the state - and the baro is
    not a consequence. Returns (shared, evidence).
    """
    if vel is None or vel.dim < 3 or baro.n < 30:
        return False, None
    air = air_samples(log, vel.time_us, False)
    t = vel.time_us[air]
    with np.errstate(invalid="ignore", divide="ignore"):
        yv = vel.innovation[air][:, 2] / np.sqrt(vel.innovation_variance[air][:, 2])
        xb = baro.innovation[:, 0] / np.sqrt(baro.innovation_variance[:, 0])
    okb = np.isfinite(xb)
    if okb.sum() < 30:
        return False, None
    seg = segments(t, log.in_air, 10.0)
    x = hold_onto(baro.time_us[okb], xb[okb], t, max_age_us=1_000_000)
    y = trailing_mean(yv, t, SHARED_MEMORY_S, seg)
    c = shared_error(x, y, seg)
    if not np.isfinite(c.r):
        return False, None
    ev = {"r": round(c.r, 3), "p_value": float(f"{c.p_value:.3g}"), "n": c.n, "n_eff": round(c.n_eff, 1),
          "velocity_window_s": SHARED_MEMORY_S}
    shared = c.shared(SHARED_ALPHA, MIN_SHARED_R)
    for h in log.streams:
        if h.sensor not in OTHER_HEIGHTS or h.instance != baro.instance or h.n < 30:
            continue
        with np.errstate(invalid="ignore", divide="ignore"):
            xh = h.innovation[:, 0] / np.sqrt(h.innovation_variance[:, 0])
        okh = np.isfinite(xh)
        if okh.sum() < 30:
            continue
        d = shared_error(x, hold_onto(h.time_us[okh], xh[okh], t, max_age_us=1_000_000), seg)
        if np.isfinite(d.p_value) and d.p_value < SHARED_ALPHA and d.r < 0:
            ev["against"] = {"sensor": h.sensor, "r": round(d.r, 3), "p_value": float(f"{d.p_value:.3g}")}
            shared = False
    return shared, ev


@register
class RootCause(Check):
    """What it detects
    ----------------
    One fault seen on several streams. Rules, per EKF instance: a biased heading (EKF301/EKF303)
    explains GNSS velocity and position that are non-white, overconfident, biased or delayed (a yaw
    error rotates the accelerometer's thrust); a GNSS-velocity delay explains the GNSS position's
    non-whiteness, and a heading non-white by the variance ratio alone (the filter corrects its yaw
    against late velocities in every turn: slow wander, no large correlation); a drifting barometer
    explains a GNSS vertical-velocity bias; GNSS velocity that is overconfident or non-white explains a non-white or overconfident barometer *when the baro
    innovations carry the same vertical error as the GNSS vertical-velocity innovations*
    (correlation of the normalised baro innovation with the mean normalised GNSS vertical-velocity
    innovation of the last ${SHARED_MEMORY_S} s, the velocity error a height error accumulates,
    >= ${MIN_SHARED_R}; Fisher test with Bartlett's n_eff at ${SHARED_ALPHA_PCT} %,
    ``auditor/stats/coupling.py``), and no other height stream (GNSS, range finder, vision) whose innovations
    move significantly against the baro's: the two sensors have independent noise, so a shared error is
    in the filter's vertical state - the prediction misses the motion (unmodelled dynamics,
    process noise too small) - not in the barometer; GNSS velocity that is overconfident explains a
    barometer that is non-white by the variance ratio alone (EKF201: a long tail of small
    correlations, no large one): the filter follows the over-trusted GNSS velocity noise, which
    integrates into a slowly wandering height error. The root keeps its diagnoses and findings; each consequence's
    diagnoses move to its record's ``consequences`` with ``consequence_of`` naming the root, and
    its findings become info.

    Why it matters
    --------------
    Equal findings on every stream send the user to retune the sensors that were only carrying
    the symptom: inflating GNSS noise to hide a compass error, or baro noise to hide a motion
    model that lags the vehicle.

    Example
    -------
    Compass 5 deg off: heading biased (root); GNSS velocity non-white and GNSS position non-white
    marked as its consequences.

    Fix
    ---
    Fix the root (its own finding names the parameter), re-fly, then re-audit the consequences.
    """

    code = "EKF901"
    name = "root-cause"
    scope = "post"

    def run(self, ctx):
        log = ctx.log
        by_key = {(ev.record.instance, ev.record.sensor): ev for ev in ctx.evaluations}
        out = []
        for inst in sorted({k[0] for k in by_key}):
            for rule in RULES:
                root = by_key.get((inst, rule.root))
                if root is None or not (set(root.record.diagnoses) & rule.root_diagnoses):
                    continue
                marked = []
                for name in rule.streams:
                    r = by_key.get((inst, name))
                    if r is None or r.record.evidence.get("consequence_of"):
                        continue
                    rec = r.record
                    follow = set(rec.diagnoses) & rule.follows
                    if rec.verdict == "overconfident" and "overconfident" in rule.follows:
                        follow.add("overconfident")
                    if not follow or (rule.slow_only and not _slow_only(rec)):
                        continue
                    if rule.motion_model:
                        if set(rec.diagnoses) & {"biased", "drifting", "glitches", "time_delay"}:
                            continue      # a fault of its own, not only the motion
                        ok, shared = shares_state_error(log, r.stream, root.stream)
                        rec.evidence["shared_error_r"] = shared and shared["r"]
                        rec.evidence["shared_error"] = shared
                        if not ok:
                            continue
                    rec.evidence["consequences"] = sorted(follow)
                    rec.diagnoses[:] = [d for d in rec.diagnoses if d not in follow]
                    rec.evidence["consequence_of"] = {"sensor": rule.root, "instance": inst,
                                             "diagnoses": sorted(set(root.record.diagnoses) & rule.root_diagnoses),
                                             "why": rule.why}
                    codes = {c for d in follow for c in CODES.get(d, ())}
                    for f in ctx.findings:
                        if f.sensor == name and f.instance == inst and f.code in codes:
                            f.severity = "info"
                            f.message = f"(consequence of {rule.root}) " + f.message
                    marked.append(f"{name} ({', '.join(sorted(follow))})")
                if marked:
                    what = "the prediction model, seen on " + rule.root if rule.motion_model else rule.root
                    roots = ", ".join(sorted(set(root.record.diagnoses) & rule.root_diagnoses))
                    msg = (f"EKF {inst}: one root, {what} ({roots}); consequences: {'; '.join(marked)}: {rule.why}")
                    out.append(self.finding("warn", msg, sensor=rule.root, instance=inst))
        return out
