"""The run: evaluate every stream, decide the verdicts, run the checks, build the typed result."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable, Protocol

import numpy as np

from parsers.model import FlightLog

from ..advice import advise_findings
from ..report.result import AuditResult, Finding, InAir, LogInfo, Recommendation
from ..stats.bias import median

from .config import AuditConfig
from .context import AuditContext, Evidence
from .evaluation import StreamEvaluation, decide_verdict, evaluate_stream


class Rule(Protocol):
    """What the engine needs of a check (``auditor.checks.Check`` is one)."""

    code: str
    scope: str                    # "stream", "log", or "post" (a log rule after every stream rule)
    needs: tuple[str, ...]        # the evidence ``run`` asks its context for

    def run(self, ctx) -> list[Finding]: ...


@dataclass
class Evaluation:
    """An audit with its working: the typed result and every stream's evaluated arrays.

    ``result`` is what :func:`auditor.audit` returns (``result.to_dict()`` is the JSON);
    ``streams`` are in the order of ``result.sensors`` (``streams[i].record is result.sensors[i]``).
    """

    result: AuditResult
    streams: list[StreamEvaluation]

    def stream(self, sensor: str, instance: int = 0) -> StreamEvaluation | None:
        return next((e for e in self.streams if e.stream.sensor == sensor and e.stream.instance == instance), None)


def run(log: FlightLog, config: AuditConfig | None = None, rules: Iterable[Rule] = (),
        evidence: Iterable[Evidence] = ()) -> Evaluation:
    """Audit ``log`` with ``rules`` (checks) sharing ``evidence``; see :class:`Evaluation`.

    Log rules run first, then every stream rule on every stream, each in the order given; no rule
    depends on another having run (they share evidence through the context instead), except the
    ``post`` rules, which run last and read what the others concluded (``LogContext.findings``,
    the records' diagnoses): the root-cause rule.
    """
    cfg = config or AuditConfig()
    rules = list(rules)
    evaluations = [evaluate_stream(log, s, cfg) for s in log.streams]
    ctx = AuditContext(log, cfg, evaluations, tuple(evidence))
    for rule in rules:
        ctx.check_needs(rule.code, rule.needs)
    for ev in evaluations:
        decide_verdict(ev.record, ctx.stream_alpha, cfg)

    findings: list[Finding] = []
    for rule in rules:
        if rule.scope == "log":
            findings += rule.run(ctx.log_context(rule.needs))
    for ev in evaluations:
        for rule in rules:
            if rule.scope == "stream":
                findings += rule.run(ctx.stream_context(ev, rule.needs))
    ctx.findings = findings
    for rule in rules:
        if rule.scope == "post":      # across streams, after every stream rule (root cause): reads ctx.findings
            findings += rule.run(ctx.log_context(rule.needs))

    advise_findings(log, findings)      # documented ranges, receiver accuracy, SITL (auditor/advice)
    severities = {f.severity for f in findings}
    status = "fail" if "fail" in severities else "warn" if "warn" in severities else "pass"
    result = AuditResult(
        log=LogInfo(path=log.path, format=log.format, autopilot=log.autopilot, firmware=log.firmware,
                    vehicle=log.vehicle, estimator=log.estimator, duration_s=round(log.duration_s, 3),
                    start_s=log.start_us * 1e-6, sha256=log.sha256),
        status=status,
        config=asdict(cfg),
        in_air=InAir(intervals_s=[[a * 1e-6, b * 1e-6] for a, b in log.in_air], source=log.in_air_source),
        instances=log.instances,
        sensors=[ev.record for ev in evaluations],
        nees=ctx.evidence("nees"),      # None when the log carries no ground truth
        findings=findings,
        recommendations=recommendations(findings),
        warnings=list(log.warnings),
        selection=ctx.evidence("selection"),   # None when the log holds no instance selection
    )
    return Evaluation(result=result, streams=evaluations)


def recommendations(findings: list[Finding]) -> list[Recommendation]:
    """One recommendation per parameter from the findings' fixes.

    Several sensors can point at one parameter (PX4 gnss_pos and gnss_hgt both scale with
    ``EKF2_GPS_P_NOISE``; every EKF instance shares the parameters). Agreeing suggestions (within
    5 %) give that value; disagreeing ones give the cautious choice: the largest noise or gate
    (under-stating noise is the dangerous side), the median delay.
    """
    by_param: dict[str, list[Finding]] = {}
    for f in findings:
        if f.fix and f.fix.param and f.fix.suggested is not None:
            by_param.setdefault(f.fix.param, []).append(f)
    out = []
    for param, fs in sorted(by_param.items()):
        values = np.array([f.fix.suggested for f in fs], dtype=float)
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
        out.append(Recommendation(param=param, current=fs[0].fix.current, suggested=round(value, 4), why=why,
                                  sources=[{"code": f.code, "sensor": f.sensor, "instance": f.instance,
                                            "suggested": f.fix.suggested} for f in fs],
                                  notes=sorted({f.fix.note for f in fs if f.fix.note}),
                                  real_vehicle=all(f.fix.real_vehicle for f in fs)))
    return out
