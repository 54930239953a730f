"""Verdicts on synthetic streams with known statistics (numpy draws with a chosen S scale)."""

import numpy as np
import pytest
from scipy import stats

from auditor import AuditConfig, audit
from parsers.model import FlightLog, InnovationStream, Provenance


def _stream(rng, n, dim, scale, sensor="gnss_pos", instance=0, rate_hz=5.0):
    """Innovations drawn with variance S_true; the logged S is S_true / scale (scale 9: S under-claimed 9x)."""
    t = (np.arange(n) * (1e6 / rate_hz)).astype(np.int64) + 1_000_000
    s_true = rng.uniform(0.2, 2.0, size=(n, dim))
    innov = rng.normal(size=(n, dim)) * np.sqrt(s_true)
    logged_s = s_true / scale
    gate = 5.0
    ratio = innov**2 / (gate**2 * logged_s)
    rejected = ratio.max(axis=1) > 1
    return InnovationStream(
        sensor=sensor, instance=instance, time_us=t, innovation=innov, innovation_variance=logged_s,
        test_ratio=ratio, gate=gate, fused=~rejected, rejected=rejected, axes=tuple("NED"[:dim]), units="m",
        provenance=Provenance("synthetic", ["innovation"]), gate_param="EKF2_GPS_P_GATE",
        noise_param="EKF2_GPS_P_NOISE", delay_param="EKF2_GPS_DELAY")


def _log(streams, in_air=None):
    end = max(int(s.time_us[-1]) for s in streams) + 1_000_000
    return FlightLog(path="synthetic.ulg", format="ulog", autopilot="PX4", firmware="synthetic", vehicle="test",
                     start_us=0, end_us=end, sha256="0" * 64, streams=streams,
                     in_air=in_air if in_air is not None else [(0, end)], in_air_source="test",
                     parameters={"EKF2_GPS_P_NOISE": 0.5, "EKF2_GPS_P_GATE": 5.0}, primary=[(0, 0)])


def _verdict(scale, seed=0, n=2000, dim=2):
    rng = np.random.default_rng(seed)
    report = audit(_log([_stream(rng, n, dim, scale)])).to_dict()
    return report, report["sensors"][0]


def test_consistent_stream_is_consistent():
    report, rec = _verdict(1.0)
    assert rec["verdict"] == "consistent"
    assert rec["nis_mean"] == pytest.approx(2.0, rel=0.1)
    # 2000 samples leave room for five windows of 50: the band is chi2_{.025, .975}(50 k) / 50 for k = 2
    assert rec["window"] == 50
    assert rec["nis_band"] == pytest.approx([stats.chi2.ppf(0.025, 100) / 50, stats.chi2.ppf(0.975, 100) / 50],
                                            abs=5e-5)
    assert report["status"] == "pass" and not [f for f in report["findings"] if f["code"].startswith("EKF")]


def test_s_underclaimed_9x_is_overconfident_with_fix():
    report, rec = _verdict(9.0)
    assert rec["verdict"] == "overconfident"
    assert rec["nis_ratio"] == pytest.approx(9.0, rel=0.1)
    f = [f for f in report["findings"] if f["code"] == "EKF101"][0]
    assert f["severity"] == "fail" and f["sensor"] == "gnss_pos" and f["spans"]
    assert f["fix"]["param"] == "EKF2_GPS_P_NOISE" and f["fix"]["current"] == 0.5
    assert f["fix"]["suggested"] == pytest.approx(1.5, rel=0.1)   # 0.5 * sqrt(9)
    assert report["status"] == "fail"


def test_s_overclaimed_9x_is_underconfident():
    report, rec = _verdict(1 / 9)
    assert rec["verdict"] == "underconfident"
    assert rec["nis_ratio"] == pytest.approx(1 / 9, rel=0.1)
    assert [f for f in report["findings"] if f["code"] == "EKF102"]


def test_healthy_streams_do_not_false_alarm_over_many_seeds():
    # 40 flights x 3 sensors of consistent data: the per-flight false-alarm rate is controlled at 1 %
    alarms = 0
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        streams = [_stream(rng, 1500, 2, 1.0, "gnss_pos"), _stream(rng, 1500, 3, 1.0, "gnss_vel"),
                   _stream(rng, 1500, 1, 1.0, "baro_hgt")]
        report = audit(_log(streams)).to_dict()
        alarms += any(s["verdict"] != "consistent" for s in report["sensors"])
    assert alarms <= 2


def test_window_adapts_to_low_rate_logging():
    rng = np.random.default_rng(3)
    report = audit(_log([_stream(rng, 120, 2, 1.0, rate_hz=2.0)])).to_dict()
    rec = report["sensors"][0]
    assert rec["window"] == 24 and rec["windows"] == 5          # 120 samples -> 5 windows of 24
    assert rec["nis_band"][0] == pytest.approx(stats.chi2.ppf(0.025, 48) / 24, abs=1e-4)  # band for N=24, k=2
    assert any(f["code"] == "LOG004" for f in report["findings"])


def test_few_samples_and_ground_time_are_not_evaluated():
    rng = np.random.default_rng(4)
    short = _stream(rng, 12, 1, 1.0, "baro_hgt")
    report = audit(_log([short])).to_dict()
    assert report["sensors"][0]["verdict"] == "not_evaluated"
    assert "only 12 in-air samples" in report["sensors"][0]["reason"]
    ground = audit(_log([_stream(rng, 500, 1, 9.0, "baro_hgt")], in_air=[])).to_dict()
    assert ground["sensors"][0]["verdict"] == "not_evaluated"
    assert "never left the ground" in ground["sensors"][0]["reason"]
    assert any(f["code"] == "LOG001" for f in ground["findings"])
    assert audit(_log([_stream(rng, 500, 1, 9.0, "baro_hgt")], in_air=[]),
                 AuditConfig(include_ground=True)).to_dict()["sensors"][0]["verdict"] == "overconfident"


def test_ground_samples_are_excluded_from_the_statistics():
    rng = np.random.default_rng(5)
    s = _stream(rng, 1000, 1, 1.0, "baro_hgt")
    s.innovation[:500] *= 10  # ground transient: huge innovations before take-off
    takeoff = int(s.time_us[500])
    report = audit(_log([s], in_air=[(takeoff, int(s.time_us[-1]))])).to_dict()
    assert report["sensors"][0]["samples"] == 500 and report["sensors"][0]["verdict"] == "consistent"


def test_test_ratio_mismatch_names_the_implied_gate():
    rng = np.random.default_rng(6)
    s = _stream(rng, 800, 2, 1.0)
    s.test_ratio = s.innovation**2 / (3.0**2 * s.innovation_variance)  # firmware used gate 3, parameter says 5
    report = audit(_log([s])).to_dict()
    f = [f for f in report["findings"] if f["code"] == "EKF103"]
    assert f and f[0]["fix"]["suggested"] == pytest.approx(3.0, rel=0.01)


def test_report_is_plain_json():
    import json

    from auditor.report import to_json
    report, _ = _verdict(9.0)
    assert json.loads(to_json(report))["sensors"][0]["verdict"] == "overconfident"


def test_one_recommendation_per_parameter_takes_the_cautious_value():
    rng = np.random.default_rng(9)
    pos = _stream(rng, 1500, 2, 9.0, "gnss_pos")            # S 9x too small -> noise x3
    hgt = _stream(rng, 1500, 1, 4.0, "gnss_hgt")            # S 4x too small -> noise x2, same parameter
    report = audit(_log([pos, hgt])).to_dict()
    fixes = sorted(f["fix"]["suggested"] for f in report["findings"] if f["code"] == "EKF101")
    assert len(fixes) == 2 and fixes[0] == pytest.approx(1.0, rel=0.1) and fixes[1] == pytest.approx(1.5, rel=0.1)
    (rec,) = [r for r in report["recommendations"] if r["param"] == "EKF2_GPS_P_NOISE"]
    assert rec["suggested"] == pytest.approx(fixes[1]) and rec["current"] == 0.5
    assert {x["sensor"] for x in rec["from"]} == {"gnss_pos", "gnss_hgt"}
