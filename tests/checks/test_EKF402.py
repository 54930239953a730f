"""EKF402 glitches: bursts of outliers on an otherwise consistent stream."""

from __future__ import annotations

from known_faults import sensor


def test_glitches_are_glitches_not_overconfidence(audited):
    report, label, _ = audited("glitches", glitch_rate=3.0)
    p = sensor(report, "gnss_pos")
    assert "glitches" in p["diagnoses"], (p["diagnoses"], p.get("rejected"))
    assert p["verdict"] == "consistent"
    assert "overconfident" not in p["diagnoses"] and "biased" not in p["diagnoses"]
    assert "non_white" not in p["diagnoses"]
    assert p["rejected"]["count"] > 0 and p["rejected"]["intervals"]
    iv = p["rejected"]["intervals"][0]
    assert {"t_start", "t_end", "count", "max_test_ratio", "would_pass", "phase"} <= set(iv)
    assert sensor(report, "gnss_vel")["diagnoses"] == []
