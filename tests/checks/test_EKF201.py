"""EKF201 innovations-not-white: correlated normalised innovations (process noise too small)."""

from __future__ import annotations

from known_faults import sensor


def test_q_too_small_is_non_white(audited):
    # process noise (accel, gyro) 10x too small: the filter lags the motion, its innovations correlate
    report, _, _ = audited("q_too_small")
    assert "non_white" in sensor(report, "gnss_pos")["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF201" and f["sensor"] == "gnss_pos"]
    assert not sensor(report, "gnss_pos")["whiteness"]["white"]


def test_q_too_small_baro_lag_seen_by_the_variance_ratio(audited):
    # the accelerometer process noise (10x too small, injected) drives the vertical channel the
    # baro observes: its innovations carry rho_k ~ 0.1 at every lag, which Ljung-Box spreads over its
    # lags and misses on the ArduPilot log, while the variance ratio of 5 s sums adds them up
    report, label, _ = audited("q_too_small", fmt="dataflash", rate="10hz")
    assert "baro_hgt" in label["faulty_sensors"]
    baro = sensor(report, "baro_hgt")
    assert "non_white" in baro["diagnoses"]
    (axis,) = baro["whiteness"]["per_axis"]
    assert axis["by"] == "variance_ratio"
    assert axis["variance_ratio"] >= 1.5 and axis["variance_ratio_p"] < baro["whiteness"]["variance_ratio_alpha"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF201" and f["sensor"] == "baro_hgt"]
    assert f["fix"]["param"] == "EK3_ACC_P_NSE" and f["fix"]["suggested"] > f["fix"]["current"]


def test_healthy_baro_and_gnss_white_by_the_variance_ratio(audited):
    # the same flight without the fault: the filter's Q covers the IMU noise, 5 s sums vary as S says
    report, _, _ = audited("healthy", fmt="dataflash", rate="10hz")
    for name in ("baro_hgt", "gnss_vel", "gnss_pos"):
        rec = sensor(report, name)
        assert rec["whiteness"]["white"] and "non_white" not in rec["diagnoses"]
        assert all(e["variance_ratio"] < 1.5 for e in rec["whiteness"]["per_axis"])


def test_q_too_small_at_2hz_says_what_the_rate_hides(audited):
    # the same injected lag, logged at 2 Hz: a 5 s sum holds 10 baro samples instead of 100, so the
    # slow error's excess variance ratio shrinks with them, and the record says so
    full, _, _ = audited("q_too_small")
    slow, _, _ = audited("q_too_small", rate="2hz")
    vr_full = sensor(full, "baro_hgt")["whiteness"]["per_axis"][0]["variance_ratio"]
    rec = sensor(slow, "baro_hgt")["whiteness"]
    assert rec["per_axis"][0]["variance_ratio"] - 1 < 0.5 * (vr_full - 1)
    assert any("variance ratio" in n and "5 s sum" in n for n in rec["notes"])
