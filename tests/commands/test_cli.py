"""The ekf-audit check command as a user runs it."""

import json
import subprocess
import sys

import pytest
from conftest import REPO, real_log_path


def run(*args):
    return subprocess.run([sys.executable, "-m", "auditor", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=300)


def test_check_prints_table_and_findings():
    path = real_log_path("flight-review-rs__ekf_failure.ulg")
    r = run("check", str(path))
    assert r.returncode == 0, r.stderr
    assert "gnss_pos" in r.stdout and "verdict" in r.stdout and "LOG004" in r.stdout


def test_json_to_stdout_is_the_json_alone():
    path = real_log_path("flight-review-rs__ekf_failure.ulg")
    r = run("check", str(path), "--json", "-")
    assert r.returncode == 0
    report = json.loads(r.stdout)
    assert set(report["log"]) >= {"path", "format", "autopilot", "firmware", "vehicle", "duration_s", "sha256"}
    assert report["status"] in ("pass", "warn", "fail")
    rec = report["sensors"][0]
    assert set(rec) >= {"sensor", "instance", "primary", "dim", "samples", "rate_hz", "nis_mean", "nis_band",
                        "windows", "windows_high", "windows_low", "verdict", "reason"}
    for f in report["findings"]:
        assert set(f) >= {"code", "severity", "sensor", "instance", "t_start", "t_end", "message"}


def test_several_logs_one_bad_fails_alone(tmp_path):
    good = real_log_path("flight-review-rs__ekf_failure.ulg")
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    text = tmp_path / "notes.bin"
    text.write_text("not a log")
    out = tmp_path / "report.json"
    r = run("check", str(empty), str(good), str(text), "--json", str(out), "-q")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2 and "empty.ulg: empty file" in lines[0] and "notes.bin" in lines[1]
    assert "Traceback" not in r.stderr
    reports = json.loads(out.read_text())
    assert [x["status"] for x in reports][0] == "error" and reports[2]["status"] == "error"
    assert reports[1]["status"] in ("pass", "warn", "fail") and reports[1]["sensors"]


def test_fail_on_sets_exit_status():
    # sample_logs/README.md: every sensor of sim_healthy is honest (pass); sim_overconfident_gnss has GNSS noise
    # 3x what the filter was told (EKF101, a fail)
    healthy, faulty = REPO / "sample_logs" / "sim_healthy.ulg", REPO / "sample_logs" / "sim_overconfident_gnss.ulg"
    assert run("check", str(healthy), "--fail-on", "warn", "-q").returncode == 0
    assert run("check", str(faulty), "--fail-on", "warn", "-q").returncode == 1
    assert run("check", str(faulty), "--fail-on", "fail", "-q").returncode == 1
    assert run("check", str(faulty), "-q").returncode == 0               # no --fail-on: the audit ran


def test_explain_prints_rule_docs():
    r = run("explain", "EKF101")
    assert r.returncode == 0 and "Why it matters" in r.stdout and "Fix" in r.stdout
    assert run("explain", "NOPE999").returncode == 2


@pytest.mark.parametrize("args, code", [(["check"], 2), (["--help"], 0), (["check", "--help"], 0), ([], 2)])
def test_usage(args, code):
    r = run(*args)
    assert r.returncode == code and "Traceback" not in r.stderr and "usage" in (r.stdout + r.stderr)


def test_an_audit_crash_on_one_log_is_one_line_and_exit_2(tmp_path, monkeypatch):
    """An unexpected exception while auditing one log (a bug the fuzz harness would flag) is not a
    traceback with exit 1 (the --fail-on code): one line naming the file, the other logs audited."""
    import io

    import auditor
    from auditor.cli import main
    real = auditor.evaluate
    bad_log = real_log_path("pyulog__sample_log_small.ulg")

    def evaluate(log, cfg=None):
        if log.path.endswith("pyulog__sample_log_small.ulg"):
            raise ValueError("boom")
        return real(log, cfg)
    monkeypatch.setattr(auditor, "evaluate", evaluate)
    out, err, report = io.StringIO(), io.StringIO(), tmp_path / "r.json"
    code = main(["check", str(bad_log), str(real_log_path("flight-review-rs__ekf_failure.ulg")),
                 "--json", str(report), "-q", "--fail-on", "warn"], out=out, err=err)
    assert code == 2
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    assert len(lines) == 1 and "internal error in the audit (ValueError: boom)" in lines[0]
    assert str(bad_log) in lines[0]
    results = json.loads(report.read_text())
    assert results[0]["status"] == "error" and results[1]["sensors"]


@pytest.mark.parametrize("make", ["runtime", "duckdb"])
def test_ctrl_c_inside_a_duckdb_query_is_an_interrupt(monkeypatch, make):
    """DuckDB turns SIGINT into its own exception (InterruptException, or RuntimeError('Query
    interrupted') where the fleet analysis reads results): exit 130 with one line, no traceback."""
    import io

    import duckdb

    from auditor.cli import main
    from auditor.commands import ExitCode, explain

    def run(args, out=None, err=None):
        if make == "runtime":
            raise RuntimeError("Query interrupted")
        raise duckdb.InterruptException("INTERRUPT Error: Interrupted!")

    monkeypatch.setattr(explain, "run", run)
    err = io.StringIO()
    assert main(["explain", "EKF101"], out=io.StringIO(), err=err) == ExitCode.INTERRUPTED
    assert err.getvalue() == "ekf-audit: interrupted\n"
