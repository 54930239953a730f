"""Heading error, height-source drift and root cause on simulated flights with known faults.

Expected values come from the injected faults (the simulator's knobs): a compass reading
``bias_deg`` high, a barometer drifting ``drift`` m/s. Flights are short (60-90 s) and the seeds are
consecutive, not chosen.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

sim = pytest.importorskip("auditor.sim")

SEEDS = (0, 1, 2)
_CACHE: dict = {}


def _audit(tmp_path_factory, scenario, fmt, rate, seed, duration=90.0, **knobs):
    key = (scenario, fmt, rate, seed, duration, tuple(sorted(knobs.items())))
    if key not in _CACHE:
        from auditor import audit
        from parsers import open_log
        d = tmp_path_factory.mktemp("hh")
        path = d / f"{scenario}_{seed}.{'ulg' if fmt == 'ulog' else 'bin'}"
        sim.simulate(scenario, str(path), fmt=fmt, rate=rate, duration=duration, seed=seed, truth_json=False, **knobs)
        _CACHE[key] = audit(open_log(path)).to_dict()
    return _CACHE[key]


def _rec(report, sensor, instance=0):
    return next(s for s in report["sensors"] if s["sensor"] == sensor and s["instance"] == instance)


@pytest.mark.parametrize("fmt,rate", [("ulog", "full"), ("dataflash", "10hz")])
@pytest.mark.parametrize("seed", SEEDS)
def test_compass_error_estimated_within_2_deg(tmp_path_factory, fmt, rate, seed):
    report = _audit(tmp_path_factory, "heading_bias", fmt, rate, seed, bias_deg=5.0)
    he = _rec(report, "heading")["heading_error"]
    assert abs(he["compass_error_deg"] - 5.0) <= 2.0, he
    lo, hi = he["interval_deg"]
    assert lo <= 5.0 <= hi and lo > 0                     # the interval holds the truth and excludes 0
    # the filter absorbed most of it: its yaw error is most of the compass error, the innovation the rest
    assert he["filter_yaw_error_deg"] > 2.0 and abs(he["innovation_mean_deg"]) < 2.0


@pytest.mark.parametrize("seed", SEEDS)
def test_compass_error_is_a_biased_heading_with_the_declination_fix(tmp_path_factory, seed):
    report = _audit(tmp_path_factory, "heading_bias", "ulog", "full", seed, bias_deg=5.0)
    assert "biased" in _rec(report, "heading")["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF303"]
    assert f["sensor"] == "heading" and f["fix"]["param"] == "EKF2_MAG_DECL"
    # the compass reads 5 deg high: the declination must come down by about 5 deg (from 0)
    assert abs(f["fix"]["suggested"] - (-5.0)) <= 2.0
    df = _audit(tmp_path_factory, "heading_bias", "dataflash", "10hz", seed, bias_deg=5.0)
    (g,) = [f for f in df["findings"] if f["code"] == "EKF303"]
    assert g["fix"]["param"] == "COMPASS_DEC" and abs(g["fix"]["suggested"] - math.radians(-5.0)) <= math.radians(2.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_gnss_symptoms_of_a_compass_error_are_its_consequences(tmp_path_factory, seed):
    report = _audit(tmp_path_factory, "heading_bias", "ulog", "full", seed, bias_deg=5.0)
    for name in ("gnss_vel", "gnss_pos"):
        r = _rec(report, name)
        assert not set(r["diagnoses"]) & {"non_white", "overconfident"}, (name, r["diagnoses"])
        if r.get("consequences"):
            assert r["consequence_of"]["sensor"] == "heading"
    marked = [_rec(report, n) for n in ("gnss_vel", "gnss_pos") if _rec(report, n).get("consequence_of")]
    if marked:
        (root,) = [f for f in report["findings"] if f["code"] == "EKF901"]
        assert root["sensor"] == "heading"


@pytest.mark.parametrize("fmt,rate", [("ulog", "full"), ("ulog", "2hz"), ("dataflash", "10hz")])
@pytest.mark.parametrize("seed", SEEDS)
def test_baro_drift_rate_within_30_percent(tmp_path_factory, fmt, rate, seed):
    report = _audit(tmp_path_factory, "baro_drift", fmt, rate, seed, drift=0.05)
    baro = _rec(report, "baro_hgt")
    assert "drifting" in baro["diagnoses"]
    d = {x["against"]: x for x in baro["height_sources"]["drift"]}
    assert abs(d["gnss_hgt"]["rate_m_s"] - 0.05) <= 0.3 * 0.05, d
    lo, hi = d["gnss_hgt"]["interval_m_s"]
    assert lo <= 0.05 <= hi
    # baro is the only fused height source: the filter follows it, so against the filter it hardly drifts
    assert abs(d["ekf"]["rate_m_s"]) < 0.3 * 0.05
    (f,) = [f for f in report["findings"] if f["code"] == "EKF304"]
    assert f["sensor"] == "baro_hgt"
    if fmt == "ulog":
        assert f["fix"]["param"] == "EKF2_GPS_CTRL" and int(f["fix"]["suggested"]) & 2


@pytest.mark.parametrize("fmt,rate", [("ulog", "full"), ("ulog", "2hz"), ("dataflash", "10hz")])
@pytest.mark.parametrize("seed", SEEDS)
def test_healthy_flight_has_no_heading_error_height_drift_or_root(tmp_path_factory, fmt, rate, seed):
    report = _audit(tmp_path_factory, "healthy", fmt, rate, seed)
    assert not [f for f in report["findings"] if f["code"] in ("EKF303", "EKF304", "EKF901")]
    he = _rec(report, "heading").get("heading_error")
    assert he is not None and not he["biased"] and abs(he["compass_error_deg"]) < 2.5
    drift = {x["against"]: x for x in _rec(report, "baro_hgt")["height_sources"]["drift"]}
    lo, hi = drift["gnss_hgt"]["interval_m_s"]
    assert lo <= 0.0 <= hi                                  # the true drift is 0


def test_raw_heights_are_read_from_both_formats(tmp_path):
    from parsers import open_log
    for fmt, rate in (("ulog", "2hz"), ("dataflash", "10hz")):
        path = tmp_path / f"h.{'ulg' if fmt == 'ulog' else 'bin'}"
        sim.simulate("healthy", str(path), fmt=fmt, rate=rate, duration=60.0, seed=3, truth_json=False)
        log = open_log(path)
        h = {x.sensor: x for x in log.heights}
        assert set(h) == {"gnss_hgt", "baro_hgt"}
        # both follow the same climb: about 12 m (the 60 s flight's cruise altitude) from ground to top
        for x in h.values():
            assert 9.0 < np.ptp(x.height_m) < 18.0
        assert np.nanmedian(np.sqrt(h["gnss_hgt"].variance)) == pytest.approx(0.75, abs=1e-3)   # vAcc = 1.5 x hAcc


@pytest.mark.parametrize("fmt,rate", [("ulog", "full"), ("dataflash", "25hz")])
@pytest.mark.parametrize("seed", SEEDS)
def test_baro_slow_error_of_an_overconfident_gnss_is_its_consequence(tmp_path_factory, fmt, rate, seed):
    # GNSS noise 3x what the filter is told (injected): the filter follows the GNSS velocity noise, which
    # integrates into a slowly wandering height the barometer sees (EKF201 by the variance ratio); the
    # barometer itself is honest, so it must not keep a diagnosis of its own
    report = _audit(tmp_path_factory, "overconfident", fmt, rate, seed, sensor="gnss", factor=3.0)
    assert _rec(report, "gnss_vel")["verdict"] == "overconfident"
    baro = _rec(report, "baro_hgt")
    assert "non_white" not in baro["diagnoses"], baro["whiteness"]
    if baro.get("consequence_of"):
        assert baro["consequence_of"]["sensor"] == "gnss_vel" and baro["consequences"] == ["non_white"]
