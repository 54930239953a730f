"""MAVLink telemetry logs: written with pymavlink's own MAVLink encoder, plus the shared real tlog
checked against the on-board DataFlash log of the same flight; and format detection by content."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from auditor import audit
from parsers import LogError, detect_format, open_log
from parsers.model import hold_onto

from conftest import real_log_path

WALL0_US = 1_775_430_000_000_000     # receive clock (unix us) at boot
RATE_HZ = 2
FLIGHT = (30.0, 330.0)              # armed / in air (s after boot)
END_S = 360.0
GATE = 5.0


class TlogWriter:
    """Records of an 8-byte big-endian receive time and a MAVLink 2 frame, as a ground station writes."""

    def __init__(self, path, sysid=1, compid=1):
        self.fh = open(path, "wb")
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)

    def put(self, wall_us, msg, gcs=False):
        self.fh.write(struct.pack(">Q", int(wall_us)) + msg.pack(self.gcs if gcs else self.mav))

    def close(self):
        self.fh.close()


def _ardupilot_tlog(path, seed=0, lane_switch_at=200.0):
    """ArduCopter telemetry: velocity consistent (pooled chi2(3)), horizontal position 2x too small
    sigma (NIS x 4), height consistent; link delays 5-80 ms; a lane switch message."""
    rng = np.random.default_rng(seed)
    w = TlogWriter(path)
    delay = lambda: rng.uniform(5_000, 80_000)  # noqa: E731
    params = {"EK3_VEL_I_GATE": 500.0, "EK3_POS_I_GATE": 500.0, "EK3_HGT_I_GATE": 500.0, "EK3_MAG_I_GATE": 300.0,
              "EK3_SRC1_VELZ": 3.0, "EK3_SRC1_POSZ": 1.0, "AHRS_EKF_TYPE": 3.0}
    for i, (k, v) in enumerate(params.items()):
        w.put(WALL0_US + 5_000_000 + i * 1000, mav2.MAVLink_param_value_message(k.encode(), v, 9, len(params), i))
    w.put(WALL0_US + 4_000_000, mav2.MAVLink_statustext_message(6, b"ArduCopter V4.5.7 (2a3dc4b7)"))
    for t in np.arange(1.0, END_S, 1.0):
        armed = FLIGHT[0] <= t <= FLIGHT[1]
        w.put(WALL0_US + t * 1e6 + delay(), mav2.MAVLink_heartbeat_message(
            2, 3, 209 if armed else 81, 5, 4 if armed else 3, 3))
        w.put(WALL0_US + t * 1e6 + delay(), mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), gcs=True)
    n = int(END_S * RATE_HZ)
    ts = np.arange(1, n) / RATE_HZ
    vel = rng.chisquare(3, len(ts)) / (3 * GATE**2)              # pooled ratio, consistent
    pos = 4.0 * rng.chisquare(2, len(ts)) / (2 * GATE**2)        # S 4x too small
    hgt = rng.chisquare(1, len(ts)) / GATE**2
    for t, v, p, h in zip(ts, vel, pos, hgt):
        boot_ms = int(round(t * 1000))
        rx = WALL0_US + t * 1e6 + delay()
        w.put(rx, mav2.MAVLink_system_time_message(int(WALL0_US + t * 1e6), boot_ms))
        w.put(rx + 200, mav2.MAVLink_ekf_status_report_message(831, np.sqrt(v), np.sqrt(p), np.sqrt(h), 0.0, 0.0, 0.0))
    w.put(WALL0_US + lane_switch_at * 1e6 + 30_000, mav2.MAVLink_statustext_message(4, b"EKF3 lane switch 1"))
    w.close()
    return ts, vel, pos, hgt


def test_ardupilot_tlog_ratios_times_and_verdicts(tmp_path):
    path = tmp_path / "flight.tlog"
    ts, vel, pos, hgt = _ardupilot_tlog(path)
    log = open_log(path)
    assert (log.format, log.autopilot, log.firmware, log.vehicle) == ("tlog", "ArduPilot",
                                                                      "ArduCopter V4.5.7 (2a3dc4b7)", "quadrotor")
    assert log.parameters["EK3_POS_I_GATE"] == 500.0
    v = log.stream("gnss_vel", 0)
    assert v.nis_kind == "pooled" and v.dim == 3 and v.gate == 5.0 and v.n == len(ts)
    # the ratio is the square of the sent square root (float32 on the wire)
    assert np.allclose(v.test_ratio[:, 0], vel, rtol=1e-6)
    # boot clock recovered from time_boot_ms through link delays of 5-80 ms
    assert np.max(np.abs(v.time_us - np.round(ts * 1e6))) < 80_000
    assert log.in_air_source.startswith("HEARTBEAT.system_status")
    (a, b), = log.in_air
    assert a == pytest.approx(FLIGHT[0] * 1e6, abs=1.1e6) and b == pytest.approx(FLIGHT[1] * 1e6 + 1e6, abs=1.1e6)
    r = audit(log)
    assert r.log.format == "tlog"
    assert r.sensor("gnss_vel").verdict == "consistent"
    assert r.sensor("gnss_pos").verdict == "overconfident"
    assert r.sensor("gnss_pos").effect == pytest.approx(4.0, rel=0.25)
    assert r.sensor("baro_hgt").verdict == "consistent"
    assert any(f.code == "LOG005" and "telemetry" in f.message for f in r.findings)
    # the lane-switch text becomes a switch 0 -> 1 with the autopilot's own words
    sw = r.selection["switches"]
    assert [(s["from"], s["to"]) for s in sw] == [(0, 1)] and sw[0]["t_s"] == pytest.approx(200.0, abs=0.1)
    assert sw[0]["messages"] == ["EKF3 lane switch 1"]


def _px4_tlog(path, version, seed=1):
    rng = np.random.default_rng(seed)
    w = TlogWriter(path)
    major, minor, patch = version
    w.put(WALL0_US + 1_000_000, mav2.MAVLink_autopilot_version_message(
        0, (major << 24) | (minor << 16) | (patch << 8) | 255, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, 0))
    for t in np.arange(1.0, END_S, 1.0):
        w.put(WALL0_US + t * 1e6, mav2.MAVLink_heartbeat_message(2, 12, 209, 0, 4, 3))
        w.put(WALL0_US + t * 1e6 + 100, mav2.MAVLink_extended_sys_state_message(
            0, 2 if FLIGHT[0] <= t <= FLIGHT[1] else 1))
    ts = np.arange(1, int(END_S * RATE_HZ)) / RATE_HZ
    vel = np.max(np.abs(rng.normal(0, 1, (len(ts), 3))), axis=1) / GATE   # sqrt of the max of 3
    for t, v in zip(ts, vel):
        w.put(WALL0_US + t * 1e6 + 20_000, mav2.MAVLink_estimator_status_message(
            int(t * 1e6), 0, v, 0.1, 0.1, 0.0, 0.0, 0.0, 0.5, 0.5))
    w.close()
    return ts


def test_px4_tlog_max_statistic_and_filtered_firmware(tmp_path):
    old = tmp_path / "px4_v1_14.tlog"
    ts = _px4_tlog(old, (1, 14, 3))
    log = open_log(old)
    assert (log.autopilot, log.firmware, log.in_air_source) == ("PX4", "PX4 v1.14.3", "EXTENDED_SYS_STATE.landed_state")
    v = log.stream("gnss_vel", 0)
    assert v.nis_kind == "worst_axis" and v.dim == 3
    assert np.array_equal(v.time_us, np.round(ts * 1e6).astype(np.int64))   # ESTIMATOR_STATUS.time_usec
    rec = audit(log).sensor("gnss_vel")
    assert rec.verdict == "consistent" and 0.8 < rec.effect < 1.25
    new = tmp_path / "px4_v1_16.tlog"
    _px4_tlog(new, (1, 16, 0))
    rec = audit(open_log(new)).sensor("gnss_vel")
    assert rec.nis_kind == "filtered" and rec.verdict == "not_evaluated" and "low-pass" in rec.reason


def test_real_tlog_agrees_with_the_dataflash_log_of_the_same_flight():
    """The shared SITL flight: its telemetry's EKF_STATUS_REPORT (float sqrt ratios, ~1 Hz) against
    the .BIN's XKF4 of the primary core (100 x sqrt ratio truncated to an integer) at the same boot
    times. Truncated as the firmware logs them, velocity, position and height are the same numbers;
    the compass ratio (fused between the two samplings) is within one quantum on most samples."""
    tlog = open_log(real_log_path("masterthesis-target-system__baseline_20260406_010254__telemetry.tlog"))
    binlog = open_log(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    assert tlog.format == "tlog" and tlog.firmware == "ArduCopter V4.4.4 (865cffa5)" and binlog.format == "dataflash"
    assert tlog.parameters["EK3_VEL_I_GATE"] == binlog.parameters["EK3_VEL_I_GATE"]
    for sensor, exact in (("gnss_vel", 1.0), ("gnss_pos", 1.0), ("baro_hgt", 1.0), ("mag", 0.5)):
        t, b = tlog.stream(sensor, 0), binlog.stream(sensor, 0)
        assert t.n >= 50 and t.gate == b.gate
        primary = binlog.primary_at(t.time_us)
        assert (primary == 0).all()
        held = hold_onto(b.time_us, np.sqrt(b.test_ratio[:, 0]), t.time_us)
        ok = np.isfinite(held)
        assert ok.mean() > 0.9
        truncated = np.floor(np.sqrt(t.test_ratio[ok, 0]) * 100 + 1e-6) / 100
        same = np.abs(truncated - held[ok]) < 1e-6
        assert same.mean() >= exact, (sensor, same.mean())
        assert np.mean(np.abs(truncated - held[ok]) <= 0.0100001) >= 0.7
    # the velocity ratio is moved to the fused variance from each file's own receiver accuracy
    # (GPS_RAW_INT.vel_acc against GPA.SAcc): the same share, about (3 R_chk) / (2 VELNE^2 + VELD^2)
    # = 0.27 / 0.43 with sAcc below VELNE = 0.3 and VELD = 0.5
    vt, vb = tlog.stream("gnss_vel", 0), binlog.stream("gnss_vel", 0)
    assert np.median(vt.ratio_variance_scale) == pytest.approx(0.27 / 0.43, abs=0.02)
    assert np.median(vb.ratio_variance_scale) == pytest.approx(0.27 / 0.43, abs=0.02)
    # and the audits agree on every sensor both evaluate
    rt, rb = audit(tlog), audit(binlog)
    for s in rt.sensors:
        other = rb.sensor(s.sensor, 0)
        if s.evaluated and other is not None and other.evaluated:
            assert s.verdict == other.verdict


def test_format_is_detected_by_content_not_extension(tmp_path):
    tlog = tmp_path / "t.tlog"
    _ardupilot_tlog(tlog)
    cases = {"renamed.bin": (tlog, "tlog"), "renamed.ulg": (tlog, "tlog")}
    ulg = real_log_path("pyulog__sample_log_small.ulg")
    binf = real_log_path("pymavlink__test.BIN")
    real_tlog = real_log_path("masterthesis-target-system__baseline_20260406_010254__telemetry.tlog")
    cases.update({"ulog.tlog": (ulg, "ulog"), "dataflash.ulg": (binf, "dataflash"), "telemetry.BIN": (real_tlog, "tlog")})
    for name, (src, fmt) in cases.items():
        dst = tmp_path / name
        shutil.copy(src, dst)
        assert detect_format(str(dst)) == fmt, name
        assert open_log(dst).format == fmt
    # MAVLink bytes without the tlog timestamps, random bytes, a GCS-only tlog: one clear line each
    raw = tmp_path / "raw.tlog"
    raw.write_bytes(mav2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav2.MAVLink(None, 1, 1)) * 20)
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    for p in (raw, junk):
        with pytest.raises(LogError, match="not a PX4 ULog, ArduPilot DataFlash or MAVLink telemetry"):
            open_log(p)
    gcs = tmp_path / "gcs.tlog"
    w = TlogWriter(gcs)
    for t in range(5):
        w.put(WALL0_US + t * 1e6, mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), gcs=True)
    w.close()
    with pytest.raises(LogError, match="gcs.tlog: MAVLink telemetry log without a vehicle HEARTBEAT") as exc:
        open_log(gcs)
    assert "\n" not in str(exc.value)
    # a truncated tlog still reads what came before the cut
    cut = tmp_path / "cut.tlog"
    data = tlog.read_bytes()
    cut.write_bytes(data[: len(data) // 2 + 7])
    assert open_log(cut).stream("gnss_vel", 0).n > 100


def test_reader_matches_pymavlink_and_survives_mavlink1_and_garbage(tmp_path):
    """The reader frames the file itself and decodes only what the model uses; pymavlink's own
    mavlogfile reading every message is the reference for what the real tlog holds."""
    from pymavlink import mavutil

    from parsers.tlog import _read_messages

    real = real_log_path("masterthesis-target-system__baseline_20260406_010254__telemetry.tlog")
    ref = []
    m = mavutil.mavlogfile(str(real))
    while (x := m.recv_match(type="EKF_STATUS_REPORT")) is not None:
        ref.append((round(x._timestamp * 1e6), x.velocity_variance, x.pos_vert_variance))
    m.close()
    got = [(t, x.velocity_variance, x.pos_vert_variance) for t, x in _read_messages(str(real))["EKF_STATUS_REPORT"]]
    assert len(got) == len(ref) == 55
    assert all(abs(a[0] - b[0]) <= 1 and a[1:] == b[1:] for a, b in zip(got, ref))
    # MAVLink 1 frames (pymavlink's v1 encoder) read the same way
    from pymavlink.dialects.v10 import ardupilotmega as mav1
    enc = mav1.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "v1.tlog"
    rng = np.random.default_rng(5)
    values = np.sqrt(rng.chisquare(1, 200) / GATE**2)
    with open(path, "wb") as fh:
        for i, v in enumerate(values):
            t = WALL0_US + int(i * 1e6)
            fh.write(struct.pack(">Q", t) + mav1.MAVLink_heartbeat_message(2, 3, 209, 5, 4, 3).pack(enc))
            fh.write(struct.pack(">Q", t + 10) + mav1.MAVLink_ekf_status_report_message(
                831, 0.1, 0.1, v, 0.1, 0.0).pack(enc))
            if i == 100:
                fh.write(rng.bytes(37))          # a corrupted stretch between two records
    log = open_log(path)
    hgt = log.stream("baro_hgt", 0)
    assert hgt.n == len(values) and np.allclose(np.sqrt(hgt.test_ratio[:, 0]), values, rtol=1e-6)
