"""PX4 logs with test ratios but no innovation topic, and EKF instance selection (lane switches).

The test logs are written with the project's own ULog writer (pyulog's writer underneath) and hold
only ``estimator_status`` per instance, ``estimator_selector_status`` and ``vehicle_land_detected``.
Every expected value comes from what was injected: the ratio distributions (a consistent instance,
an overconfident and an underconfident one), the rejected samples, the switch times.
"""

from __future__ import annotations

import numpy as np
import pytest

from auditor import audit
from auditor.sim import px4_formats
from auditor.sim.ulog_writer import _SimULog
from parsers import open_log

from conftest import real_log_path

T0 = 1_000_000            # log start (us)
RATE_HZ = 5               # estimator_status rate
DURATION_S = 400.0
AIR = (20.0, 380.0)        # in air
GATES = {"EKF2_GPS_V_GATE": 5.0, "EKF2_GPS_P_GATE": 5.0, "EKF2_BARO_GATE": 5.0, "EKF2_MAG_GATE": 3.0,
         "EKF2_HDG_GATE": 2.6}
SWITCHES = [(150.0, 0, 1), (160.0, 1, 0), (170.0, 0, 1), (175.0, 1, 0), (300.0, 0, 1)]
REJECT_AT = (100.0, 104.0)   # instance 0 velocity: 8-sigma innovations on one axis (ratio 1.6^2)
HGT_EVIDENCE = (296.0, 300.0)  # instance 0 height: 7-sigma before the 300 s switch


def _status(rng, t_s, vel_scale, hgt_scale, inject=True):
    """estimator_status columns: sqrt(max_i z_i^2) / gate with z ~ N(0, scale^2) per axis."""
    n = len(t_s)
    vel = np.max(np.abs(rng.normal(0, vel_scale, (n, 3))), axis=1)
    pos = np.max(np.abs(rng.normal(0, 1.0, (n, 2))), axis=1)
    hgt = np.abs(rng.normal(0, hgt_scale, n))
    mag = np.max(np.abs(rng.normal(0, 1.0, (n, 3))), axis=1)
    if inject:   # distinct values: a repeated value is a held snapshot, not a new fusion
        m = (t_s >= REJECT_AT[0]) & (t_s < REJECT_AT[1])
        vel[m] = 8.0 + 0.01 * np.arange(m.sum())
        m = (t_s >= HGT_EVIDENCE[0]) & (t_s < HGT_EVIDENCE[1])
        hgt[m] = 7.0 + 0.001 * np.arange(m.sum())
    in_air = (t_s >= AIR[0]) & (t_s <= AIR[1])
    flags = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 5) | (1 << 9)
    return {"timestamp": T0 + np.round(t_s * 1e6).astype(np.int64),
            "timestamp_sample": T0 + np.round(t_s * 1e6).astype(np.int64),
            "control_mode_flags": flags | (in_air.astype(np.int64) << 7),
            "vel_test_ratio": vel / GATES["EKF2_GPS_V_GATE"], "pos_test_ratio": pos / GATES["EKF2_GPS_P_GATE"],
            "hgt_test_ratio": hgt / GATES["EKF2_BARO_GATE"], "hdg_test_ratio": mag / GATES["EKF2_MAG_GATE"],
            "tas_test_ratio": np.full(n, np.nan), "hagl_test_ratio": np.full(n, np.nan),
            "beta_test_ratio": np.full(n, np.nan)}


def write_ratio_only_ulog(path, *, filtered=False, seed=0, monkeypatch=None):
    """Two EKF instances, estimator_status only: instance 0 consistent, instance 1 velocity 3x
    overconfident and height 1/3 underconfident; the selector switches at SWITCHES."""
    rng = np.random.default_rng(seed)
    if not filtered:
        # PX4 <= v1.15 names the heading ratio mag_test_ratio (instantaneous ratios)
        fmt = [(t, n, "mag_test_ratio" if f == "hdg_test_ratio" else f)
               for t, n, f in px4_formats.FORMATS["estimator_status"]]
        monkeypatch.setitem(px4_formats.FORMATS, "estimator_status", fmt)
    log = _SimULog(T0)
    log.add_info("sys_name", "PX4")
    log.add_info("ver_hw", "TEST_BOARD")
    log.add_info("ver_sw_release", 0x010F01FF if not filtered else 0x011100FF, "uint32_t")
    log._initial_parameters = {**GATES, "MAV_TYPE": 1, "EKF2_MULTI_IMU": 2}
    t_s = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    for inst, (vs, hs) in enumerate([(1.0, 1.0), (3.0, 1.0 / 3.0)]):
        d = _status(rng, t_s, vs, hs, inject=inst == 0)
        if not filtered:
            d["mag_test_ratio"] = d.pop("hdg_test_ratio")
        log.add_topic("estimator_status", d, multi_id=inst)
    ts = np.arange(0.0, DURATION_S, 0.1)
    primary = np.zeros(len(ts), int)
    count = np.ones(len(ts), int)
    for k, (t, _, to) in enumerate(SWITCHES):
        primary[ts >= t] = to
        count[ts >= t] = k + 2
    sel = {"timestamp": T0 + np.round(ts * 1e6).astype(np.int64), "primary_instance": primary,
           "instances_available": np.full(len(ts), 2), "instance_changed_count": count}
    before = (ts >= 295.0) & (ts < 300.0)
    sel["combined_test_ratio[0]"] = np.where(before, 1.5, 0.2)
    sel["combined_test_ratio[1]"] = np.full(len(ts), 0.3)
    sel["relative_test_ratio[0]"] = np.zeros(len(ts))
    sel["relative_test_ratio[1]"] = np.where(before, -1.2, 0.1)
    sel["healthy[0]"] = ~before
    sel["healthy[1]"] = np.ones(len(ts), bool)
    log.add_topic("estimator_selector_status", sel)
    tl = np.array([0.0, AIR[0], AIR[1]])
    landed = np.array([True, False, True])
    log.add_topic("vehicle_land_detected", {"timestamp": T0 + np.round(tl * 1e6).astype(np.int64), "landed": landed})
    log.write_ulog(str(path))


@pytest.fixture
def ratio_log(tmp_path, monkeypatch):
    path = tmp_path / "ratios_only.ulg"
    write_ratio_only_ulog(path, monkeypatch=monkeypatch)
    return path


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
    # the max of 3 chi2(1) values has median 1.98 / 0.455 = 4.4 x that of chi2(1)
    assert s[(0, "gnss_vel")].verdict == "consistent" and 0.8 < s[(0, "gnss_vel")].effect < 1.25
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


def test_lane_switches_times_evidence_and_whipsaw(ratio_log):
    r = audit(open_log(ratio_log))
    sel = r.selection
    assert sel["source"] == "estimator_selector_status" and sel["initial_primary"] == 0
    got = [(sw["t_s"], sw["from"], sw["to"]) for sw in sel["switches"]]
    assert got == [(pytest.approx(T0 * 1e-6 + t, abs=1e-3), a, b) for t, a, b in SWITCHES]
    assert sel["switch_count"] == 5 and sel["counter_switches"] == 5
    last = sel["switches"][-1]
    assert last["in_air"] is True
    # evidence: the injected 7-sigma height on the outgoing instance 0, ratio (7/5)^2
    top = last["evidence"][0]
    assert top["sensor"] == "baro_hgt" and top["max_test_ratio"] == pytest.approx((7.019 / 5) ** 2, rel=1e-3)
    assert top["over_gate"] == int((HGT_EVIDENCE[1] - HGT_EVIDENCE[0]) * RATE_HZ)
    assert last["selector"] == {"from_combined_test_ratio": 1.5, "to_combined_test_ratio": pytest.approx(0.3),
                                "from_relative_test_ratio": 0.0, "to_relative_test_ratio": pytest.approx(-1.2),
                                "from_healthy": False, "to_healthy": True}
    assert "baro_hgt" in last["why"] and "unhealthy" in last["why"]
    f701 = [f for f in r.findings if f.code == "EKF701"]
    assert len(f701) == 5 and all(f.severity == "warn" for f in f701)   # all in the air
    # whipsaw: the four switches 150-175 s (each < 30 s apart), not the lone one at 300 s
    assert sel["whipsaw"] == [{"t_start": pytest.approx(T0 * 1e-6 + 150.0, abs=1e-3),
                               "t_end": pytest.approx(T0 * 1e-6 + 175.0, abs=1e-3), "count": 4, "instances": [0, 1]}]
    f702 = [f for f in r.findings if f.code == "EKF702"]
    assert len(f702) == 1 and f702[0].severity == "warn" and f702[0].message.startswith("4 primary-instance")
    # the JSON round trip keeps the block
    from auditor.report.result import AuditResult
    assert AuditResult.from_dict(r.to_dict()).selection == r.to_dict()["selection"]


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


def test_ardupilot_lane_switch_from_pi_with_error_score_and_message(tmp_path):
    """A two-core EKF3 DataFlash log (the project's DataFlash writer): XKF4.PI switches 0 -> 1 at
    100 s after core 0's height ratio went over the gate (sqrt ratio 1.5 .. 1.89 over 96-100 s),
    back to 0 at 200 s; the firmware's "EKF primary changed:1" message is attached."""
    from auditor.sim.dataflash_writer import _Writer

    w = _Writer()
    w.header()
    for name, val in {"EK3_VEL_I_GATE": 500.0, "EK3_POS_I_GATE": 500.0, "EK3_HGT_I_GATE": 500.0,
                      "EK3_MAG_I_GATE": 300.0, "EK3_SRC1_VELZ": 3.0, "EK3_SRC1_POSZ": 1.0, "AHRS_EKF_TYPE": 3.0}.items():
        w.head.append(w.record("PARM", T0, name, val, val))
    t = np.arange(0, 300, 0.1)
    tu = T0 + np.round(t * 1e6).astype(np.int64)
    n = len(t)
    rng = np.random.default_rng(0)
    pi = np.where((t >= 100) & (t < 200), 1, 0)
    bad = (t >= 96) & (t < 100)
    for c in (0, 1):
        sv = np.sqrt(rng.chisquare(3, n) / 3 / 25)
        sp = np.sqrt(rng.chisquare(2, n) / 2 / 25)
        sh = np.sqrt(rng.chisquare(1, n) / 25)
        if c == 0:
            sh[bad] = 1.5 + 0.01 * np.arange(bad.sum())
        w.table("XKF3", tu, C=np.full(n, c), IVN=rng.normal(0, 0.3, n), IVE=rng.normal(0, 0.3, n),
                IVD=rng.normal(0, 0.3, n), IPN=rng.normal(0, 0.5, n), IPE=rng.normal(0, 0.5, n),
                IPD=rng.normal(0, 1, n), ErSc=np.maximum(0.5 * (sv**2 + sp**2), sh**2))
        w.table("XKF4", tu, C=np.full(n, c), SV=sv, SP=sp, SH=sh, SM=np.full(n, 0.1), TS=np.zeros(n),
                SS=np.full(n, 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 8192), PI=pi)
    w.event("MSG", T0 + 100_050_000, "EKF primary changed:1")
    w.event("EV", T0 + 10_000_000, 28)                    # NOT_LANDED: in the air from 10 s
    path = tmp_path / "lanes.bin"
    w.write(str(path))
    r = audit(open_log(path))
    sw = r.selection["switches"]
    assert r.selection["source"] == "XKF4.PI"
    assert [(s["t_s"], s["from"], s["to"]) for s in sw] == [(pytest.approx(T0 * 1e-6 + 100.0, abs=0.01), 0, 1),
                                                            (pytest.approx(T0 * 1e-6 + 200.0, abs=0.01), 1, 0)]
    first = sw[0]
    assert first["messages"] == ["EKF primary changed:1"]
    top = first["evidence"][0]
    # the logged 100 x sqrt ratio is truncated to an integer: 1.89 -> 1.89, squared
    assert top["sensor"] == "baro_hgt" and top["over_gate"] == 40
    assert top["max_test_ratio"] == pytest.approx(1.89**2, abs=0.02)
    assert first["selector"]["from_error_score"] == pytest.approx(top["max_test_ratio"], abs=0.02)
    assert first["selector"]["to_error_score"] < 1.0
    assert [f.severity for f in r.findings if f.code == "EKF701"] == ["warn", "warn"]
    assert not any(f.code == "EKF702" for f in r.findings)      # two switches 100 s apart: no whipsaw


def test_real_dataflash_without_xkf3_audits_the_xkf4_ratios(tmp_path):
    """The shared ArduCopter SITL log with every XKF3 record cut out (what EK3_LOG_LEVEL = 1 logs):
    the XKF4 ratios alone give the GNSS streams the same fusions (changed rows plus the GPS fixes
    credited back), the same NIS and verdicts as the full log, and the compass the same verdict."""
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
            assert a.nis_mean == pytest.approx(b.nis_mean, rel=1e-6)
        assert ratios.sensor("mag", inst).verdict == full.sensor("mag", inst).verdict
    assert not any(f.code in ("EKF201", "EKF301", "EKF501") for f in ratios.findings)
