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


def _bursty_report(sigma_ratio: float, rejected_only: bool):
    """Audit one synthetic 2-D stream (S under-claimed by ``sigma_ratio``) with four bursts of 55
    samples whose innovations are 20x: rejected, and with ``rejected_only`` False also unfused with
    their test ratios scaled to match. Returns the stream's record and the report."""
    import numpy as np
    from auditor import audit
    from synthetic_streams import synthetic_log, synthetic_stream

    rng = np.random.default_rng(3)
    s = synthetic_stream(rng, 1000, 2, sigma_ratio)
    burst = np.zeros(1000, bool)
    for start in (100, 330, 560, 790):
        burst[start:start + 55] = True
    s.innovation[burst] *= 20.0
    s.rejected[burst] = True
    if not rejected_only:
        s.test_ratio[burst] *= 400.0
        s.fused[burst] = False
    report = audit(synthetic_log([s])).to_dict()
    return report["sensors"][0], report


def test_bursts_that_make_the_windows_overconfident_are_still_glitches():
    # a stream consistent outside four bursts that hold 22 % of its samples: the median NIS (the
    # verdict's effect) is the 0.64 quantile of the clean chi2(2), ~1.5x its median, so the windows
    # read "overconfident"; the excess is the bursts, and inflating R would be the wrong repair
    p, report = _bursty_report(1.05, rejected_only=False)
    assert p["verdict"] == "overconfident" and "glitches" in p["diagnoses"], (p["verdict"], p["diagnoses"])
    g = p["glitches"]
    assert g["bursts"] == 4 and g["samples"] == 220 and g["fused"] == 0
    (f,) = [f for f in report["findings"] if f["code"] == "EKF101"]
    assert f["severity"] == "info" and f["fix"]["param"] is None and "glitch burst" in f["message"]
    assert "EKF2_GPS_P_NOISE" not in {r["param"] for r in report["recommendations"]}


def test_a_stream_overconfident_outside_its_bursts_is_not_glitches():
    # the same bursts on a stream whose S is under-claimed 2x everywhere: overconfidence, not glitches
    p, report = _bursty_report(2.0, rejected_only=True)
    assert p["verdict"] == "overconfident" and "glitches" not in p["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF101"]
    assert f["severity"] == "fail" and f["fix"]["suggested"] is not None
