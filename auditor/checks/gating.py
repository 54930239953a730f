"""Gating (EKF4xx): rejected fixes (measurements the gate refused) and glitch bursts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parsers.intervals import runs

from ..engine import air_samples, within_effect
from ..stats.bias import median
from ..stats.consistency import binomial_excess_pvalue, nis_per_axis, window_bands, windowed_means
from ..stats import distributions as dist
from .base import Check, Fix, evidence, register
from .common import diagnose, family_alpha
from .thresholds import (
    BURST_MERGE_S, MAX_DECIMATED_HZ, MAX_GLITCH_FRACTION, MAX_LISTED_REJECTIONS, MIN_REJECTION_EXCESS, MIN_REJECTION_FRACTION,
    REJECTION_MERGE_S,
)

PHASES = ("ground_pre", "hover", "cruise", "air", "ground_post", "ground")


def _phases(log, t_us: np.ndarray) -> np.ndarray:
    """Flight phase per sample as an index into PHASES: ground_pre, hover, cruise, air (no
    motion), ground_post, ground (small integers: comparing object strings costs milliseconds)."""
    code = {name: i for i, name in enumerate(PHASES)}
    out = np.full(len(t_us), code["ground"], dtype=np.int8)
    if log.in_air:
        first, last = log.in_air[0][0], log.in_air[-1][1]
        out[t_us < first] = code["ground_pre"]
        out[t_us > last] = code["ground_post"]
        air = log.in_air_mask(t_us)
        out[air] = code["air"]
        if log.motion is not None and len(log.motion.time_us) > 1:
            v = log.motion.velocity_ned
            spd = np.hypot(v[:, 0], v[:, 1])
            sp = np.interp(t_us, log.motion.time_us, spd)
            out[air & (sp < 1.0)] = code["hover"]
            out[air & (sp >= 1.0)] = code["cruise"]
    return out


def chance_rejection(gate: float | None, dim: int) -> float:
    """Probability a consistent sample fails a per-axis gate of ``gate`` sigma on any of dim axes."""
    if not gate:
        return 0.01
    p1 = 2 * dist.norm_sf(gate)
    return float(1 - (1 - p1) ** dim)


def rejections(ctx) -> dict:
    """The ``rejected`` record of a stream: every rejected sample, bursts merged, phases, re-check.

    (The record's keys ``fixes`` / ``fixes_truncated`` list rejected *measurements* - GNSS fixes and
    their like - not repairs.)
    """
    s = ctx.stream
    t_us = s.time_us
    t = t_us * 1e-6
    rej = np.asarray(s.rejected, bool)
    per_axis = nis_per_axis(s.innovation, s.innovation_variance)
    gate = s.gate
    with np.errstate(invalid="ignore"):
        worst = np.nanmax(np.where(np.isfinite(per_axis), per_axis, -np.inf), axis=1)
    worst[~np.isfinite(worst)] = np.nan
    ratio_logged = np.nanmax(np.where(np.isfinite(s.test_ratio), s.test_ratio, -np.inf), axis=1) \
        if s.test_ratio.size else np.full(s.n, np.nan)
    ratio_logged = np.where(np.isfinite(ratio_logged), ratio_logged, np.nan)
    dt = float(median(np.diff(t))) if s.n > 1 else 0.2
    phases = _phases(ctx.log, t_us)
    intervals = []
    would_pass = 0
    for a, b in runs(rej, t, max(REJECTION_MERGE_S, 3 * dt), split_at_gaps=True):
        sel = np.arange(a, b + 1)[rej[a:b + 1]]
        tr = ratio_logged[sel]
        rederived = worst[sel] / gate**2 if gate else np.full(len(sel), np.nan)
        wp = int(np.sum(rederived <= 1.0)) if gate else 0
        would_pass += wp
        intervals.append({"t_start": round(float(t[a]), 3), "t_end": round(float(t[b]), 3), "count": int(len(sel)),
                          "max_test_ratio": None if not np.isfinite(tr).any() else round(float(np.nanmax(tr)), 3),
                          "max_rederived_ratio": None if not np.isfinite(rederived).any()
                          else round(float(np.nanmax(rederived)), 3),
                          "would_pass": wp, "phase": PHASES[phases[a]]})
    idx = np.flatnonzero(rej)
    listed = [[round(float(t[i]), 3), None if not np.isfinite(ratio_logged[i]) else round(float(ratio_logged[i]), 3),
               None if not (gate and np.isfinite(worst[i])) else round(float(worst[i] / gate**2), 3)]
              for i in idx[:MAX_LISTED_REJECTIONS]]
    by_phase = {}
    for i, ph in enumerate(PHASES):
        m = phases == i
        if m.any():
            by_phase[ph] = {"samples": int(m.sum()), "rejected": int(rej[m].sum()),
                            "percent": round(100.0 * float(rej[m].mean()), 2)}
    return {"count": int(rej.sum()), "fraction": round(float(rej.mean()), 5) if s.n else 0.0,
            "intervals": intervals, "fixes": listed, "fixes_truncated": bool(len(idx) > MAX_LISTED_REJECTIONS),
            "fixes_columns": ["t_s", "test_ratio", "rederived_ratio"], "gate": gate, "gate_param": s.gate_param,
            "rederived_would_pass": would_pass, "by_phase": by_phase,
            "chance_fraction": round(chance_rejection(gate, s.dim), 5)}


@dataclass
class GlitchBursts:
    """Glitch bursts of a stream (EKF402's test): used-row times, bursts as index runs, which
    used rows are glitch samples and which were rejected, the NIS ratio outside the bursts."""

    t: np.ndarray
    runs: list[tuple[int, int]]
    out: np.ndarray
    rej: np.ndarray
    ratio: float


@evidence("glitches", needs=("rows", "outliers", "whiteness"))
def glitch_bursts(ctx) -> GlitchBursts | None:
    """Glitch bursts of a stream, or None when the stream is not 'glitches' (EKF401 and EKF402)."""
    if not ctx.evaluation.evaluated:
        return None
    rec, ev, s = ctx.record, ctx.evaluation, ctx.stream
    t, seg = ctx.evidence("rows").t, ctx.evidence("rows").seg
    rej = np.asarray(s.rejected, bool)[ev.mask]
    extreme = ctx.evidence("outliers")
    # rejections count as glitch samples only when the stream rejects significantly more than
    # its gate does by chance (a 2.6-sigma heading gate rejects ~1 % of a healthy stream)
    n = len(ev.nis)
    p0 = chance_rejection(s.gate, s.dim)
    excess = bool(rej.any() and dist.binom_sf(int(rej.sum()) - 1, n, p0) < family_alpha(ctx))
    out = extreme | (rej if excess else False)
    if not extreme.any() or out.mean() > MAX_GLITCH_FRACTION:
        return None
    # one or two marginal outliers are a heavy tail (rebuilt pooled NIS), not a glitch burst
    if extreme.sum() < 3 and float(np.max(ev.nis[extreme])) < 50 * rec.dof:
        return None
    if ctx.evidence("whiteness").non_white:
        return None   # the outliers belong to a stream that is inconsistent outside them too
    bursts = runs(out, t, BURST_MERGE_S, split_at_gaps=True)
    # NIS outside the bursts (with a 1 s guard) must be consistent
    guard = np.zeros(n, bool)
    for a, b in bursts:
        guard |= (t >= t[a] - BURST_MERGE_S) & (t <= t[b] + BURST_MERGE_S)
    outside = ~guard
    # windows as the stream's own, shortened (to the audit's floor) when the bursts leave fewer rows:
    # a 2 Hz log's window is a fifth of the stream, which no stream with a burst has left over
    cfg = ctx.config
    w_len = max(cfg.min_window, min(max(ev.window, cfg.min_window), int(outside.sum()) // 5))
    if outside.sum() < cfg.min_windows * w_len:
        return None
    w = windowed_means(ev.nis[outside], w_len, seg[outside])
    if not len(w.mean):
        return None
    ratio = float(median(w.mean) / rec.dof)
    if not within_effect(ratio, ctx.config.min_effect):
        return None
    # an overconfident verdict must be the bursts' doing: outside them no significant excess of
    # windows above their band (the verdict's own test, on the clean rows)
    low, high = window_bands(w.size, rec.dof, cfg.alpha)
    if rec.verdict == "overconfident" and \
            binomial_excess_pvalue(int(np.sum(w.mean > high)), len(w.mean), cfg.alpha / 2) < ctx.stream_alpha:
        return None
    durations = [t[b] - t[a] for a, b in bursts]
    if sum(durations) > MAX_GLITCH_FRACTION * (t[-1] - t[0]):
        return None
    return GlitchBursts(t=t, runs=bursts, out=out, rej=rej, ratio=ratio)


@register
class RejectedFixes(Check):
    """What it detects
    ----------------
    Every fix (measurement) the autopilot rejected (failed its innovation gate) or timed out, with
    time, its test ratio and the gate; consecutive rejections are merged into intervals (gaps under
    ${REJECTION_MERGE_S} s or 3 samples); the re-derived NIS is re-checked against the gate (a
    rejection the logged innovation and variance would have passed points at a logging or gate
    mismatch); counts and percentages per flight phase (ground, hover, cruise). A finding is raised
    when the in-air rejection rate exceeds what the gate rejects by chance from a consistent sensor
    (2 Phi(-gate) per axis; binomial test at the stream's alpha) and is at least
    ${MIN_REJECTION_EXCESS}x that chance rate and ${MIN_REJECTION_PCT} %; it is only *info* when the rejections
    are glitch bursts on an otherwise consistent stream (EKF402): then the gate did its job. The
    record's ``rejected`` block lists every rejected fix (time, logged test ratio, re-derived
    ratio; the first ${MAX_LISTED_REJECTIONS}).

    Why it matters
    --------------
    A rejected fix is information the filter threw away. Few isolated rejections are the gate
    working (glitches, EKF402); many mean the filter and the sensor disagree for a long time -
    overconfidence, a delay, or a sensor fault - and the filter is running on prediction alone.

    Example
    -------
    GNSS velocity: 204 of 816 in-air fixes rejected (25 %, chance 0.0002 %) in 31 intervals, the
    longest 12 s during cruise; 0 of them would have passed on the re-derived NIS.

    Fix
    ---
    Do not widen the gate first: find why the fixes fail (the NIS, whiteness and delay findings of
    the same sensor). The gate (PX4 ``EKF2_*_GATE``, ArduPilot ``EK3_*_I_GATE``) is named with its
    current value; widening it is only right when the sensor is known good and the NIS says the
    filter is overconfident.
    """

    code = "EKF401"
    name = "rejected-fixes"
    needs = ("glitches",)

    def run(self, ctx):
        rec = ctx.record
        s = ctx.stream
        if s.n == 0:
            rec.rejected = {"count": 0, "fraction": 0.0, "intervals": [], "gate": s.gate,
                            "gate_param": s.gate_param, "rederived_would_pass": 0, "by_phase": {},
                            "chance_fraction": round(chance_rejection(s.gate, s.dim), 5)}
            return []
        info = rejections(ctx)
        rec.rejected = info
        air = air_samples(ctx.log, s.time_us, ctx.config.include_ground)
        n_air = int(air.sum())
        k_air = int(np.asarray(s.rejected)[air].sum())
        if n_air == 0 or k_air == 0 or s.gate is None:
            return []
        p0 = info["chance_fraction"]
        p = float(dist.binom_sf(k_air - 1, n_air, p0))
        info["in_air_p_value"] = p
        # significance AND effect: at least 3x the chance rate (and 2 %): real innovations are a
        # little heavier-tailed than Gaussian, so a 1.8 % rate at a 2.6-sigma gate is not a finding
        if p >= ctx.stream_alpha or k_air / n_air < max(MIN_REJECTION_FRACTION, MIN_REJECTION_EXCESS * p0):
            return []
        longest = max(info["intervals"], key=lambda iv: iv["t_end"] - iv["t_start"])
        severity = "warn"
        if ctx.evidence("glitches") is not None:
            severity = "info"       # the gate doing its job on glitch bursts (EKF402)
        msg = (f"{s.sensor} (EKF {s.instance}): {k_air} of {n_air} in-air fixes rejected "
               f"({100 * k_air / n_air:.1f} %, chance {100 * p0:.2g} % at a {s.gate:g}-sigma gate) in "
               f"{len(info['intervals'])} interval(s), the longest {longest['t_end'] - longest['t_start']:.1f} s "
               f"from {longest['t_start']:.1f} s; {info['rederived_would_pass']} would have passed on the "
               f"re-derived NIS")
        spans = [[iv["t_start"], iv["t_end"]] for iv in info["intervals"]]
        repair = Fix(s.gate_param, s.gate, None,
                     "find why the fixes fail before widening the gate (see this sensor's NIS, whiteness and "
                     "delay findings); widen it only if the sensor is known good")
        return [self.finding(severity, msg, sensor=s.sensor, instance=s.instance, t_start=spans[0][0],
                             t_end=spans[-1][1], spans=spans[:50], fix=repair)]


@register
class Glitches(Check):
    """What it detects
    ----------------
    Isolated bursts of outliers on an otherwise consistent stream: samples the autopilot rejected,
    beyond its gate's chance rate, or whose NIS no consistent sample reaches (chi-square quantile
    1 - alpha/N, Bonferroni over the N samples), grouped into bursts (gaps under ${BURST_MERGE_S} s), while the
    NIS *outside* the bursts is consistent
    (median window mean within [1/${MIN_EFFECT}, ${MIN_EFFECT}] x dim) and the bursts are short against the time
    between them (at most ${MAX_GLITCH_PCT} % of the samples and of the flight).

    Why it matters
    --------------
    Multipath jumps and brief sensor faults are what the innovation gate is for. Told apart from
    a filter that is overconfident everywhere, they call for no retuning at all - inflating R to
    absorb them would weaken the filter on every good sample.

    Example
    -------
    GNSS position: 3 bursts of 2-3 s with test ratios up to 40 (20 m jumps), all rejected; the
    other 780 samples have NIS 1.0 x dim.

    Fix
    ---
    Keep the gate (PX4 ``EKF2_GPS_P_GATE``, ArduPilot ``EK3_POS_I_GATE``; its current value is
    suggested unchanged) and do not inflate the noise; if the bursts were *fused* (not rejected),
    tighten the gate or enable the receiver checks (``EKF2_GPS_CHECK``, ``EK3_GLITCH_RAD``).
    """

    code = "EKF402"
    name = "glitches"
    needs = ("glitches",)

    def run(self, ctx):
        g = ctx.evidence("glitches")
        if g is None:
            return []
        rec, ev, s = ctx.record, ctx.evaluation, ctx.stream
        t, bursts, out, rej, ratio = g.t, g.runs, g.out, g.rej, g.ratio
        diagnose(rec, "glitches")
        fused = int(np.sum(out & ~rej))
        rec.evidence["glitches"] = {"bursts": len(bursts), "samples": int(out.sum()), "fused": fused,
                                    "clean_nis_ratio": round(ratio, 3),
                                    "intervals": [[round(float(t[a]), 3), round(float(t[b]), 3)] for a, b in bursts]}
        if rec.rate_hz and rec.rate_hz < MAX_DECIMATED_HZ:
            rec.evidence["glitches"]["rate_note"] = (
                f"logged at {rec.rate_hz:g} Hz: bursts shorter than {1 / rec.rate_hz:.1f} s can fall between logged "
                "samples, and the logged samples of a burst are a subset of the fixes; counts are lower bounds")
        worst = float(np.nanmax(ev.nis[out]) / rec.dof) if out.any() else float("nan")
        msg = (f"{s.sensor} (EKF {s.instance}): {len(bursts)} glitch burst(s), {int(out.sum())} samples "
               f"({100 * out.mean():.1f} %, {fused} of them fused), NIS up to {worst:.0f} x dim; outside the "
               f"bursts the stream is consistent (median window NIS {ratio:.2f} x dim)")
        if fused:
            repair = Fix(s.gate_param, s.gate, None,
                         "some glitch samples passed the gate and were fused: tighten the gate or enable the "
                         "receiver's own checks (EKF2_GPS_CHECK / EK3_GLITCH_RAD); do not inflate the noise")
        else:
            repair = Fix(s.gate_param, s.gate, s.gate,
                         "the gate rejected every glitch: keep it, and do not inflate the measurement noise "
                         "to absorb them")
        spans = [[float(t[a]), float(t[b])] for a, b in bursts]
        return [self.finding("info", msg, sensor=s.sensor, instance=s.instance, t_start=spans[0][0],
                             t_end=spans[-1][1], spans=spans, fix=repair)]
