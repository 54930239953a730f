"""EKF302 innovation-drift: a drifting sensor (barometer), reported on the barometer."""

from __future__ import annotations

from known_faults import sensor


def test_baro_drift_is_reported_on_the_barometer(audited):
    # the barometer is the only height sensor: the filter follows it, so the drift shows in the
    # GNSS vertical-velocity innovation and is attributed to the barometer (0.2 m/s; the default
    # 0.05 m/s is below what a 150 s flight resolves)
    report, _, _ = audited("baro_drift", drift=0.2)
    baro = sensor(report, "baro_hgt")
    assert "drifting" in baro["diagnoses"]
    assert baro["drift"]["via_gnss_vel_d"]["mean_m_s"] < 0          # height drifting up: nu_vD < 0
    vel = sensor(report, "gnss_vel")
    assert "biased" not in vel["diagnoses"] and vel["bias"].get("attributed_to") == "baro_hgt"
