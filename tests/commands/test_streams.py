"""Commands write to the streams they are given (no bare print), with the exit codes of ExitCode."""

from __future__ import annotations

import io
import json
from pathlib import Path

from auditor.cli import main
from auditor.commands import ExitCode

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def _run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def test_exit_codes_are_the_documented_ones():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 130]


def test_check_writes_the_json_to_the_given_stream(capsys):
    code, out, err = _run("check", str(SAMPLES / "sim_overconfident_gnss.ulg"), "--json", "-", "-q")
    assert code == ExitCode.OK and err == ""
    report = json.loads(out)
    assert report["status"] == "fail" and any(f["code"] == "EKF101" for f in report["findings"])
    assert capsys.readouterr() == ("", "")         # nothing went to the process's own stdout/stderr
    code, _, _ = _run("check", str(SAMPLES / "sim_overconfident_gnss.ulg"), "--fail-on", "fail", "-q")
    assert code == ExitCode.FINDINGS


def test_check_table_goes_to_err_when_the_json_takes_out():
    code, out, err = _run("check", str(SAMPLES / "sim_healthy.ulg"), "--json", "-")
    assert code == ExitCode.OK
    assert json.loads(out)["status"] == "pass"
    assert "gnss_pos" in err and "verdict" in err


def test_bad_input_is_one_line_on_err(tmp_path, capsys):
    bad = tmp_path / "empty.ulg"
    bad.write_bytes(b"")
    code, out, err = _run("check", str(bad), "-q")
    assert code == ExitCode.BAD_INPUT and out == ""
    assert err.strip().splitlines() == [f"error: {bad}: empty file"]
    code, out, err = _run("nees", str(bad))
    assert code == ExitCode.BAD_INPUT and err.strip().splitlines() == [f"ekf-audit nees: {bad}: empty file"]
    code, out, err = _run("view", str(bad), "--rrd", str(tmp_path / "x.rrd"))
    assert code == ExitCode.BAD_INPUT and err.strip().splitlines() == [f"ekf-audit view: {bad}: empty file"]
    assert capsys.readouterr() == ("", "")


def test_explain_and_simulate_list_write_to_out():
    code, out, err = _run("explain", "EKF501")
    assert code == ExitCode.OK and out.startswith("EKF501 time-delay") and err == ""
    code, out, err = _run("explain", "NOPE999")
    assert code == ExitCode.BAD_INPUT and out == "" and "unknown rule 'NOPE999'" in err
    code, out, err = _run("simulate", "--list")
    assert code == ExitCode.OK and "gnss_delay" in out and err == ""
