"""The audit of every real PX4 log in shared/real_logs: a verdict or a reason for every stream."""

import pytest
from conftest import real_logs

from auditor import audit

PX4_LOGS = real_logs((".ulg",))


@pytest.mark.skipif(not PX4_LOGS, reason="shared/real_logs not found")
@pytest.mark.parametrize("name", PX4_LOGS)
def test_every_stream_gets_a_verdict_or_a_reason(name, logs):
    report = audit(logs(name)).to_dict()
    assert report["status"] in ("pass", "warn", "fail")
    for rec in report["sensors"]:
        assert rec["verdict"] in ("consistent", "overconfident", "underconfident", "not_evaluated")
        if rec["verdict"] == "not_evaluated":
            assert rec["reason"]
        else:
            assert rec["nis_band"][0] < rec["nis_band"][1] and rec["windows"] >= 3


def test_inactive_sources_are_not_audited(logs):
    """The magnetometer of an indoor vision flight is not fused: it must not be flagged."""
    log = logs("flight-review-rs__battery_brownout.ulg")
    assert log.stream("mag", 0) is None
    report = audit(log).to_dict()
    assert not [f for f in report["findings"] if f["sensor"] == "mag"]
