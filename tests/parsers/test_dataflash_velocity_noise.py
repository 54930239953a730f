"""ArduPilot GNSS velocity: gated against one variance, fused with another (EKF3 FuseVelPosNED).

The SV test ratio's variance is ``sum P + k R_chk`` with ``R_chk = VELNE^2 + (0.05 a)^2`` on every
axis; the fusion's is ``sum P + sum R_fuse`` with the receiver's speed accuracy floored at
VELNE (N, E) and VELD (D).  The expected numbers below are worked by hand from those formulas.
"""

from __future__ import annotations

import numpy as np
import pytest

from parsers import open_log
from parsers.dataflash.ekf import (EkfParams, VelocityFusionInputs, gnss_noise_scaler,
                                   speed_accuracy_envelope, velocity_fusion_scale)
from auditor.engine.selection import stream_nis

PARAMS = EkfParams({"EK3_VELNE_M_NSE": 0.3, "EK3_VELD_M_NSE": 0.5}, "EK3_", "quadrotor")
GATE = 5.0


def test_speed_accuracy_envelope_holds_peaks_decays_and_floors():
    t = np.arange(0, 12) * 200_000                       # 5 Hz fixes: each step decays by 0.0002 x 200
    sacc = np.array([0.2, 1.0] + [0.2] * 8 + [0.0, 0.5])
    env = speed_accuracy_envelope(t, sacc, floor=0.3)
    assert env[0] == pytest.approx(0.3)                  # 0.2 is floored at VELNE
    assert env[1] == pytest.approx(1.0)
    assert env[6] == pytest.approx(0.96 ** 5)            # the peak decays, the 0.2 fixes do not lower it
    assert env[9] == pytest.approx(0.96 ** 8)
    assert env[10] == 0.0                                # no accuracy reported
    assert env[11] == pytest.approx(0.5)                 # starts again from the new fix


def test_noise_scaler_by_satellites():
    assert gnss_noise_scaler(np.array([12, 6, 5, 4, 0])).tolist() == [1.0, 1.0, 1.4, 2.0, 2.0]


def _rows(p_sum, r_chk, n=20, seed=0):
    """Innovations and the ratio the firmware logs for them: r = sum nu^2 / (g^2 (sum P + 3 R_chk))."""
    nu = np.random.default_rng(seed).normal(0, 0.3, (n, 3))
    ratio = (nu ** 2).sum(axis=1) / (GATE ** 2 * (p_sum + 3 * r_chk))
    return nu, ratio


@pytest.mark.parametrize("sacc, nsats, s_fuse_sum", [
    # no accuracy reported: N, E fused with R_chk itself, D with VELD^2 + (0.07 a)^2
    (0.0, 12, 0.03 + 2 * 0.1 + 0.25 + 0.14 ** 2),
    # reported 0.4: N, E 0.4^2, D max(0.4, 0.5)^2; the manoeuvre terms are not fused
    (0.4, 12, 0.03 + 2 * 0.16 + 0.25),
    # reported 0.2 (below VELNE): N, E 0.3^2, D 0.5^2
    (0.2, 12, 0.03 + 2 * 0.09 + 0.25),
    # five satellites: R x 1.4^2
    (0.4, 5, 0.03 + 1.96 * (2 * 0.16 + 0.25)),
])
def test_fused_variance_from_the_check_variance(sacc, nsats, s_fuse_sum):
    acc = 2.0                                            # R_chk = 0.3^2 + (0.05 x 2)^2 = 0.1
    p_sum, r_chk = 0.03, 0.1
    nu, ratio = _rows(p_sum, r_chk)
    t = np.arange(len(nu)) * 100_000
    inputs = VelocityFusionInputs(fix_us=t, sacc=np.full(len(t), sacc), nsats=np.full(len(t), float(nsats)),
                                  acc_us=t, acc=np.full(len(t), acc))
    scale, s_fuse_mean, note = velocity_fusion_scale(t, nu, ratio, GATE, PARAMS, inputs)
    assert s_fuse_mean * 3 == pytest.approx(np.full(len(t), s_fuse_sum), rel=1e-6)
    assert scale == pytest.approx(np.full(len(t), (p_sum + 3 * r_chk) / s_fuse_sum), rel=1e-6)
    assert ("GPA.SAcc" in note) == (sacc > 0)


def test_rows_without_a_ratio_hold_the_covariance_of_the_row_before():
    nu, ratio = _rows(0.03, 0.1)
    ratio[5] = 0.0                                       # truncated to 0.00 by the logger
    nu[8] = 0.0
    t = np.arange(len(nu)) * 100_000
    inputs = VelocityFusionInputs(fix_us=t, sacc=np.full(len(t), 0.4), nsats=None, acc_us=t,
                                  acc=np.full(len(t), 2.0))
    scale, _, _ = velocity_fusion_scale(t, nu, ratio, GATE, PARAMS, inputs)
    assert scale == pytest.approx(np.full(len(t), 0.33 / 0.6), rel=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_simulated_ardupilot_flight_gets_the_filter_own_variance_and_nis(tmp_path, seed):
    """The simulator's EKF3-like filter gates and fuses as the firmware does; from its log the parser
    rebuilds the fused sum S of each fusion, and the NIS the audit uses matches the filter's own
    instead of the check variance's (which reads about 1.4x high on these flights)."""
    from auditor.sim import run_scenario, write_log

    sim = run_scenario("healthy", "ardupilot", 60.0, seed)
    path = tmp_path / "flight.bin"
    write_log(sim, str(path), "dataflash", "10hz", truth_json=False)
    fus = sim.run.fusions["gnss_vel"]
    t_sim = np.asarray(fus["t_sample"])
    s_sim = np.asarray(fus["innov_var"]).sum(axis=1)
    nis_sim = ((np.asarray(fus["innov"]) ** 2) / np.asarray(fus["innov_var"])).sum(axis=1)

    log = open_log(str(path))
    s = log.stream("gnss_vel", 0)
    assert s.ratio_variance_scale is not None and s.dim == 3
    ok = np.isfinite(s.innovation_variance[:, 0])
    near = np.clip(np.searchsorted(t_sim, s.time_us[ok] * 1e-6) - 1, 0, len(t_sim) - 1)
    rebuilt = s.innovation_variance[ok, 0] * 3
    assert np.median(rebuilt / s_sim[near]) == pytest.approx(1.0, abs=0.03)

    nis, _ = stream_nis(s)
    check_nis = nis / s.ratio_variance_scale
    assert np.mean(nis) == pytest.approx(np.mean(nis_sim), rel=0.1)
    assert np.mean(check_nis) > 1.25 * np.mean(nis_sim)
