"""auditor.advice: documented ranges, the receiver-accuracy floor, SITL marking; on hand-built cases and real logs.

Expected values come from the autopilots' documented ranges (copied into the test, not read from the table),
from hand calculation, and from the logs read with pyulog / pymavlink directly.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from auditor import audit_path
from auditor.advice import advise, clamp, is_sitl, spec, table
from auditor.report.result import Fix
from conftest import real_log_path
from parsers.model import FlightLog, InnovationStream, Provenance, ReceiverAccuracy
from parsers.dataflash.ekf import GATES
from parsers.ulog.build import SENSOR_INFO

# ArduPilot AP_NavEKF3.cpp @Range; PX4 params_gnss.yaml min/max
EK3_VELNE = (0.05, 5.0)
EK3_POSNE = (0.1, 10.0)
EK3_MAG = (0.01, 0.5)
PX4_GPS_P = (0.01, 10.0)
#: the parameter names PX4 defines that this list once mis-named (real logs carry none of them): the GNSS-yaw noise
#: and the auxiliary-velocity gate and noise are compile-time constants in EKF2 (common.h), PX4 has one optical flow
#: gate EKF2_OF_GATE (params_optical_flow.yaml)
NOT_PX4 = {"EKF2_AVEL_GATE", "EKF2_AVEL_NOISE", "EKF2_GPS_HEAD_NOISE", "EKF2_OF0_GATE"}
CHECKS = Path(__file__).resolve().parents[2] / "auditor" / "checks"


def _named_by_the_checks() -> set[str]:
    """Every parameter a check writes literally into a repair (``Fix("NAME", ...)``, ``name = "NAME"``, a
    tuple of names), read from the check sources: the names the table must cover besides the parsers'."""
    names = set()
    for path in CHECKS.glob("*.py"):
        text = path.read_text()
        for m in re.finditer(r'(?:Fix\(|param(?:, cur)? = |name = |names = \(|return )"([A-Z][A-Z0-9]*_[A-Z0-9_]+)"', text):
            names.add(m[1])
        for m in re.finditer(r'"([A-Z][A-Z0-9]*_[A-Z0-9_]+)" if [^\n]* else "([A-Z][A-Z0-9]*_[A-Z0-9_]+)"', text):
            if not text[:m.start()].endswith("+ ("):        # prefix + ("A" if x else "B"): suffixes, added above
                names |= {m[1], m[2]}
        for m in re.finditer(r'\(("[A-Z][A-Z0-9_]+", )+"[A-Z][A-Z0-9_]+"\)', text):
            names |= set(re.findall(r'"([A-Z][A-Z0-9_]+)"', m[0]))
    return names


def test_every_parameter_the_auditor_may_recommend_has_a_documented_row():
    names = {"EKF2_ACC_NOISE", "EKF2_GYR_NOISE", "EK2_GPS_DELAY", "GPS_DELAY_MS", "GPS1_DELAY_MS"}
    for _axes, _unit, gates, _default, noise, delay in SENSOR_INFO.values():
        names |= set(gates) | {noise, delay}
    for prefix in ("EK2_", "EK3_"):
        names |= {prefix + x for gate, _, noise in GATES.values() for x in (gate, noise)}
        names |= {prefix + x for x in ("VELD_M_NSE", "HGT_DELAY", "FLOW_DELAY", "ACC_P_NSE", "GYRO_P_NSE")}
    from_checks = _named_by_the_checks()
    # the scan finds what the checks name (a scan that finds nothing would pass vacuously)
    assert {"EKF2_MAG_DECL", "COMPASS_DEC", "CAL_MAG0_ROT", "COMPASS_ORIENT", "EKF2_HGT_REF", "EK3_SRC1_POSZ",
            "EKF2_GPS_CTRL", "EKF2_GPS_POS_X", "GPS1_POS_Y", "GPS_POS1_X"} <= from_checks
    names = (names | from_checks) - {None}
    have = {p.param for p in table()}
    assert names - have == set()
    assert not names & NOT_PX4 and not have & NOT_PX4
    for p in table():
        assert p.source and p.meaning and p.unit, p.param
        if p.min is not None and p.max is not None:
            assert p.min < p.max, p.param
        if p.default is not None:
            assert (p.min is None or p.default >= p.min) and (p.max is None or p.default <= p.max), p.param


def test_a_stream_names_only_parameters_its_log_carries():
    # the logs' own parameter lists (read with pyulog) are the independent source
    from pyulog import ULog
    from parsers import open_log

    for name in ("flight-review-rs__ekf_failure.ulg", "px4ulogtests__14_19_29.ulg",
                 "pyulog__sample_logging_tagged_and_default_params.ulg"):
        path = real_log_path(name)
        params = ULog(str(path), []).initial_parameters
        for s in open_log(path).streams:
            if s.gate_param is not None:
                assert s.gate_param in params, (name, s.sensor, s.gate_param)
            for p in (s.noise_param, s.delay_param):
                assert p not in NOT_PX4, (name, s.sensor, p)
    # EKF2 v1.7 named its vision gate EKF2_EV_GATE; the table documents it for that firmware line
    log = open_log(real_log_path("px4ulogtests__14_19_29.ulg"))
    assert spec(log, "EKF2_EV_GATE") is not None and spec(log, "EKF2_EV_GATE").min == 1.0


def test_clamp_into_the_documented_range():
    p = next(x for x in table() if x.param == "EK3_VELNE_M_NSE")
    assert (p.min, p.max) == EK3_VELNE
    assert clamp(0.0099, p)[0] == EK3_VELNE[0] and "below the documented minimum" in clamp(0.0099, p)[1]
    assert clamp(7.0, p)[0] == EK3_VELNE[1] and "above the documented maximum" in clamp(7.0, p)[1]
    assert clamp(0.7, p) == (0.7, None)


def _log(receiver_m, param=0.5, sitl=False):
    n = 200
    t = np.arange(n, dtype=np.int64) * 200_000 + 1_000_000
    s = InnovationStream(sensor="gnss_pos", instance=0, time_us=t, innovation=np.zeros((n, 2)),
                         innovation_variance=np.ones((n, 2)), test_ratio=np.zeros((n, 2)), gate=5.0,
                         fused=np.ones(n, bool), rejected=np.zeros(n, bool), axes=("N", "E"), units="m",
                         provenance=Provenance("synthetic", []), noise_param="EKF2_GPS_P_NOISE")
    rx = ReceiverAccuracy(time_us=t, horizontal_m=np.full(n, receiver_m), speed_m_s=np.full(n, 0.1))
    return FlightLog(path="x.ulg", format="ulog", autopilot="PX4", firmware="PX4 v1.15.0", vehicle="quad",
                     start_us=0, end_us=int(t[-1]), sha256="0" * 64, streams=[s], in_air=[(0, int(t[-1]))],
                     in_air_source="test", parameters={"EKF2_GPS_P_NOISE": param}, primary=[(0, 0)], receiver=rx,
                     metadata={"ver_hw": "PX4_SITL" if sitl else "PX4_FMU_V6C"}), s


def test_receiver_dominated_raise_starts_from_the_fused_noise():
    # EKF2 fused max(0.5, 1.0) = 1.0 m; innovations 3x too large -> 3.0 m, not 0.5 x 3
    log, s = _log(receiver_m=1.0)
    out = advise(log, Fix("EKF2_GPS_P_NOISE", 0.5, 1.5, "x"), s)
    assert out.suggested == pytest.approx(3.0) and "set the fused noise" in out.note
    assert out.documented_range == list(PX4_GPS_P) and out.unit == "m" and out.real_vehicle


def test_receiver_dominated_lowering_changes_nothing():
    log, s = _log(receiver_m=1.0)
    out = advise(log, Fix("EKF2_GPS_P_NOISE", 0.5, 0.2, "x"), s)
    assert out.suggested is None and "changes nothing" in out.note


def test_never_below_the_receiver_accuracy():
    log, s = _log(receiver_m=0.3)          # the parameter (0.5) set the noise; 0.1 would be floored at 0.3
    out = advise(log, Fix("EKF2_GPS_P_NOISE", 0.5, 0.1, "x"), s)
    assert out.suggested == pytest.approx(0.3) and out.clamped and "would change nothing" in out.note


def test_sitl_advice_is_marked():
    log, s = _log(receiver_m=0.3, sitl=True)
    out = advise(log, Fix("EKF2_GPS_P_NOISE", 0.5, 0.7, "x"), s)
    assert out.suggested == 0.7 and not out.real_vehicle and "no advice for a real vehicle" in out.note


def test_firmware_line_picks_the_row():
    log, _ = _log(0.3)
    assert spec(log, "EKF2_GPS_DELAY").max == 300
    log.firmware = "PX4 v1.18.0"            # v1.18 moved the delay to SENS_GPS0_DELAY
    assert spec(log, "EKF2_GPS_DELAY") is None


# --- real logs -------------------------------------------------------------------------------------------------

def _gpa_median(path):
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path))
    h, s = [], []
    while (m := r.recv_match(type="GPA")) is not None:
        if getattr(m, "I", 0) == 0:
            h.append(m.HAcc)
            s.append(m.SAcc)
    return float(np.median(h)), float(np.median(s))


def _fix(report, code, sensor, instance=0):
    (f,) = [f for f in report["findings"] if f["code"] == code and f["sensor"] == sensor and f["instance"] == instance]
    return f["fix"]


def test_arducopter_sitl_velne_in_range_and_above_the_receiver_accuracy():
    # issue 14: this log gave EK3_VELNE_M_NSE 0.30 -> 0.0099 and EK3_POSNE_M_NSE 0.5 -> 0.0173
    path = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    hacc, sacc = _gpa_median(path)
    report = audit_path(path).to_dict()
    vel = next(s for s in report["sensors"] if s["sensor"] == "gnss_vel" and s["instance"] == 0)
    pos = next(s for s in report["sensors"] if s["sensor"] == "gnss_pos" and s["instance"] == 0)
    assert vel["verdict"] == pos["verdict"] == "underconfident"
    raw_vel = 0.3 * np.sqrt(vel["effect"])          # the check's estimate: current x sqrt(effect)
    raw_pos = 0.5 * np.sqrt(pos["effect"])
    fix = _fix(report, "EKF102", "gnss_vel")
    assert fix["suggested"] == pytest.approx(min(max(raw_vel, sacc, EK3_VELNE[0]), EK3_VELNE[1]), rel=1e-3)
    assert EK3_VELNE[0] <= fix["suggested"] <= EK3_VELNE[1] and fix["clamped"] and not fix["real_vehicle"]
    fix = _fix(report, "EKF102", "gnss_pos")
    assert fix["suggested"] == pytest.approx(min(max(raw_pos, hacc, EK3_POSNE[0]), EK3_POSNE[1]), rel=1e-3)
    recs = {r["param"]: r for r in report["recommendations"]}
    assert EK3_MAG[0] <= recs["EK3_MAG_M_NSE"]["suggested"] <= EK3_MAG[1]
    assert all(not r["real_vehicle"] and any("SITL" in n for n in r["notes"]) for r in recs.values())


def test_px4_hardware_receiver_dominated_position_noise_is_withheld():
    from pyulog import ULog

    path = real_log_path("flight-review-rs__ekf_failure.ulg")
    d = ULog(str(path), ["estimator_aid_src_gnss_pos"]).get_dataset("estimator_aid_src_gnss_pos").data
    # the fused position sigma is above EKF2_GPS_P_NOISE = 0.5 over 95 % of the flight (whole-log percentile)
    assert np.sqrt(np.percentile(d["observation_variance[0]"], 5)) > 0.5 * 1.05
    report = audit_path(path).to_dict()
    fix = _fix(report, "EKF102", "gnss_pos")
    assert fix["current"] == 0.5 and fix["suggested"] is None and "changes nothing" in fix["note"]
    assert fix["real_vehicle"] and not is_sitl_path(path)
    assert "EKF2_GPS_P_NOISE" not in {r["param"] for r in report["recommendations"]}


def is_sitl_path(path):
    from parsers import open_log
    return is_sitl(open_log(path))


def test_ardupilot_gates_are_in_percent():
    from parsers import open_log

    path = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    log = open_log(path)
    s = log.stream("gnss_pos", 0)
    out = advise(log, Fix(s.gate_param, s.gate, s.gate * 1.2, "x"), s)
    assert out.current == log.parameters[s.gate_param] and out.suggested == pytest.approx(1.2 * out.current)
    assert out.unit == "%SD" and out.documented_range == [100.0, 1000.0]
