"""EKF502 lever-arm: a GNSS antenna offset the filter does not know."""

from __future__ import annotations

import numpy as np

from auditor.sim import run_scenario
from known_faults import findings, sensor


def test_unknown_antenna_offset_is_estimated_and_named(audited):
    # 1.5 m forward (EKF2_GPS_POS_X = 0): a 150 s flight resolves it (the default 0.6 m needs longer
    # flights: its interval is about +-0.45 m at 300 s)
    report, label, _ = audited("lever_arm", lever_x=1.5)
    vel = sensor(report, "gnss_vel")
    lo, hi = vel["motion"]["lever_arm_interval_m"][0]
    assert lo < 1.5 < hi and lo > 0                      # the truth inside, zero outside
    assert "non_white" in vel["diagnoses"] and vel["motion"]["correlated"] is True
    (f,) = findings(report, "EKF502", "gnss_vel")
    assert f["severity"] == "warn"
    assert f["fix"]["param"] == "EKF2_GPS_POS_X" and f["fix"]["current"] == 0.0
    assert f["fix"]["suggested"] == vel["motion"]["lever_arm_m"][0] and 0.8 < f["fix"]["suggested"] < 2.2


def test_no_offset_no_finding(audited):
    report, _, _ = audited("healthy")
    assert not findings(report, "EKF502")
    vel = sensor(report, "gnss_vel")
    lo, hi = vel["motion"]["lever_arm_interval_m"][0]
    assert lo < 0 < hi or abs(vel["motion"]["lever_arm_m"][0]) < 0.2


def _velocity_crb(res):
    """Cramer-Rao bound of the horizontal antenna offset (x, y) from GNSS velocity alone, by hand
    from the simulated truth: each airborne fix sees R (w x r) + n, n ~ N(0, sigma_v^2) per axis,
    so the Fisher information is sum_t J_t^T J_t / sigma_v^2 with J_t = d[R (w x r)]_NE / d(x, y)."""
    tr, se = res.traj, res.sensors
    k = np.clip(np.round((se.gnss_t - se.model.gnss_lag_s) / tr.dt).astype(int), 0, len(tr.t) - 1)
    air = tr.in_air[k]
    R, w = tr.rot[k][air], tr.rate_body[k][air]
    J = np.stack([np.einsum("nij,nj->ni", R, np.cross(w, e))[:, :2] for e in np.eye(3)[:2]], axis=2)
    info = np.einsum("nab,nac->bc", J, J) / se.model.gnss_vel_sigma ** 2
    return np.sqrt(np.diag(np.linalg.inv(info)))


def test_default_offset_interval_is_honest_against_the_information_limit(audited):
    # the scenario's own 0.6 m forward: the interval holds the truth, and is no narrower than the
    # information in the velocities allows (half-width >= z_{0.995} x the Cramer-Rao bound: any
    # test at alpha <= 1 % needs that much)
    report, label, _ = audited("lever_arm")
    truth = label["true_sensor_model"]["lever_arm"]
    res = run_scenario("lever_arm", "px4", label["duration_s"], label["seed"])
    crb = _velocity_crb(res)
    vel = sensor(report, "gnss_vel")
    for axis in range(2):
        lo, hi = vel["motion"]["lever_arm_interval_m"][axis]
        assert lo < truth[axis] < hi
        assert (hi - lo) / 2 >= 2.576 * crb[axis]


def _position_crb(res):
    """Cramer-Rao bound of the horizontal antenna offset (x, y) from GNSS position alone, by hand
    from the simulated truth: each airborne fix sees p + R r + n, n ~ N(0, sigma_p^2) per axis, with
    an unknown constant position per axis (the EKF origin) profiled out, so the information is
    sum_t (J_t - mean J)^T (J_t - mean J) / sigma_p^2 with J_t = d[R r]_NE / d(x, y)."""
    tr, se = res.traj, res.sensors
    k = np.clip(np.round((se.gnss_t - se.model.gnss_lag_s) / tr.dt).astype(int), 0, len(tr.t) - 1)
    J = tr.rot[k][tr.in_air[k]][:, :2, :2]
    J = J - J.mean(axis=0)
    info = np.einsum("nab,nac->bc", J, J) / se.model.gnss_pos_sigma ** 2
    return np.sqrt(np.diag(np.linalg.inv(info)))


def test_position_stream_shares_the_receivers_offset(audited):
    # the antenna offset moves the position fix by R r as well: the position stream holds the same
    # estimate (one per receiver), is diagnosed with the velocity stream, and raises no second finding
    report, label, _ = audited("lever_arm", lever_x=1.5)
    vel, pos = sensor(report, "gnss_vel"), sensor(report, "gnss_pos")
    assert pos["motion"]["lever_arm_m"] == vel["motion"]["lever_arm_m"]
    assert "non_white" in pos["diagnoses"]
    assert not findings(report, "EKF502", "gnss_pos")
    # both streams contributed, each with its own estimate holding the injected 1.5 m (3.29 sd: 99.9 %)
    parts = vel["motion"]["lever_arm_from"]
    assert set(parts) == {"velocity", "position"}
    for part in parts.values():
        assert abs(part["m"][0] - 1.5) < 3.29 * part["sd_m"][0]
        assert abs(part["m"][1] - 0.0) < 3.29 * part["sd_m"][1]


def test_position_part_is_no_tighter_than_its_information_limit(audited):
    report, label, _ = audited("lever_arm")
    res = run_scenario("lever_arm", "px4", label["duration_s"], label["seed"])
    crb = _position_crb(res)
    part = sensor(report, "gnss_vel")["motion"]["lever_arm_from"]["position"]
    for axis in range(2):
        assert part["sd_m"][axis] >= crb[axis]


def test_healthy_position_stream_has_no_lever_arm(audited):
    report, _, _ = audited("healthy")
    pos = sensor(report, "gnss_pos")
    assert "non_white" not in (pos.get("diagnoses") or [])
    lo, hi = pos["motion"]["lever_arm_interval_m"][0]
    assert lo < 0 < hi
