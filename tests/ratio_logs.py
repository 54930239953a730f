"""Test logs holding test ratios but no innovation topic, written with the project's own ULog writer.

``write_ratio_only_ulog`` makes a ULog with only ``estimator_status`` per EKF instance,
``estimator_selector_status`` and ``vehicle_land_detected``: instance 0 consistent, instance 1
velocity 3x overconfident and height 1/3 underconfident, rejections and switches at known times.
Shared by ``tests/parsers/test_ratio_streams.py`` and ``tests/checks/test_selection.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from auditor.sim import px4_formats
from auditor.sim.ulog_writer import _SimULog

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


