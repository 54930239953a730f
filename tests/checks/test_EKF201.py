"""EKF201 innovations-not-white: correlated normalised innovations (process noise too small)."""

from __future__ import annotations

from known_faults import sensor


def test_q_too_small_is_non_white(audited):
    # process noise (accel, gyro) 10x too small: the filter lags the motion, its innovations correlate
    report, _, _ = audited("q_too_small")
    assert "non_white" in sensor(report, "gnss_pos")["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF201" and f["sensor"] == "gnss_pos"]
    assert not sensor(report, "gnss_pos")["whiteness"]["white"]
