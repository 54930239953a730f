"""NEES against ground truth (EKF6xx): the state itself, not only what the sensors see."""

from __future__ import annotations

import math

from .base import Check, Fix, register
from .common import param, process_noise_param
from .thresholds import MAX_NOISE_FACTOR, NEES_UNSEEN_FACTOR


@register
class NeesOverconfident(Check):
    """What it detects
    ----------------
    Where the log carries ground truth (PX4 ``vehicle_local_position_groundtruth``, ArduPilot
    SIM/SIM2, the simulator), the normalised estimation error squared NEES = sum_i e_i^2 / P_ii of
    the states whose covariance is logged - position and velocity, diagonal of P only (cross
    terms are not logged) - is averaged over windows of at least 1 s and tested against the
    chi-square band. The errors are correlated over seconds, so the test of the time-average uses
    the effective sample size N_eff of the NEES series: N_eff x mean ~ chi2(N_eff x dim) under
    consistency (${FAMILY_ALPHA_PCT} % per flight, split over the groups). Reported as *overconfident* when
    NEES / dim >= ${MIN_EFFECT} and the test rejects, and as "overconfident in a direction
    no sensor sees" when the NEES ratio is more than ${NEES_UNSEEN_FACTOR}x the NIS ratio of the sensor measuring the
    same states.

    Why it matters
    --------------
    NIS can only judge what a sensor measures; NEES judges the state itself. A filter can pass
    every NIS test and still be overconfident in a state the sensors do not observe well (a
    height drift between baro fixes, a velocity the position fixes only constrain slowly).

    Example
    -------
    Process noise 10x too small: position NEES ratio 6.2 (band [2.6, 3.5] per 1 s window) while the
    GNSS position NIS ratio is 1.2.

    Fix
    ---
    Raise the process noise of the states in question (PX4 ``EKF2_ACC_NOISE``, ArduPilot
    ``EK3_ACC_P_NSE``), suggested x sqrt(NEES ratio) capped at ${MAX_NOISE_FACTOR}x; the NIS of the sensors will not
    show it. The report's top-level ``nees`` block holds the numbers (``auditor.engine.nees_summary``).
    """

    code = "EKF601"
    name = "nees-overconfident"
    scope = "log"
    needs = ("nees",)

    def run(self, ctx):
        summary = ctx.evidence("nees")
        if summary is None:
            return []
        findings = []
        name = process_noise_param(ctx.log, "gnss_pos")    # position and velocity: the accelerometer's
        cur = param(ctx.log, name)
        for group, g in summary["groups"].items():
            if g["verdict"] != "overconfident":
                continue
            nis_ratio = g["nis_ratio"]
            unseen = nis_ratio is not None and g["nees_ratio"] > NEES_UNSEEN_FACTOR * max(nis_ratio, 1.0)
            factor = min(MAX_NOISE_FACTOR, math.sqrt(g["nees_ratio"]))
            msg = (f"{group} NEES (EKF {summary.get('instance')}, {g['dim']} states, diagonal of P): "
                   f"mean {g['nees_mean']:.2f} = {g['nees_ratio']:.2f} x dim; {g['windows_high']} of {g['windows']} "
                   f"windows above the band {g['band']}")
            if unseen:
                msg += (f"; the {g['nis_sensor']} NIS ratio is only {nis_ratio:.2f}: overconfident in a direction "
                        "no sensor sees")
            repair = Fix(name, cur, round(cur * factor, 4) if cur is not None else None,
                         f"the filter's {group} covariance is {g['nees_ratio']:.1f}x too small against truth; raise the "
                         f"process noise by sqrt(NEES ratio) = {factor:.2f} (capped at {MAX_NOISE_FACTOR:g}x)")
            msg += f" (truth: {summary['truth']}; a frame or clock mismatch between truth and the EKF also inflates NEES)"
            findings.append(self.finding("warn", msg, fix=repair))
        return findings
