"""Streams from test ratios alone: PX4 ``estimator_status`` (the maximum over axes compared with the
distribution of a maximum; the low-pass filtered firmware), ArduPilot XKF4 without XKF3; the
LOG005 / EKF403 findings; real logs reduced to their ratios agree with their innovation audits."""

from __future__ import annotations

import numpy as np
import pytest

from auditor import audit
from parsers import open_log

from conftest import real_log_path

from ratio_logs import AIR, RATE_HZ, REJECT_AT, T0, ratio_log, write_ratio_only_ulog  # noqa: F401

def test_ratio_streams_use_the_distribution_of_the_maximum(ratio_log):
    log = open_log(ratio_log)
    vel0 = log.stream("gnss_vel", 0)
    assert vel0.nis_kind == "worst_axis" and vel0.dim == 3 and vel0.gate == 5.0
    assert log.stream("gnss_pos", 0).dim == 2 and log.stream("baro_hgt", 0).nis_kind == "exact"
    assert log.stream("mag", 0).dim == 3          # control_mode_flags bit 5: 3-axis fusion
    assert not np.isfinite(vel0.innovation).any()
    r = audit(log)
    s = {(x.instance, x.sensor): x for x in r.sensors}
    # a consistent instance is consistent only if the max-of-3 reference is used: against chi2(1)
    # the max of 3 chi2(1) values has median 1.597 / 0.455 = 3.5 x that of chi2(1) (scipy)
    assert s[(0, "gnss_vel")].verdict == "consistent" and 0.8 < s[(0, "gnss_vel")].effect < 1.25
    naive = np.median(vel0.test_ratio[:, 0] * vel0.gate**2) / 0.4549    # as if it were one chi2(1) value
    assert naive == pytest.approx(3.51, rel=0.15)                       # what that mistake would report
    assert s[(0, "gnss_pos")].verdict == "consistent" and s[(0, "mag")].verdict == "consistent"
    assert s[(0, "baro_hgt")].verdict == "consistent"
    assert s[(1, "gnss_vel")].verdict == "overconfident"
    assert s[(1, "baro_hgt")].verdict == "underconfident"
    # 1-dof height: effect = median(NIS) / median(chi2(1)) = scale^2 = 1/9 for instance 1
    assert s[(1, "baro_hgt")].effect == pytest.approx(1 / 9, rel=0.25)
    # the injected 8-sigma velocity samples are exactly the rejections (chance of a 5-sigma max of
    # three N(0,1) in 2000 samples: 0.003)
    rej = s[(0, "gnss_vel")].rejected
    assert rej["count"] == int(round((REJECT_AT[1] - REJECT_AT[0]) * RATE_HZ))
    assert rej["intervals"][0]["t_start"] == pytest.approx(T0 * 1e-6 + REJECT_AT[0], abs=0.01)
    assert rej["intervals"][0]["t_end"] == pytest.approx(T0 * 1e-6 + REJECT_AT[1] - 1 / RATE_HZ, abs=0.01)
    log005 = [f for f in r.findings if f.code == "LOG005"]
    assert len(log005) == 1 and "no whiteness, bias, delay" in log005[0].message
    assert not any(f.code in ("EKF201", "EKF301", "EKF501") for f in r.findings)


def test_filtered_ratios_give_no_verdict_but_exceedances(tmp_path, monkeypatch):
    path = tmp_path / "filtered.ulg"
    write_ratio_only_ulog(path, filtered=True, monkeypatch=monkeypatch)
    r = audit(open_log(path))
    vel = r.sensor("gnss_vel", 0)
    assert vel.nis_kind == "filtered" and vel.verdict == "not_evaluated" and "low-pass filtered" in vel.reason
    assert vel.rejected["count"] == 0        # a filtered ratio over 1 is no rejected fix
    n_exceed = int((REJECT_AT[1] - REJECT_AT[0]) * RATE_HZ)
    assert vel.evidence["exceedances"]["count"] == n_exceed
    f403 = [f for f in r.findings if f.code == "EKF403" and f.sensor == "gnss_vel" and f.instance == 0]
    assert len(f403) == 1 and f403[0].spans[0][0] == pytest.approx(T0 * 1e-6 + REJECT_AT[0], abs=0.01)
    # the lane-switch family runs whatever the streams are
    assert r.selection["switch_count"] == 5 and any(f.code == "EKF702" for f in r.findings)


def _strip_to_status(src, dst):
    """A real ULog reduced to estimator_status, the selector and the landed state (pyulog read + write)."""
    import contextlib
    import io

    from pyulog import ULog
    with contextlib.redirect_stdout(io.StringIO()):
        u = ULog(str(src), ["estimator_status", "estimator_selector_status", "vehicle_land_detected",
                            "estimator_status_flags"])
    u.write_ulog(str(dst))


@pytest.mark.parametrize("name", ["flight-review-rs__battery_brownout.ulg", "px4ulogtests__14_19_29.ulg"])
def test_real_log_reduced_to_test_ratios_agrees_with_its_innovations(name, tmp_path):
    """The same real flight, audited from its innovation topics and from estimator_status alone
    (instantaneous-ratio firmware: v1.15.1, v1.7.3): every sensor both audits evaluate gets the
    same verdict."""
    src = real_log_path(name)
    reduced = tmp_path / "reduced.ulg"
    _strip_to_status(src, reduced)
    full, ratios = audit(open_log(src)), audit(open_log(reduced))
    assert all(s.source == "estimator_status" for s in ratios.sensors)
    both = [(s, full.sensor(s.sensor, s.instance)) for s in ratios.sensors]
    both = [(a, b) for a, b in both if b is not None and a.evaluated and b.evaluated]
    assert len(both) >= 3
    for a, b in both:
        assert a.verdict == b.verdict, (a.sensor, a.instance, a.verdict, b.verdict)


def test_real_v1_15_beta_filtered_ratios_exceed_where_the_innovations_were_rejected(tmp_path):
    """flight-review-rs's "EKF failure" flight (hdg_test_ratio firmware): from estimator_status
    alone no verdict is made, and every filtered-ratio exceedance overlaps an interval where the
    full log's aid-source topics (logged at 2 Hz) show rejected GNSS fixes, widened by 1 s for the
    filter's 0.5 s time constant and the 0.5 s logging interval."""
    src = real_log_path("flight-review-rs__ekf_failure.ulg")
    reduced = tmp_path / "reduced.ulg"
    _strip_to_status(src, reduced)
    full, ratios = audit(open_log(src)), audit(open_log(reduced))
    assert all(s.verdict == "not_evaluated" for s in ratios.sensors)
    for sensor in ("gnss_pos", "gnss_vel"):
        ex = ratios.sensor(sensor, 0).evidence["exceedances"]
        assert ex["count"] > 0
        rejected = full.sensor(sensor, 0).rejected["intervals"]
        assert rejected
        for a, b in ex["intervals"]:
            assert any(a <= iv["t_end"] + 1.0 and b >= iv["t_start"] - 1.0 for iv in rejected), (sensor, a, b)


def test_real_dataflash_without_xkf3_audits_the_xkf4_ratios(tmp_path):
    """The shared ArduCopter SITL log with every XKF3 record cut out (what EK3_LOG_LEVEL = 1 logs):
    the XKF4 ratios alone give the GNSS streams the same fusions (changed rows plus the GPS fixes
    credited back), the same verdicts and NIS as the full log (the velocity NIS up to its unknown
    covariance share, see ``velocity_fusion_scale``), and the compass the same verdict."""
    from parsers.dataflash.records import DataFlash

    src = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    df = DataFlash(str(src))
    offsets, length = np.asarray(df.offsets("XKF3")), df.decode("XKF3").fmt.length
    df.close()
    data = np.frombuffer(src.read_bytes(), np.uint8)
    keep = np.ones(len(data), bool)
    for o in offsets:
        keep[o:o + length] = False
    cut = tmp_path / "no_xkf3.bin"
    cut.write_bytes(data[keep].tobytes())
    full, ratios = audit(open_log(src)), audit(open_log(cut))
    assert any("XKF4 test ratios alone" in w for w in ratios.warnings)
    for inst in (0, 1):
        for sensor in ("gnss_vel", "gnss_pos"):
            a, b = ratios.sensor(sensor, inst), full.sensor(sensor, inst)
            assert (a.samples, a.verdict) == (b.samples, b.verdict)
            if sensor == "gnss_pos":
                assert a.nis_mean == pytest.approx(b.nis_mean, rel=1e-6)
            else:
                # moved to the fused variance with sum P unknown (taken as 0, the largest move)
                # instead of sum P rebuilt from the innovations: lower, within P's share of S
                assert 0.85 * b.nis_mean <= a.nis_mean <= b.nis_mean
        assert ratios.sensor("mag", inst).verdict == full.sensor("mag", inst).verdict
    assert not any(f.code in ("EKF201", "EKF301", "EKF501") for f in ratios.findings)
