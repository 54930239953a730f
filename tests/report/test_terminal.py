"""The terminal table renders the typed result: what it prints comes from the AuditResult's fields."""

from __future__ import annotations

import io
from pathlib import Path

from rich.console import Console

from auditor import audit
from auditor.report import AuditResult, render_terminal
from parsers import open_log

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def _render(result) -> str:
    buf = io.StringIO()
    render_terminal(result, Console(file=buf, width=250, highlight=False, color_system=None))
    return buf.getvalue()


def test_table_rows_and_findings_come_from_the_result():
    result = audit(open_log(SAMPLES / "sim_overconfident_gnss.ulg"))
    text = _render(result)
    pos = result.sensor("gnss_pos")
    assert pos.verdict == "overconfident"
    row = next(line for line in text.splitlines() if " gnss_pos " in line)
    assert f"{pos.nis_mean:.3f}" in row and f"{pos.effect:.2f}" in row and "overconfident" in row
    assert f"[{pos.nis_band[0]:.3f}, {pos.nis_band[1]:.3f}]" in row
    for f in result.findings:
        assert f"{f.code} " in text
    ekf101 = next(f for f in result.findings if f.code == "EKF101" and f.sensor == "gnss_pos")
    assert f"fix: set {ekf101.fix.param} {ekf101.fix.current:.3f} -> {ekf101.fix.suggested:.3f}" in text
    assert "Parameter changes" in text and all(r.param in text for r in result.recommendations)
    assert f"status {result.status}" in text


def test_the_json_round_trip_renders_the_same():
    """A result read back from its JSON (the web server, the fleet) renders exactly like the original."""
    result = audit(open_log(SAMPLES / "sim_glitches.bin"))
    again = AuditResult.from_dict(result.to_dict())
    assert again.to_dict() == result.to_dict()
    assert _render(again) == _render(result)


def test_an_unreadable_log_is_one_line():
    text = _render(AuditResult.failed("x.ulg", "x.ulg: empty file"))
    assert text.strip() == "error x.ulg: empty file"
