"""The engine's evidence cache: computed once, declared or refused, and no order between checks."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest

from auditor import evaluate
from auditor.checks import all_checks, all_evidence
from auditor.checks.base import Check
from auditor.engine import AuditConfig, Evidence, EvidenceError, run
from parsers import open_log

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


@pytest.fixture(scope="module")
def logs():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = open_log(SAMPLES / name)
        return cache[name]
    return get


def _counting(evidence):
    """The evidence with each compute wrapped to count its calls per (name, stream)."""
    calls = Counter()

    def wrap(spec):
        def compute(ctx):
            key = (spec.name, getattr(ctx, "evaluation", None) and (ctx.stream.sensor, ctx.stream.instance))
            calls[key] += 1
            return spec.compute(ctx)
        return replace(spec, compute=compute)
    return [wrap(e) for e in evidence], calls


@pytest.mark.parametrize("name", ["sim_gnss_delay.ulg", "sim_glitches.ulg"])
def test_each_evidence_is_computed_at_most_once_per_stream(logs, name):
    evidence, calls = _counting(all_evidence())
    run(logs(name), AuditConfig(), all_checks(), evidence)
    assert calls and max(calls.values()) == 1, calls.most_common(3)
    # the GNSS velocity delay is read by EKF201 (its fix), EKF501 (on gnss_vel and for gnss_pos) and
    # EKF502, and the glitch bursts by EKF401 and EKF402: still one computation each
    assert calls[("delay", ("gnss_vel", 0))] == 1
    assert calls[("glitches", ("gnss_pos", 0))] == 1


def _comparable(result):
    """The JSON with the parts whose *order* follows the check order made order-free."""
    d = result.to_dict()
    for s in d["sensors"]:
        s["diagnoses"] = sorted(s["diagnoses"])
    for r in d["recommendations"]:
        r["from"] = sorted(r["from"], key=lambda x: (x["code"], x["sensor"], x["instance"]))
    d["findings"] = sorted(d["findings"], key=lambda f: (f["code"], str(f["sensor"]), str(f["instance"]), f["message"]))
    return d


@pytest.mark.parametrize("name", ["sim_glitches.ulg", "sim_gnss_delay.ulg", "sim_overconfident_gnss.bin",
                                  "flight-review-rs__ekf_failure.ulg"])
def test_checks_run_in_reverse_order_give_the_same_report(logs, name):
    """No hidden order: EKF401/402 need the whiteness that EKF201 reports, EKF201's fix needs the
    delay EKF501 estimates; run backwards, each computes what it needs itself."""
    log = logs(name)
    forward = run(log, AuditConfig(), all_checks(), all_evidence()).result
    backward = run(log, AuditConfig(), list(reversed(all_checks())), all_evidence()).result
    assert forward.findings, "the sample log should give findings"
    assert _comparable(backward) == _comparable(forward)
    assert evaluate(log).result.to_dict() == forward.to_dict()


class _Sneaky(Check):
    code, name, needs = "TST001", "sneaky", ("rows",)

    def run(self, ctx):
        ctx.evidence("delay")   # not declared
        return []


class _Unknown(Check):
    code, name, needs = "TST002", "unknown-need", ("no-such-evidence",)

    def run(self, ctx):
        return []


def test_undeclared_evidence_is_refused(logs):
    with pytest.raises(EvidenceError, match="'delay' used without being declared"):
        run(logs("sim_healthy.ulg"), AuditConfig(), [_Sneaky()], all_evidence())


def test_unknown_needs_fail_before_any_check_runs(logs):
    with pytest.raises(EvidenceError, match="TST002 needs unknown evidence"):
        run(logs("sim_healthy.ulg"), AuditConfig(), [_Sneaky(), _Unknown()], all_evidence())


def test_evidence_depending_on_itself_is_refused(logs):
    loop = Evidence("loop", lambda ctx: ctx.evidence("loop"), needs=("loop",))

    class _Loop(Check):
        code, name, needs = "TST003", "loop", ("loop",)

        def run(self, ctx):
            return ctx.evidence("loop")

    with pytest.raises(EvidenceError, match="depends on itself"):
        run(logs("sim_healthy.ulg"), AuditConfig(), [_Loop()], [loop])


def test_engine_without_checks_still_decides_verdicts(logs):
    """The engine knows no check: with none it still evaluates every stream and gives verdicts."""
    full = evaluate(logs("sim_overconfident_gnss.ulg"))
    bare = run(logs("sim_overconfident_gnss.ulg"))
    assert not bare.result.findings and bare.result.status == "pass"
    assert [s.verdict for s in bare.result.sensors] == [s.verdict for s in full.result.sensors]
    assert "overconfident" in [s.verdict for s in bare.result.sensors]
    assert bare.result.nees == full.result.nees
