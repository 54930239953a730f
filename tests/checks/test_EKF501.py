"""EKF501 time-delay: an uncompensated sensor delay, estimated against the IMU-propagated motion."""

from __future__ import annotations

import pytest

from known_faults import sensor


def test_gnss_delay_found_named_and_estimated(audited):
    report, label, log = audited("gnss_delay", delay=0.18)
    vel = sensor(report, "gnss_vel")
    assert "time_delay" in vel["diagnoses"]
    assert "time_delay" in sensor(report, "gnss_pos")["diagnoses"]
    assert abs(vel["motion"]["delay_s"] - 0.18) < 0.025
    lo, hi = vel["motion"]["delay_interval_s"]
    assert lo < 0.18 < hi
    (f,) = [f for f in report["findings"] if f["code"] == "EKF501"]
    assert f["sensor"] == "gnss_vel" and f["fix"]["param"] == "EKF2_GPS_DELAY"
    assert f["fix"]["suggested"] == pytest.approx(f["fix"]["current"] + 1000 * vel["motion"]["delay_s"], abs=0.2)
    assert "time_delay" not in sensor(report, "heading")["diagnoses"]
    assert sensor(report, "baro_hgt")["diagnoses"] == []


@pytest.mark.parametrize("delay,seed", [(0.05, 23), (0.3, 24)])
def test_gnss_delay_accuracy_full_rate(audited, delay, seed):
    report, _, _ = audited("gnss_delay", seed=seed, delay=delay)
    est = sensor(report, "gnss_vel")["motion"]["delay_s"]
    assert abs(est - delay) < 0.025, est


def test_gnss_delay_dataflash(audited):
    # ArduPilot logs no GNSS observation in the EKF messages; the parser rebuilds the NED
    # acceleration from IMU + ATT, an unbiased reference, so the delay lands at full-rate accuracy
    report, _, _ = audited("gnss_delay", fmt="dataflash", seed=23, delay=0.18)
    vel = sensor(report, "gnss_vel")
    assert vel["motion"]["unbiased_reference"] is True
    assert abs(vel["motion"]["delay_s"] - 0.18) < 0.025
    assert "time_delay" in vel["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF501"]
    assert f["fix"]["param"] in ("GPS_DELAY_MS", "GPS1_DELAY_MS")
    assert f["fix"]["suggested"] > f["fix"]["current"]


def test_gnss_delay_at_2hz_is_estimated_with_a_wider_interval(audited):
    report, _, _ = audited("gnss_delay", rate="2hz", delay=0.18)
    m = sensor(report, "gnss_vel").get("motion")
    assert m is not None and m["delay_s"] is not None
    # measured at 2 Hz on 180 s flights (6 seeds x 4 delays): within +-35 ms, rms 19 ms (full rate: +-20 ms)
    assert abs(m["delay_s"] - 0.18) < 0.06


def test_mag_delay_found_named_and_estimated(audited):
    # 150 ms injected with EKF2_MAG_DELAY = 0; measured seed to seed on 90 s flights: sd 28 ms
    report, label, _ = audited("mag_delay", delay=0.15)
    hd = sensor(report, "heading")
    m = hd["motion"]
    assert "time_delay" in hd["diagnoses"]
    assert abs(m["delay_s"] - 0.15) < 0.07
    lo, hi = m["delay_interval_s"]
    assert 0 < lo < 0.15 < hi
    # no configured delay to be too large: only a later compass can be diagnosed, a one-sided test
    assert m["one_sided"] is True and label["filter_assumed"]["mag_delay_s"] == 0.0
    (f,) = [f for f in report["findings"] if f["code"] == "EKF501"]
    assert f["sensor"] == "heading" and f["fix"]["param"] == "EKF2_MAG_DELAY"
    assert f["fix"]["suggested"] == pytest.approx(f["fix"]["current"] + 1000 * m["delay_s"], abs=0.2)
    assert "time_delay" not in sensor(report, "gnss_vel")["diagnoses"]


def test_gnss_delay_test_is_two_sided_with_a_configured_delay(audited):
    report, label, _ = audited("gnss_delay", delay=0.18)
    assert label["filter_assumed"]["gnss_delay_s"] > 0       # EKF2_GPS_DELAY could be too large
    assert sensor(report, "gnss_vel")["motion"]["one_sided"] is False


def test_mag_delay_at_2hz_is_not_estimable(audited):
    report, _, _ = audited("mag_delay", rate="2hz", delay=0.15)
    hd = sensor(report, "heading")
    assert hd["motion"]["estimable"] is False and hd["motion"]["delay_s"] is None
    assert hd["motion"]["reason"].startswith("not estimable at this rate")
    assert "time_delay" not in hd["diagnoses"]
