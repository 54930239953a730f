"""The audit: a pure function of a :class:`FlightLog`, returning plain serialisable data.

``audit(log)`` selects the samples each statistic may use (in air, active, de-duplicated: the
parsers already removed repeats and resets), computes the windowed NIS test per stream, runs
every registered check and returns a dict (JSON-ready: only str, int, float, bool, None,
lists and dicts). The CLI, the terminal table, the rerun timeline and fleet screening all
render this one result.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from parsers.model import FlightLog, InnovationStream

from .report.result import SCHEMA_VERSION, AuditResult

from .stats.bias import median
from .stats.consistency import (
    binomial_excess_pvalue, chi2_band, chi2_median, dequantised_ratio, nis, window_bands, windowed_means, worst_axis_to_chi2_1,
)


# Pseudo-measurements are assumptions, not sensors: their "innovation" is vehicle motion or a
# constraint, so a chi-square test of them says nothing about the filter's honesty.
PSEUDO_MEASUREMENTS = {
    "gravity": "pseudo-measurement (accelerometer assumed to read gravity): its innovation is vehicle "
               "acceleration, not sensor noise",
    "fake_pos": "pseudo-measurement (fake position while no aiding source is active)",
    "fake_hgt": "pseudo-measurement (fake height while no height source is active)",
}


@dataclass
class AuditConfig:
    """Knobs of the audit; defaults are what the tests and the accuracy benchmark use."""

    alpha: float = 0.05            # two-sided false-alarm probability of each window's band
    family_alpha: float = 0.01     # per-flight false-alarm probability of a consistency verdict
    target_window: int = 50        # samples per window when the stream is long enough
    min_window: int = 10           # floor on samples per window (low-rate logging)
    min_windows: int = 3           # fewer windows than this: not evaluated
    min_samples: int = 30          # fewer in-air samples than this: not evaluated
    min_effect: float = 1.5        # NIS mean / dim beyond which a significant excess is a verdict
    include_ground: bool = False   # evaluate on-ground samples too (bench tests)
    gap_factor: float = 10.0       # a gap > gap_factor x median spacing starts a new segment


@dataclass
class StreamResult:
    """Per-stream evaluation shared by all stream checks (arrays stay out of the JSON)."""

    stream: InnovationStream
    mask: np.ndarray                    # rows used (in air, finite NIS)
    nis: np.ndarray                     # per-sample NIS of the used rows
    segment: np.ndarray                 # segment id per used row
    record: dict                        # the JSON sensor record
    window: int = 0
    win_start: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    win_stop: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    win_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    win_low: np.ndarray = field(default_factory=lambda: np.zeros(0))    # each window's own band
    win_high: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cache: dict = field(default_factory=dict, repr=False)   # derived arrays shared by the checks

    @property
    def evaluated(self) -> bool:
        return self.record["verdict"] != "not_evaluated"

    @property
    def time_s(self) -> np.ndarray:
        return self.stream.time_us[self.mask] * 1e-6

    def window_spans(self, which: np.ndarray) -> list[list[float]]:
        """Merge flagged consecutive windows into [t_start, t_end] spans (seconds)."""
        t = self.time_s
        spans: list[list[float]] = []
        for i in np.flatnonzero(which):
            a, b = float(t[self.win_start[i]]), float(t[self.win_stop[i] - 1])
            if spans and i - 1 >= 0 and which[i - 1] and self.segment[self.win_start[i]] == \
                    self.segment[self.win_start[i - 1]]:
                spans[-1][1] = b
            else:
                spans.append([a, b])
        return spans


@dataclass
class LogContext:
    log: FlightLog
    config: AuditConfig
    results: list[StreamResult]


@dataclass
class StreamContext:
    log: FlightLog
    config: AuditConfig
    result: StreamResult
    stream_alpha: float               # family alpha split over the evaluated streams (Bonferroni)
    peers: dict = field(default_factory=dict)   # id(stream) -> StreamResult of this audit

    @property
    def stream(self) -> InnovationStream:
        return self.result.stream

    def context_for(self, stream: InnovationStream) -> "StreamContext":
        """The context of another stream of the same log (its evaluation reused, not redone)."""
        r = self.peers.get(id(stream))
        if r is None or r.stream is not stream:
            r = evaluate_stream(self.log, stream, self.config)
        return StreamContext(self.log, self.config, r, self.stream_alpha, self.peers)

    @property
    def record(self) -> dict:
        return self.result.record


def stream_nis(s: InnovationStream) -> tuple[np.ndarray, int]:
    """Per-sample NIS of a stream and its degrees of freedom, by how the log lets it be rebuilt.

    * ``per_axis`` (PX4): ``sum_i nu_i^2 / S_ii``, dof = dim.
    * ``exact`` (one axis, ArduPilot): ``gate^2 * r`` from the logged ratio, dof 1.
    * ``pooled`` (ArduPilot GNSS): the firmware logs r = sum nu^2 / (gate^2 sum S), so
      ``dim * gate^2 * r`` = sum nu_i^2 / mean(S); E = dim, its distribution approximately chi2(dim).
    * ``worst_axis`` (ArduPilot 3-axis mag): m = gate^2 * r = max_i nu_i^2/S_ii, mapped to an
      equivalent chi2(1) value (:func:`worst_axis_to_chi2_1`), dof 1.

    The ArduPilot kinds use the ratio, not nu^2/S: rows whose truncated ratio reads 0 have no
    implied S but a known, tiny NIS, and dropping them would bias the test high.
    """
    if s.nis_kind == "filtered":   # a low-pass filtered ratio: no NIS can be rebuilt
        return np.full(s.n, np.nan), 1
    if s.nis_kind == "per_axis" or not s.gate:
        return nis(s.innovation, s.innovation_variance), s.dim
    r = s.test_ratio[:, 0] if s.test_ratio.ndim == 2 else s.test_ratio
    value = dequantised_ratio(r, s.ratio_quantum) * s.gate**2
    if s.nis_kind == "exact":
        return value, 1
    if s.nis_kind == "pooled":
        return s.dim * value, s.dim
    return worst_axis_to_chi2_1(value, s.dim), 1


def segments(time_us: np.ndarray, in_air: list[tuple[int, int]], gap_factor: float) -> np.ndarray:
    """Segment id per sample: a new segment at each in-air phase and at each data gap."""
    if len(time_us) < 2:
        return np.zeros(len(time_us), dtype=int)
    dt = np.diff(time_us)
    med = median(dt) if len(dt) else 0
    new = np.concatenate([[False], dt > gap_factor * max(med, 1)])
    if in_air:
        starts = np.array([a for a, _ in in_air])
        phase = np.searchsorted(starts, time_us, side="right")
        new |= np.concatenate([[False], phase[1:] != phase[:-1]])
    return np.cumsum(new)


def air_samples(log: FlightLog, time_us: np.ndarray, include_ground: bool) -> np.ndarray:
    """Which samples the statistics may use: in air, or all of them with ``include_ground`` or
    when the in-air state is unknown (said in a LOG003 finding)."""
    if include_ground or log.in_air_source.startswith("unknown"):
        return np.ones(len(time_us), bool)
    return log.in_air_mask(time_us)


def _window_length(n: int, cfg: AuditConfig) -> int:
    """Samples per window: the target if there is room for 5 windows, else n/5, floored."""
    if n >= 5 * cfg.target_window:
        return cfg.target_window
    return max(cfg.min_window, n // 5)


def _base_record(s: InnovationStream) -> dict:
    return {
        "sensor": s.sensor, "instance": s.instance, "primary": False, "dim": s.dim, "dof": s.dim,
        "samples": 0, "logged_samples": s.n, "rate_hz": None, "nis_mean": None, "nis_ratio": None,
        "nis_band": None, "window": None, "windows": 0, "windows_high": 0, "windows_low": 0,
        "effect": None, "p_high": None, "p_low": None, "verdict": "not_evaluated", "reason": None,
        "rejected": {"count": int(s.rejected.sum()), "fraction": round(float(s.rejected.mean()), 4) if s.n else 0.0,
                     "intervals": []},
        "nis_kind": s.nis_kind, "source": s.provenance.topic,
        "gate": s.gate, "gate_param": s.gate_param, "noise_param": s.noise_param,
        "delay_param": s.delay_param, "units": s.units, "axes": list(s.axes), "notes": list(s.provenance.notes),
        "diagnoses": [],
    }


def evaluate_stream(log: FlightLog, s: InnovationStream, cfg: AuditConfig) -> StreamResult:
    """Select the usable samples of one stream and compute its windowed NIS (no verdict yet)."""
    rec = _base_record(s)
    if s.n:
        dt = np.diff(s.time_us)
        if len(dt) and median(dt) > 0:
            rec["rate_hz"] = round(float(1e6 / median(dt)), 3)
    per_sample, dof = stream_nis(s)
    rec["dof"] = dof
    finite = np.isfinite(per_sample)
    in_air = air_samples(log, s.time_us, cfg.include_ground)
    mask = finite & in_air
    result = StreamResult(stream=s, mask=mask, nis=per_sample[mask], segment=np.zeros(0, int), record=rec)
    n = int(mask.sum())
    rec["samples"] = n
    # primary: the instance the vehicle flew on for most of the evaluated samples
    t_primary = s.time_us[mask] if n else s.time_us[:1]
    rec["primary"] = bool(len(t_primary) and np.mean(log.primary_at(t_primary) == s.instance) > 0.5)

    reason = None
    if s.not_evaluable:
        reason = s.not_evaluable
    elif s.sensor in PSEUDO_MEASUREMENTS:
        reason = PSEUDO_MEASUREMENTS[s.sensor]
    elif not finite.any():
        reason = ("no innovation variance logged" if s.nis_kind == "per_axis" else
                  "neither innovation variance nor test ratio logged for this sensor")
    elif not log.in_air and not in_air.any():
        reason = "the vehicle never left the ground in this log (use --include-ground for bench logs)"
    elif not in_air.any():
        reason = "no samples while in air"
    elif n < cfg.min_samples:
        reason = f"only {n} in-air samples (need {cfg.min_samples})"
    if reason:
        rec["reason"] = reason
        return result

    result.segment = segments(s.time_us[mask], log.in_air, cfg.gap_factor)
    window = _window_length(n, cfg)
    w = windowed_means(result.nis, window, result.segment)
    if len(w.mean) < cfg.min_windows:
        rec["reason"] = (f"only {len(w.mean)} windows of {window} samples fit in the in-air data "
                         f"(need {cfg.min_windows})")
        return result
    band = chi2_band(window, dof, cfg.alpha)  # the nominal band; each window is tested against its own
    low, high = window_bands(w.size, dof, cfg.alpha)
    result.window, result.win_start, result.win_stop, result.win_mean = window, w.start, w.stop, w.mean
    result.win_low, result.win_high = low, high
    rec.update({
        "nis_mean": round(float(np.mean(result.nis)), 4),
        "nis_ratio": round(float(np.mean(result.nis) / dof), 4),
        # the effect size the verdict uses: median NIS over the median of chi2(dof), a robust estimate of
        # the factor S is off by, so glitch bursts cannot make a stream "overconfident" (nor hide that
        # most of it is underconfident); the gating checks report the bursts instead
        "effect": round(float(median(result.nis) / chi2_median(dof)), 4),
        "nis_band": [round(band.low, 4), round(band.high, 4)],
        "window": window, "windows": int(len(w.mean)),
        "windows_high": int(np.sum(w.mean > high)), "windows_low": int(np.sum(w.mean < low)),
    })
    rec["p_high"] = binomial_excess_pvalue(rec["windows_high"], rec["windows"], cfg.alpha / 2)
    rec["p_low"] = binomial_excess_pvalue(rec["windows_low"], rec["windows"], cfg.alpha / 2)
    return result


def decide_verdict(rec: dict, stream_alpha: float, cfg: AuditConfig) -> None:
    """Verdict from the windows' binomial excess (false-alarm controlled) and the effect size.

    A stream is *overconfident* when significantly more windows than the band's alpha/2 lie above
    the band (p < stream_alpha) **and** its NIS mean is at least ``min_effect`` times dim(z);
    *underconfident* symmetrically below; otherwise *consistent*. The effect size is the median
    NIS over the median of chi2(dof), robust to glitch bursts that the gating check reports instead.
    """
    if rec["verdict"] != "not_evaluated" or rec["reason"]:
        return
    ratio = rec["effect"]
    high = rec["p_high"] < stream_alpha and ratio >= cfg.min_effect
    low = rec["p_low"] < stream_alpha and ratio <= 1 / cfg.min_effect
    if high:
        rec["verdict"] = "overconfident"
    elif low:
        rec["verdict"] = "underconfident"
    else:
        rec["verdict"] = "consistent"


def audit(log: FlightLog, config: AuditConfig | None = None) -> AuditResult:
    """Audit one flight log (see module docstring)."""
    return AuditResult.from_dict(_report_dict(log, config))


def _report_dict(log: FlightLog, config: AuditConfig | None = None) -> dict:
    from .checks import all_checks

    cfg = config or AuditConfig()
    results = [evaluate_stream(log, s, cfg) for s in log.streams]
    candidates = [r for r in results if r.record["reason"] is None]
    stream_alpha = cfg.family_alpha / max(1, len(candidates))
    for r in results:
        decide_verdict(r.record, stream_alpha, cfg)
        if r.record["verdict"] in ("overconfident", "underconfident"):
            r.record["diagnoses"].append(r.record["verdict"])

    checks = all_checks()
    findings = []
    log_ctx = LogContext(log, cfg, results)
    for check in checks:
        if check.scope == "log":
            findings += check.run(log_ctx)
    peers = {id(r.stream): r for r in results}
    for r in results:
        ctx = StreamContext(log, cfg, r, stream_alpha, peers)
        for check in checks:
            if check.scope == "stream":
                findings += check.run(ctx)

    from .checks.diagnostics import nees_summary

    severities = {f.severity for f in findings}
    status = "fail" if "fail" in severities else "warn" if "warn" in severities else "pass"
    return {
        "schema_version": SCHEMA_VERSION,
        "log": {
            "path": log.path, "format": log.format, "autopilot": log.autopilot, "firmware": log.firmware,
            "vehicle": log.vehicle, "estimator": log.estimator, "duration_s": round(log.duration_s, 3),
            "start_s": log.start_us * 1e-6, "sha256": log.sha256,
        },
        "status": status,
        "config": asdict(cfg),
        "in_air": {"intervals_s": [[a * 1e-6, b * 1e-6] for a, b in log.in_air], "source": log.in_air_source},
        "instances": log.instances,
        "sensors": [r.record for r in results],
        "nees": nees_summary(log, cfg),   # None when the log carries no ground truth
        "findings": [f.to_dict() for f in findings],
        "recommendations": recommendations([f.to_dict() for f in findings]),
        "warnings": list(log.warnings),
        **_selection_block(log),
    }


def _selection_block(log: FlightLog) -> dict:
    """The log-level lane-switch record, present only when the log holds an instance selection."""
    from .checks.selection import selection_summary
    summary = selection_summary(log)
    return {} if summary is None else {"selection": summary}


def recommendations(findings: list[dict]) -> list[dict]:
    """One recommendation per parameter from the findings' fixes.

    Several sensors can point at one parameter (PX4 gnss_pos and gnss_hgt both scale with
    ``EKF2_GPS_P_NOISE``; every EKF instance shares the parameters). Agreeing suggestions (within
    5 %) give that value; disagreeing ones give the cautious choice: the largest noise or gate
    (under-stating noise is the dangerous side), the median delay.
    """
    by_param: dict[str, list[dict]] = {}
    for f in findings:
        fix = f.get("fix")
        if fix and fix.get("param") and fix.get("suggested") is not None:
            by_param.setdefault(fix["param"], []).append(f)
    out = []
    for param, fs in sorted(by_param.items()):
        values = np.array([f["fix"]["suggested"] for f in fs], dtype=float)
        agree = bool(np.ptp(values) <= 0.05 * max(np.max(np.abs(values)), 1e-12))
        delay = "DELAY" in param.upper()
        value = float(median(values)) if (delay or agree) else float(np.max(values))
        if len(fs) == 1:
            why = "from one finding"
        elif agree:
            why = f"{len(fs)} findings agree"
        else:
            why = (f"{len(fs)} findings range {np.min(values):.4g} to {np.max(values):.4g}: "
                   + ("their median" if delay else "the largest, as under-stated noise is the dangerous side"))
        out.append({"param": param, "current": fs[0]["fix"].get("current"), "suggested": round(value, 4),
                    "why": why, "from": [{"code": f["code"], "sensor": f["sensor"], "instance": f["instance"],
                                          "suggested": f["fix"]["suggested"]} for f in fs]})
    return out
