"""The HTML result view's Python side: plot decimation, parameter files, embedding, the report's CSP.

Expected values come from brute force (a per-bucket loop), hand-written files and hashlib over the
scripts as they appear in the written report.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from pathlib import Path

import numpy as np

from auditor.report.html import json_for_script, render_report, view_payload
from auditor.report.params import params_file
from auditor.report.result import AuditResult
from auditor.report.series import envelope_indices, plot_series

REPO = Path(__file__).resolve().parents[1]


def test_envelope_keeps_every_bucket_extreme_and_every_rejected_sample():
    rng = np.random.default_rng(7)
    n, buckets = 200_000, 500
    t = np.sort(rng.uniform(0, 1000, n))
    y = rng.normal(size=n)
    y[rng.choice(n, 100, replace=False)] = np.nan          # unlogged rows
    # glitches far outside the noise, one per pixel bucket (two in one bucket share its pixel: the
    # envelope keeps that bucket's min and max)
    bucket_of = np.minimum((t / 1000 * buckets).astype(int), buckets - 1)
    spikes = np.array([rng.choice(np.flatnonzero((bucket_of == b) & np.isfinite(y)))
                       for b in rng.choice(buckets, 25, replace=False)])
    y[spikes] += rng.choice([-1, 1], 25) * 50
    rejected = np.zeros(n, bool)
    rejected[rng.choice(n, 300, replace=False)] = True
    idx = envelope_indices(t, y, 0.0, 1000.0, buckets, keep=rejected)

    kept = set(idx.tolist())
    assert set(np.flatnonzero(rejected)) <= kept
    assert set(spikes.tolist()) <= kept
    # brute force: in each bucket the kept rows hold that bucket's min and max value
    for b in range(buckets):
        rows = np.flatnonzero((bucket_of == b) & np.isfinite(y))
        if not len(rows):
            continue
        mine = [i for i in rows if i in kept]
        assert np.nanmin(y[mine]) == np.nanmin(y[rows]) and np.nanmax(y[mine]) == np.nanmax(y[rows])
    assert len(idx) <= 2 * buckets + rejected.sum()
    assert np.all(np.diff(idx) > 0)                        # time order kept


def test_short_series_is_kept_whole():
    t = np.arange(50.0)
    y = np.sin(t)
    y[3] = np.nan
    assert envelope_indices(t, y, 0, 49, 1000).tolist() == [i for i in range(50) if i != 3]


def _result(autopilot: str, recs: list[dict]) -> AuditResult:
    return AuditResult.from_dict({
        "schema_version": 1, "status": "fail",
        "log": {"path": "/logs/flight 7.ulg", "format": "ulog", "autopilot": autopilot, "firmware": "v1.15.0",
                "vehicle": "quad", "estimator": "EKF2", "duration_s": 10.0, "start_s": 0.0, "sha256": "x"},
        "config": {}, "in_air": None, "instances": [0], "sensors": [], "nees": None, "findings": [],
        "recommendations": [{"param": r["param"], "current": r["current"], "suggested": r["suggested"],
                             "why": "from one finding", "from": []} for r in recs],
        "warnings": []})


def test_px4_params_file_is_qgroundcontrol_format():
    res = _result("PX4", [{"param": "EKF2_GPS_P_NOISE", "current": 0.5, "suggested": 1.5274},
                          {"param": "EKF2_GPS_DELAY", "current": 110.0, "suggested": 180.0}])
    pf = params_file(res)
    assert pf["filename"] == "flight 7-ekf-audit.params"
    lines = pf["text"].splitlines()
    assert lines[0] == "# Onboard parameters for Vehicle 1"
    assert "# Vehicle-Id Component-Id Name Value Type" in lines
    assert [x for x in lines if not x.startswith("#")] == ["1\t1\tEKF2_GPS_P_NOISE\t1.5274\t9",
                                                           "1\t1\tEKF2_GPS_DELAY\t180\t9"]


def test_ardupilot_parm_file_is_name_comma_value():
    res = _result("ArduPilot", [{"param": "EK3_POSNE_M_NSE", "current": 0.5, "suggested": 0.9}])
    pf = params_file(res)
    assert pf["filename"] == "flight 7-ekf-audit.parm"
    assert [x for x in pf["text"].splitlines() if not x.startswith("#")] == ["EK3_POSNE_M_NSE,0.9"]
    assert params_file(_result("ArduPilot", [])) is None


def test_embedded_json_cannot_close_its_script_element():
    data = {"text": "</script><script>alert(1)</script> & <!-- x -->"}
    text = json_for_script(data)
    assert "<" not in text and ">" not in text and "&" not in text
    assert json.loads(text) == data


def test_report_csp_allows_exactly_its_inline_scripts_and_style():
    from parsers import open_log

    from auditor import audit

    log = open_log(REPO / "sample_logs" / "sim_overconfident_gnss.ulg")
    result = audit(log)
    html = render_report(view_payload(result, plot_series(log, result)))
    csp = re.search(r'http-equiv="Content-Security-Policy" content="([^"]+)"', html).group(1).replace("&#39;", "'")
    scripts = re.findall(r"<script>(.*?)</script>", html, re.S)
    styles = re.findall(r"<style>(.*?)</style>", html, re.S)
    assert len(scripts) == 2 and len(styles) == 1

    def h(s):
        return "'sha256-" + base64.b64encode(hashlib.sha256(s.encode()).digest()).decode() + "'"

    script_src = re.search(r"script-src ([^;]+)", csp).group(1).split()
    assert sorted(script_src) == sorted(h(s) for s in scripts)
    assert re.search(r"style-src ([^;]+)", csp).group(1).split() == [h(styles[0])]
    assert csp.startswith("default-src 'none'") and "unsafe" not in csp and "http" not in csp
    # the data block holds the CLI's JSON object
    data = re.search(r'<script type="application/json" id="ekf-data">(.*?)</script>', html, re.S).group(1)
    assert json.loads(data)["report"] == json.loads(result.to_json())
