"""LOG003 in-air-unknown: without a landed/in-air state the whole log is evaluated, and said so."""

from __future__ import annotations

from dataclasses import replace

from auditor import AuditConfig, audit


def test_unknown_in_air_state_is_reported_and_ground_time_is_used(audited):
    _, _, log = audited("healthy")
    unknown = replace(log, in_air=[], in_air_source="unknown (no land detector logged)")
    result = audit(unknown)
    (f,) = [f for f in result.findings if f.code == "LOG003"]
    assert f.severity == "info" and "unknown (no land detector logged)" in f.message
    # every logged sample is used, not only the in-air ones
    pos = result.sensor("gnss_pos")
    assert pos.samples == pos.logged_samples > audit(log).sensor("gnss_pos").samples


def test_known_in_air_state_or_include_ground_gives_none(audited):
    report, _, log = audited("healthy")
    assert not [f for f in report["findings"] if f["code"] == "LOG003"]
    unknown = replace(log, in_air=[], in_air_source="unknown (no land detector logged)")
    assert not [f for f in audit(unknown, AuditConfig(include_ground=True)).findings if f.code == "LOG003"]
