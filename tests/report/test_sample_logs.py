"""Golden test: `ekf-audit check --json` on the simulated sample logs against their ground truth.

Every expectation comes from the sidecar ``<log>.truth.json`` (what was injected) or from
sample_logs/README.md, never from an earlier run of the program:

* an honest sensor (truth ``ok``) is ``consistent``, with no diagnosis and no warn/fail finding;
* a sensor with under-claimed noise (truth ``overconfident``) is ``overconfident``, and the advice for
  the position noise is the assumed noise times the injected sigma ratio (README: 0.5 -> about 1.5 m);
* any other faulty sensor is flagged: one of the injected diagnoses (or an acceptable secondary one),
  or a warn/fail finding on that sensor;
* the GNSS delay advice is the assumed delay plus the injected one, within the 35 ms the delay
  estimate is documented to achieve at 2 Hz logging (docs/rules.md, EKF501), or the parameter's documented
  maximum where that is lower;
* a log without faults passes; a log with an overconfident sensor fails (EKF101 is a fail).

The three real sample logs carry no ground truth and are not judged here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import REPO

SAMPLES = REPO / "sample_logs"
SIMULATED = sorted(p for p in SAMPLES.glob("sim_*") if p.suffix in (".ulg", ".bin"))
POSITION_NOISE = {"px4": "EKF2_GPS_P_NOISE", "ardupilot": "EK3_POSNE_M_NSE"}
GNSS_DELAY = {"px4": "EKF2_GPS_DELAY", "ardupilot": "GPS_DELAY_MS"}       # both in ms
DELAY_MAX_MS = {"px4": 300, "ardupilot": 250}    # PX4 params_gnss/module.yaml; ArduPilot AP_GPS (documented range)
DELAY_ERROR_S = 0.035


@pytest.fixture(scope="module")
def reports():
    r = subprocess.run([sys.executable, "-m", "auditor", "check", *map(str, SIMULATED), "--json", "-", "-q"],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stderr
    return dict(zip(SIMULATED, json.loads(r.stdout)))


def test_every_simulated_sample_has_its_truth():
    assert len(SIMULATED) == 8
    assert all(p.with_name(p.name + ".truth.json").is_file() for p in SIMULATED)


@pytest.mark.parametrize("path", SIMULATED, ids=lambda p: p.name)
def test_verdicts_and_status_match_the_truth(path, reports):
    truth = json.loads(path.with_name(path.name + ".truth.json").read_text())
    report = reports[path]
    sensors = {s["sensor"]: s for s in report["sensors"] if s["instance"] == 0}
    faults = {f["sensor"]: f for f in truth["faults"]}
    for sensor, expected in truth["expected_verdict"].items():
        rec = sensors[sensor]
        loud = [f["code"] for f in report["findings"]
                if f["sensor"] == sensor and f["severity"] in ("warn", "fail")]
        if expected == "ok":
            assert (rec["verdict"], rec["diagnoses"], loud) == ("consistent", [], []), sensor
        elif expected == "overconfident":
            assert rec["verdict"] == "overconfident", sensor
        else:
            allowed = set(faults[sensor]["diagnoses"] + faults[sensor]["acceptable"])
            assert allowed & set(rec["diagnoses"]) or loud, f"{sensor}: injected {allowed}, nothing flagged"
    if not truth["faults"]:
        assert report["status"] == "pass"
    if "overconfident" in truth["expected_verdict"].values():
        assert report["status"] == "fail"


@pytest.mark.parametrize("path", [p for p in SIMULATED if "overconfident" in p.name], ids=lambda p: p.name)
def test_noise_advice_is_the_injected_ratio(path, reports):
    truth = json.loads(path.with_name(path.name + ".truth.json").read_text())
    ratio = truth["faults"][0]["magnitude"]["sigma_ratio"]
    recs = {r["param"]: r for r in reports[path]["recommendations"]}
    rec = recs[POSITION_NOISE[truth["autopilot"]]]
    assert rec["current"] == truth["filter_assumed"]["gnss_pos_noise"]
    assert rec["suggested"] == pytest.approx(truth["filter_assumed"]["gnss_pos_noise"] * ratio, rel=0.1)


@pytest.mark.parametrize("path", [p for p in SIMULATED if "delay" in p.name], ids=lambda p: p.name)
def test_delay_advice_is_the_injected_delay(path, reports):
    truth = json.loads(path.with_name(path.name + ".truth.json").read_text())
    assumed = truth["filter_assumed"]["gnss_delay_s"]
    injected = truth["faults"][0]["magnitude"]["delay_s"]
    recs = {r["param"]: r for r in reports[path]["recommendations"]}
    rec = recs[GNSS_DELAY[truth["autopilot"]]]
    assert rec["current"] == pytest.approx(assumed * 1000)
    # the true delay, unless the parameter's documented maximum is below it (ArduPilot GPS_DELAY_MS: 250 ms)
    top = DELAY_MAX_MS[truth["autopilot"]]
    expected = (assumed + injected) * 1000
    assert rec["suggested"] == (top if expected - DELAY_ERROR_S * 1000 > top else
                                pytest.approx(expected, abs=DELAY_ERROR_S * 1000))
