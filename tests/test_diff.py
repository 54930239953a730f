"""``ekf-audit diff``: a before/after pair from the simulator with a known tuning change.

Before: GNSS position and velocity noise 3x what the filter is told (EKF2_GPS_P_NOISE /
EKF2_GPS_V_NOISE too small: overconfident). After: the same flight (same truth and sensors) with
the filter told the true noise: both parameters 3x. The diff must name exactly those two parameters
(as EKF parameters the streams use), call both GNSS streams more honest, leave the others alone
and list the overconfidence findings as gone.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from auditor.diff import diff_logs, parameter_changes
from auditor.sim.ekf import FilterConfig, run_filter
from auditor.sim.run import SimResult, label, run_scenario
from auditor.sim.ulog_writer import write_ulog

FACTOR = 3.0


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("diff")
    before = run_scenario("overconfident", "px4", duration=240.0, seed=3, sensor="gnss", factor=FACTOR)
    cfg = before.run.config
    fixed = FilterConfig.for_autopilot("px4", gnss_pos_noise=cfg.gnss_pos_noise * FACTOR,
                                       gnss_vel_noise=cfg.gnss_vel_noise * FACTOR)
    after = SimResult("overconfident", before.knobs, before.seed, before.duration, before.traj, before.sensors,
                      run_filter(before.traj, before.sensors, fixed))
    a, b = d / "before.ulg", d / "after.ulg"
    write_ulog(before, str(a), "full", label(before, "ulog", "full"))
    write_ulog(after, str(b), "full", label(after, "ulog", "full"))
    return a, b, cfg


def test_diff_names_the_change_and_its_effect(pair):
    a, b, cfg = pair
    d = diff_logs(str(a), str(b))
    ekf = {r["param"]: (r["a"], r["b"]) for r in d["parameters"]["ekf"]}
    assert ekf == {"EKF2_GPS_P_NOISE": (cfg.gnss_pos_noise, pytest.approx(cfg.gnss_pos_noise * FACTOR)),
                   "EKF2_GPS_V_NOISE": (cfg.gnss_vel_noise, pytest.approx(cfg.gnss_vel_noise * FACTOR))}
    assert all(r["used_by_streams"] for r in d["parameters"]["ekf"])
    assert d["parameters"]["other"] == [] and d["parameters"]["learned"] == []
    s = {(x["instance"], x["sensor"]): x for x in d["streams"]}
    for sensor in ("gnss_pos", "gnss_vel"):
        assert s[(0, sensor)]["verdict"] == ["overconfident", "consistent"]
        assert s[(0, sensor)]["honesty"] == "more honest"
        ea, eb = s[(0, sensor)]["effect"]
        # S too small by FACTOR^2 before (effect ~9); honest after
        assert ea == pytest.approx(FACTOR**2, rel=0.35) and eb == pytest.approx(1.0, rel=0.3)
        assert s[(0, sensor)]["rejected_fraction"][0] > 0.05 and s[(0, sensor)]["rejected_fraction"][1] < 0.01
    for sensor in ("baro_hgt", "heading"):
        assert s[(0, sensor)]["honesty"] in ("unchanged", "more honest")
    gone = {(f["code"], f["sensor"]) for f in d["findings"]["gone"]}
    assert {("EKF101", "gnss_pos"), ("EKF101", "gnss_vel")} <= gone
    assert not any(f["code"] == "EKF101" for f in d["findings"]["appeared"])
    assert d["summary"]["more_honest"] == 2 and d["summary"]["less_honest"] == 0
    # the other direction says the opposite
    back = diff_logs(str(b), str(a))
    assert back["summary"]["less_honest"] == 2 and back["summary"]["more_honest"] == 0
    assert {("EKF101", "gnss_pos"), ("EKF101", "gnss_vel")} <= {(f["code"], f["sensor"])
                                                              for f in back["findings"]["appeared"]}


def test_parameter_groups():
    a = {"EKF2_GPS_P_NOISE": 0.5, "EKF2_BARO_GATE": 5.0, "CAL_MAG0_XOFF": 0.01, "COMPASS_OFS_X": 12.0,
         "INS_GYROFFS_X": 0.001, "MPC_XY_VEL_MAX": 12.0, "STAT_FLTTIME": 100.0, "EKF2_MAGBIAS_X": 0.0,
         "SAME": 1.0}
    b = {"EKF2_GPS_P_NOISE": 1.5, "EKF2_BARO_GATE": 4.0, "CAL_MAG0_XOFF": 0.02, "COMPASS_OFS_X": 14.0,
         "INS_GYROFFS_X": 0.002, "MPC_XY_VEL_MAX": 10.0, "STAT_FLTTIME": 160.0, "EKF2_MAGBIAS_X": 0.01,
         "SAME": 1.0, "NEW_ONE": 2.0}
    g = parameter_changes(a, b, {"EKF2_GPS_P_NOISE"})
    assert [r["param"] for r in g["ekf"]] == ["EKF2_GPS_P_NOISE", "EKF2_BARO_GATE"]   # named by a stream first
    assert sorted(r["param"] for r in g["learned"]) == ["CAL_MAG0_XOFF", "COMPASS_OFS_X", "EKF2_MAGBIAS_X",
                                                       "INS_GYROFFS_X", "STAT_FLTTIME"]
    assert sorted(r["param"] for r in g["other"]) == ["MPC_XY_VEL_MAX", "NEW_ONE"]
    assert next(r for r in g["other"] if r["param"] == "NEW_ONE") == {"param": "NEW_ONE", "a": None, "b": 2.0}


def test_diff_cli_terminal_and_json(pair, tmp_path):
    a, b, _ = pair
    out = tmp_path / "diff.json"
    cmd = [sys.executable, "-m", "auditor", "diff", str(a), str(b), "--json", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "EKF2_GPS_P_NOISE" in p.stdout and "more honest" in p.stdout and "findings gone in B" in p.stdout
    d = json.loads(out.read_text())
    assert d["summary"]["more_honest"] == 2
    p = subprocess.run([sys.executable, "-m", "auditor", "diff", str(a), str(b), "--json", "-"],
                       capture_output=True, text=True, timeout=300)
    assert json.loads(p.stdout)["summary"] == d["summary"]          # stdout holds the JSON alone
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"nothing")
    p = subprocess.run([sys.executable, "-m", "auditor", "diff", str(a), str(bad)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "bad.ulg" in p.stderr and "Traceback" not in p.stderr


def test_diff_of_a_flight_and_its_telemetry_does_not_call_missing_findings_gone():
    """The shared SITL flight's .BIN against its own .tlog: no EKF parameter differs, every shared
    stream keeps its verdict, and the whiteness findings the telemetry cannot show are marked so."""
    from conftest import real_log_path

    a = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    b = real_log_path("masterthesis-target-system__baseline_20260406_010254__telemetry.tlog")
    d = diff_logs(str(a), str(b))
    assert d["parameters"]["ekf"] == []
    assert d["summary"]["less_honest"] == 0 and d["summary"]["more_honest"] == 0
    for s in d["streams"]:
        if s["instance"] == 0 and None not in s["verdict"] and "not_evaluated" not in s["verdict"]:
            assert s["verdict"][0] == s["verdict"][1], s
    white = [f for f in d["findings"]["gone"] if f["code"] == "EKF201" and f["instance"] == 0]
    assert white and all(f["other_log"] == "cannot show it (test ratios only)" for f in white)
    assert any("telemetry log" in n for n in d["notes"])
