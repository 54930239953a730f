"""Stream evaluation on synthetic streams with known statistics (numpy draws with a chosen S scale)."""

from __future__ import annotations

from scipy import stats
import numpy as np
import pytest

from auditor import audit

from synthetic_streams import synthetic_log as _log
from synthetic_streams import synthetic_stream as _stream
from synthetic_streams import verdict_of as _verdict


def test_consistent_stream_is_consistent():
    report, rec = _verdict(1.0)
    assert rec["verdict"] == "consistent"
    assert rec["nis_mean"] == pytest.approx(2.0, rel=0.1)
    # 2000 samples leave room for five windows of 50: the band is chi2_{.025, .975}(50 k) / 50 for k = 2
    assert rec["window"] == 50
    assert rec["nis_band"] == pytest.approx([stats.chi2.ppf(0.025, 100) / 50, stats.chi2.ppf(0.975, 100) / 50],
                                            abs=5e-5)
    assert report["status"] == "pass" and not [f for f in report["findings"] if f["code"].startswith("EKF")]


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


def test_ground_samples_are_excluded_from_the_statistics():
    rng = np.random.default_rng(5)
    s = _stream(rng, 1000, 1, 1.0, "baro_hgt")
    s.innovation[:500] *= 10  # ground transient: huge innovations before take-off
    takeoff = int(s.time_us[500])
    report = audit(_log([s], in_air=[(takeoff, int(s.time_us[-1]))])).to_dict()
    assert report["sensors"][0]["samples"] == 500 and report["sensors"][0]["verdict"] == "consistent"


def test_audit_path_turns_an_audit_bug_into_one_error_line(monkeypatch):
    """An exception inside the audit of one log is that log's error result, never a raise."""
    import auditor
    from conftest import REPO

    def broken(log, config=None):
        raise ValueError("bad\x00value")

    monkeypatch.setattr(auditor, "audit", broken)
    path = REPO / "sample_logs" / "sim_healthy.ulg"
    result = auditor.audit_path(path)
    assert result.status == "error"
    assert result.error.startswith(f"{path}: internal error in the audit (ValueError: bad")
    assert "\x00" not in result.error and "\n" not in result.error
