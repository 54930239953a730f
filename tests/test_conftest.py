"""The CI contract of tests/conftest.py: with CI=true a missing real-log folder fails the run, it never skips."""

import os
import subprocess
import sys

from conftest import REPO


def _pytest(tmp_path, ci):
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update(EKF_AUDITOR_REAL_LOGS=str(tmp_path / "absent"), PYTHONPATH=str(REPO), **({"CI": "true"} if ci else {}))
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(REPO / "tests" / "commands" / "test_cli.py"), "-k", "test_check_prints_table_and_findings"],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=120)


def test_missing_real_logs_fail_under_ci(tmp_path):
    r = _pytest(tmp_path, ci=True)
    assert r.returncode == 1 and "real-log folder" in r.stdout + r.stderr


def test_missing_real_logs_skip_outside_ci(tmp_path):
    r = _pytest(tmp_path, ci=False)
    assert r.returncode == 0 and "1 skipped" in r.stdout


def test_chromium_paths_name_a_browser_and_its_driver():
    from conftest import chromium_paths

    browser, driver = chromium_paths()       # skips without them (fails under CI=true)
    out = [subprocess.run([p, "--version"], capture_output=True, text=True, timeout=60).stdout for p in (browser, driver)]
    assert "Chromium" in out[0] and "ChromeDriver" in out[1]
    assert out[0].split()[1].split(".")[0] == out[1].split()[1].split(".")[0]     # same major version
