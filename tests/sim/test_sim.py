"""The simulator: real formats that read back with the filter's numbers, and each fault's raw signature."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from conftest import real_log_path
from auditor.sim import SCENARIOS, run_scenario, simulate, write_log
from auditor.sim.px4_formats import FORMATS as PX4_FORMATS

REAL_ULOG = "flight-review-rs__ekf_failure.ulg"
REAL_BIN = "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"
DUR = 90.0


@pytest.fixture(scope="module")
def px4_healthy():
    return run_scenario("healthy", "px4", DUR, seed=5)


@pytest.fixture(scope="module")
def ulog_full(px4_healthy, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("sim") / "healthy.ulg")
    write_log(px4_healthy, path, "ulog", "full")
    return path


@pytest.fixture(scope="module")
def ap_healthy():
    return run_scenario("healthy", "ardupilot", DUR, seed=5)


@pytest.fixture(scope="module")
def bin_10hz(ap_healthy, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("sim") / "healthy.bin")
    write_log(ap_healthy, path, "dataflash", "10hz")
    return path


def _in_air(res, f):
    return res.traj.in_air[f["step"]]


def _dataset(ulog, name):
    return [d for d in ulog.data_list if d.name == name][0].data


# ---------------------------------------------------------------- round trips
def test_ulog_reads_back_the_filter_values(px4_healthy, ulog_full):
    from pyulog import ULog
    u = ULog(ulog_full)
    assert not u.file_corruption
    f = px4_healthy.run.fusions["gnss_vel"]
    d = _dataset(u, "estimator_aid_src_gnss_vel")
    n = len(d["timestamp"])
    assert n >= len(f["innov"]) - 2            # the last fusions may be published after the log ends
    for a in range(3):
        np.testing.assert_allclose(d[f"innovation[{a}]"], f["innov"][:n, a], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(d[f"innovation_variance[{a}]"], f["innov_var"][:n, a], rtol=1e-6)
        np.testing.assert_allclose(d[f"test_ratio[{a}]"], f["test_ratio"][:n, a], rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(d["fused"].astype(bool), f["fused"][:n])
    s = _dataset(u, "estimator_states")
    k = 2000
    ts = s["timestamp_sample"][k]
    step = int(round((ts - 20_000_000) / 1e4))
    np.testing.assert_allclose([s[f"states[{7 + i}]"][k] for i in range(3)], px4_healthy.run.x[step, :3], rtol=1e-5,
                               atol=1e-4)
    np.testing.assert_allclose(s["covariances[6]"][k], px4_healthy.run.p_diag[step, 0], rtol=1e-5)
    p = u.initial_parameters
    cfg = px4_healthy.run.config
    assert p["EKF2_GPS_P_GATE"] == pytest.approx(cfg.gnss_pos_gate)
    assert p["EKF2_GPS_P_NOISE"] == pytest.approx(cfg.gnss_pos_noise)
    assert p["EKF2_GPS_DELAY"] == pytest.approx(cfg.gnss_delay_s * 1000)
    assert p["EKF2_HDG_GATE"] == pytest.approx(cfg.heading_gate)
    assert u.msg_info_dict["ver_sw_release"] == 0x010F00FF


def test_ulog_formats_identical_to_real_px4_log(ulog_full):
    from pyulog import ULog
    real = ULog(str(real_log_path(REAL_ULOG)), parse_header_only=True).message_formats
    ours = ULog(ulog_full, parse_header_only=True).message_formats
    for name in ("estimator_aid_src_gnss_pos", "estimator_aid_src_gnss_vel", "estimator_aid_src_baro_hgt",
                 "estimator_innovations", "estimator_innovation_variances", "estimator_innovation_test_ratios",
                 "estimator_status", "estimator_states", "vehicle_local_position", "vehicle_land_detected"):
        assert ours[name].fields == real[name].fields, name


def test_ulog_2hz_is_decimated_like_the_px4_logger(px4_healthy, tmp_path):
    from pyulog import ULog
    path = str(tmp_path / "h2.ulg")
    write_log(px4_healthy, path, "ulog", "2hz")
    u = ULog(path)
    for name in ("estimator_innovations", "estimator_aid_src_gnss_pos", "estimator_states"):
        t = _dataset(u, name)["timestamp"].astype(np.int64)
        # the logger writes the latest sample once 500 ms have passed: a 5 Hz source comes out
        # 400/600 ms apart, exactly as in the real v1.15 log
        assert np.diff(t).min() >= (490_000 if name != "estimator_aid_src_gnss_pos" else 390_000), name
        assert abs(len(t) - DUR * 2) < 6, name
    # each logged aid-source row is one of the filter's fusions (latest at that time), not an average
    d = _dataset(u, "estimator_aid_src_gnss_pos")
    f = px4_healthy.run.fusions["gnss_pos"]
    ts = np.round(f["t_sample"] * 1e6).astype(np.int64) + 20_000_000
    idx = np.searchsorted(ts, d["timestamp_sample"].astype(np.int64))
    np.testing.assert_allclose(d["innovation[0]"], f["innov"][idx, 0], rtol=1e-6, atol=1e-6)


def test_dataflash_reads_back_in_pymavlink(ap_healthy, bin_10hz):
    from pymavlink import DFReader
    m = DFReader.DFReader_binary(bin_10hz)
    xkf4, xkf3, counts = [], [], {}
    while True:
        msg = m.recv_msg()
        if msg is None:
            break
        t = msg.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "XKF4":
            xkf4.append((msg.TimeUS, msg.SP, msg.SH))
        elif t == "XKF3":
            xkf3.append((msg.TimeUS, msg.IPN))
    for t in ("XKF1", "XKF3", "XKF4", "XKF5", "XKV1", "XKV2", "GPS", "GPA", "IMU", "SIM", "SIM2", "ORGN", "EV",
              "MSG", "PARM", "BARO"):
        assert counts.get(t, 0) > 0, t
    assert abs(counts["XKF4"] - DUR * 10) < 15                      # 10 Hz snapshots
    assert m.params["EK3_POS_I_GATE"] == 500 and m.params["EK3_POSNE_M_NSE"] == pytest.approx(0.5)
    assert m.params["GPS_DELAY_MS"] == 110
    # XKF4.SP is 100*sqrt(pooled position test ratio), quantised to 0.01, held between fusions
    f = ap_healthy.run.fusions["gnss_pos"]
    sp = np.array([x[1] for x in xkf4])
    ratios = np.sqrt(f["pooled_ratio"])
    assert set(np.round(sp[200:], 2)) <= set(np.round(ratios, 2)) | {0.0}
    ipn = np.array([x[1] for x in xkf3])
    assert set(np.round(ipn[200:], 2)) <= set(np.round(f["innov"][:, 0], 2)) | {0.0}
    assert len(sp) / len(set(sp[200:])) > 1.5                        # values repeat between 5 Hz fusions


def test_dataflash_fmt_records_identical_to_real_log(bin_10hz):
    from pymavlink import DFReader
    real = DFReader.DFReader_binary(str(real_log_path(REAL_BIN)))
    ours = DFReader.DFReader_binary(bin_10hz)
    for name in ("XKF1", "XKF3", "XKF4", "XKF5", "XKV1", "GPS", "GPA", "IMU", "SIM", "SIM2", "PARM", "ORGN"):
        a, b = real.formats[real.name_to_id[name]], ours.formats[ours.name_to_id[name]]
        assert (a.len, a.format, a.columns) == (b.len, b.format, b.columns), name


def test_same_seed_same_log(tmp_path):
    a, b = str(tmp_path / "a.bin"), str(tmp_path / "b.bin")
    simulate("glitches", a, fmt="dataflash", duration=70, seed=9)
    simulate("glitches", b, fmt="dataflash", duration=70, seed=9)
    assert open(a, "rb").read() == open(b, "rb").read()
    lab = json.load(open(a + ".truth.json"))
    assert lab["scenario"] == "glitches" and lab["faulty_sensors"] == ["gnss_pos"]
    assert lab["faults"][0]["diagnoses"] == ["glitches"] and lab["seed"] == 9


def test_cli_list_and_write(tmp_path, capsys):
    from auditor.cli import main
    assert main(["simulate", "--list"]) == 0
    assert "gnss_delay" in capsys.readouterr().out
    out = str(tmp_path / "d.ulg")
    assert main(["simulate", "--scenario", "gnss_delay", "--delay", "0.2", "--duration", "70", "--rate", "2hz",
                 out]) == 0
    assert json.load(open(out + ".truth.json"))["knobs"] == {"delay": 0.2}
    assert main(["simulate", "--scenario", "healthy", "--delay", "0.2", out]) == 2


# ---------------------------------------------------------------- statistics in the raw streams
def test_healthy_nis_in_chi2_band(px4_healthy):
    for name, f in px4_healthy.run.fusions.items():
        air = _in_air(px4_healthy, f)
        nis = (f["innov"][air] ** 2 / f["innov_var"][air]).sum(axis=1)
        n, dim = air.sum(), f["innov"].shape[1]
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], n * dim) / n
        assert lo < nis.mean() < hi, (name, nis.mean(), lo, hi)


def test_overconfident_gnss_nis_near_9_per_axis():
    res = run_scenario("overconfident", "px4", DUR, seed=2, sensor="gnss", factor=3.0)
    for name in ("gnss_pos", "gnss_vel"):
        f = res.run.fusions[name]
        air = _in_air(res, f)
        nis = f["innov"][air] ** 2 / f["innov_var"][air]
        assert 6.0 < nis.mean() < 11.0, (name, nis.mean(0))
        assert f["rejected"][air].mean() > 0.05         # 3-sigma-claimed noise fails a 5-sigma gate often
    f = res.run.fusions["baro_hgt"]
    assert 0.8 < (f["innov"] ** 2 / f["innov_var"]).mean() < 1.25   # the other sensors stay consistent


def test_underconfident_nis_near_one_ninth():
    res = run_scenario("underconfident", "px4", DUR, seed=2, sensor="gnss_pos", factor=3.0)
    f = res.run.fusions["gnss_pos"]
    air = _in_air(res, f)
    assert (f["innov"][air] ** 2 / f["innov_var"][air]).mean() < 0.25


def test_heading_bias_shifts_the_innovation_mean():
    res = run_scenario("heading_bias", "px4", DUR, seed=2, bias_deg=8.0)
    f = res.run.fusions["heading"]
    nu = f["innov"][_in_air(res, f), 0]
    # innovation = predicted - observed; the observation is biased by +8 deg, GNSS holds yaw back
    assert nu.mean() < -5 * nu.std() / np.sqrt(len(nu))


def test_gnss_delay_makes_velocity_innovations_follow_acceleration():
    delay = 0.2
    res = run_scenario("gnss_delay", "px4", 120, seed=2, delay=delay)
    f = res.run.fusions["gnss_vel"]
    air = _in_air(res, f)
    acc = res.run.a_nav[f["step"]][air, :2].ravel()
    nu = f["innov"][air, :2].ravel()
    slope = np.polyfit(acc, nu, 1)[0]          # nu ~ v(t) - v(t - d) ~ a d
    assert 0.3 * delay < slope < 1.5 * delay, slope
    healthy = run_scenario("healthy", "px4", 120, seed=2).run.fusions["gnss_vel"]
    acc_h = res.run.a_nav[healthy["step"]][air, :2].ravel()
    assert abs(np.polyfit(acc_h, healthy["innov"][air, :2].ravel(), 1)[0]) < 0.3 * delay


def test_glitches_are_rejected_by_the_gate():
    res = run_scenario("glitches", "px4", 120, seed=4, glitch_rate=2.0, glitch_jump=20.0)
    f = res.run.fusions["gnss_pos"]
    g = res.sensors.gnss_glitch[: len(f["rejected"])]
    assert g.sum() > 5
    assert f["rejected"][g].mean() > 0.8
    assert f["rejected"][~g].mean() < 0.05


def test_every_glitch_flight_carries_its_bursts_in_the_air():
    # the bursts against the trajectory's own in-air flag and the fix times, over 20 seeds at the
    # benchmark's flight length (Poisson with mean ~1.1 would leave about a third of them without any)
    from auditor.sim.scenarios import resolve_knobs
    from auditor.sim.truth import SensorModel, make_sensors, make_trajectory
    k = resolve_knobs("glitches", {})
    for seed in range(20):
        model = SensorModel()
        SCENARIOS["glitches"].apply(k, model, {})
        traj = make_trajectory(DUR, np.random.default_rng([seed, 1]))
        sens = make_sensors(traj, model, np.random.default_rng([seed, 2]))
        assert len(sens.glitch_bursts) >= 1, seed
        air = traj.t[traj.in_air]
        inside = np.zeros(len(sens.gnss_t), bool)
        for a, b, jump in sens.glitch_bursts:
            assert air[0] + 3.0 <= a and b <= air[-1] - 3.0, (seed, a, b)
            assert b - a == pytest.approx(k["glitch_len"]) and 0.7 * 20.0 <= jump <= 1.3 * 20.0
            inside |= (sens.gnss_t >= a) & (sens.gnss_t < b)
        assert np.array_equal(inside, sens.gnss_glitch), seed


def test_glitch_label_says_where_the_bursts_are(tmp_path):
    res = run_scenario("glitches", "px4", DUR, seed=3)
    lab = write_log(res, str(tmp_path / "g.ulg"), "ulog", "full")
    on_file = json.load(open(tmp_path / "g.ulg.truth.json"))
    assert on_file["glitch_bursts"] == lab["glitch_bursts"] and len(lab["glitch_bursts"]) == len(res.sensors.glitch_bursts)
    first, last = lab["in_air_us"]
    for b, (a_s, b_s, jump) in zip(lab["glitch_bursts"], res.sensors.glitch_bursts):
        assert first < b["start_us"] < b["end_us"] < last
        assert b["end_us"] - b["start_us"] == round((b_s - a_s) * 1e6) and b["jump_m"] == pytest.approx(jump, abs=1e-3)


def test_baro_drift_pulls_the_height_and_shows_in_gnss_vertical_velocity():
    # baro is the only height reference, so the drift is mostly absorbed into the height estimate (it
    # shows against truth) and the GNSS vertical velocity disagrees with the drifting height
    res = run_scenario("baro_drift", "px4", 120, seed=2, drift=0.1)
    assert abs(res.run.x[-1, 2] - res.traj.pos[-1, 2]) > 5.0
    f = res.run.fusions["gnss_vel"]
    nu = f["innov"][_in_air(res, f), 2]
    assert abs(nu.mean()) > 2.5 * nu.std() / np.sqrt(len(nu))


def test_every_scenario_runs_and_labels(tmp_path):
    for name in SCENARIOS:
        res = run_scenario(name, "px4", 60, seed=1)
        assert np.all(np.isfinite(res.run.x))
        lab = write_log(res, str(tmp_path / f"{name}.ulg"), "ulog", "2hz", truth_json=False)
        assert lab["scenario"] == name
        assert (name == "healthy") == (lab["faulty_sensors"] == [])


# ---------------------------------------------------------------- through our own parsers
def _open(path):
    from parsers import open_log
    return open_log(path)


def test_parsers_open_simulated_ulog(px4_healthy, ulog_full):
    log = _open(ulog_full)
    assert log.autopilot == "PX4"
    s = log.stream("gnss_pos", 0)
    assert s is not None and s.gate == pytest.approx(5.0)
    f = px4_healthy.run.fusions["gnss_pos"]
    np.testing.assert_allclose(s.innovation[:50], f["innov"][:50], rtol=1e-5, atol=1e-5)
    assert {"gnss_vel", "baro_hgt", "heading"} <= {x.sensor for x in log.streams}
    assert log.in_air


def test_parsers_open_simulated_dataflash(ap_healthy, bin_10hz):
    log = _open(bin_10hz)
    assert log.autopilot == "ArduPilot"
    s = log.stream("baro_hgt", 0)
    assert s is not None and s.gate == pytest.approx(5.0)
    f = ap_healthy.run.fusions["baro_hgt"]
    # one row per distinct fusion seen at 10 Hz: the logged innovations are the filter's, to 0.01 m
    assert set(np.round(s.innovation[:, 0], 2)) <= set(np.round(f["innov"][:, 0], 2)) | {0.0}
    assert {"gnss_vel", "gnss_pos", "heading"} <= {x.sensor for x in log.streams}


def test_lever_arm_velocity_innovations_follow_the_rotation_term():
    # z = v + R (w x r): the innovation h(x) - z carries -R (w x r), strongest in turns
    res = run_scenario("lever_arm", "px4", 120, seed=2, lever_x=0.8, lever_y=0.0, lever_z=0.0)
    f = res.run.fusions["gnss_vel"]
    air = _in_air(res, f)
    k = f["step"][air]
    r = np.array([0.8, 0.0, 0.0])
    lever_v = np.einsum("nij,nj->ni", res.traj.rot[k], np.cross(res.traj.rate_body[k], r))[:, :2].ravel()
    slope = np.polyfit(lever_v, f["innov"][air, :2].ravel(), 1)[0]
    assert -1.3 < slope < -0.3, slope


def test_colored_gnss_noise_makes_position_innovations_correlated():
    res = run_scenario("gnss_colored", "px4", 120, seed=2, corr_time=5.0)
    f = res.run.fusions["gnss_pos"]
    nu = f["innov"][_in_air(res, f), 0]
    lag1 = np.corrcoef(nu[:-1], nu[1:])[0, 1]
    assert lag1 > 0.3, lag1
    h = run_scenario("healthy", "px4", 120, seed=2).run.fusions["gnss_pos"]
    nu_h = h["innov"][_in_air(res, h), 0]
    assert abs(np.corrcoef(nu_h[:-1], nu_h[1:])[0, 1]) < 0.15
