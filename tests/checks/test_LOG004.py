"""LOG004 decimated-logging: estimator topics logged slower than 4 Hz are reported."""

from __future__ import annotations

from known_faults import findings, sensor


def test_2hz_logging_is_reported_with_the_rates(audited):
    report, label, _ = audited("healthy", rate="2hz")
    (f,) = findings(report, "LOG004")
    assert f["severity"] == "info"
    assert sensor(report, "gnss_pos")["rate_hz"] < 4.0
    assert f"gnss_pos@{sensor(report, 'gnss_pos')['rate_hz']:.1f} Hz" in f["message"]


def test_full_rate_logging_is_not(audited):
    report, _, _ = audited("healthy")
    assert sensor(report, "gnss_pos")["rate_hz"] >= 4.0
    assert not findings(report, "LOG004")
