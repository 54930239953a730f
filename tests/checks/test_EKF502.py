"""EKF502 lever-arm: a GNSS antenna offset the filter does not know."""

from __future__ import annotations

from known_faults import findings, sensor


def test_unknown_antenna_offset_is_estimated_and_named(audited):
    # 1.5 m forward (EKF2_GPS_POS_X = 0): a 150 s flight resolves it (the default 0.6 m needs longer
    # flights: its interval is about +-0.45 m at 300 s)
    report, label, _ = audited("lever_arm", lever_x=1.5)
    vel = sensor(report, "gnss_vel")
    lo, hi = vel["motion"]["lever_arm_interval_m"][0]
    assert lo < 1.5 < hi and lo > 0                      # the truth inside, zero outside
    assert "non_white" in vel["diagnoses"] and vel["motion"]["correlated"] is True
    (f,) = findings(report, "EKF502", "gnss_vel")
    assert f["severity"] == "warn"
    assert f["fix"]["param"] == "EKF2_GPS_POS_X" and f["fix"]["current"] == 0.0
    assert f["fix"]["suggested"] == vel["motion"]["lever_arm_m"][0] and 0.8 < f["fix"]["suggested"] < 2.2


def test_no_offset_no_finding(audited):
    report, _, _ = audited("healthy")
    assert not findings(report, "EKF502")
    vel = sensor(report, "gnss_vel")
    lo, hi = vel["motion"]["lever_arm_interval_m"][0]
    assert lo < 0 < hi or abs(vel["motion"]["lever_arm_m"][0]) < 0.2
