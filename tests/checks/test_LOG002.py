"""LOG002 parser-warning: what the parser met that limits the conclusions is said, once per warning."""

from __future__ import annotations

from conftest import real_log_path

from auditor import audit_path


def test_a_corrupt_ulog_says_so():
    # px4-ulog-rs's fixture has a data message with an id no subscription declares
    result = audit_path(real_log_path("px4-ulog-rs__corrupt_unregistered_msg_id.ulg"))
    log002 = [f for f in result.findings if f.code == "LOG002"]
    assert [f.message for f in log002] == result.warnings       # one info finding per parser warning
    assert all(f.severity == "info" and f.sensor is None for f in log002)
    assert any("corrupt" in f.message for f in log002)
    assert any("unsubscribed message id(s) 32812" in f.message for f in log002)


def test_a_clean_simulated_ulog_has_none(audited):
    report, _, log = audited("healthy")
    assert log.warnings == [] and not [f for f in report["findings"] if f["code"] == "LOG002"]
