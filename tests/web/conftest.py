"""Fixtures for the web tests: a real ``ekf-audit serve`` on 127.0.0.1, headless Chromium, and a
crafted log whose strings hold HTML.

The browser comes from ``tests/conftest.py``'s ``chromium_paths()`` (with ``CI=true`` a missing
Chromium or chromedriver fails the run instead of skipping it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import chromium_paths   # tests/conftest.py: skips without a browser, fails under CI=true

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "sample_logs"
ARTIFACTS = REPO / "tests" / "artifacts"
MAX_UPLOAD_MB = 8
#: the injected strings of the crafted log (see ``crafted_log``)
XSS_SCENARIO = '<script>window.__xss=1</script><img src=x onerror="window.__xss=2">'
XSS_NAME = '<img src=x onerror="window.__xss=3">flight.ulg'


class Server:
    """``python -m auditor serve --port 0`` in a private TMPDIR; the first stdout line is its URL."""

    def __init__(self, tmp: Path, *args: str):
        self.tmp = tmp
        env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(tmp)}
        self.proc = subprocess.Popen([sys.executable, "-m", "auditor", "serve", "--port", "0", *args],
                                     cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.url = self.proc.stdout.readline().strip()
        if not self.url.startswith("http://127.0.0.1:"):
            self.stop()
            raise RuntimeError(f"serve printed {self.url!r}: {self.proc.stderr.read()}")
        deadline = time.monotonic() + 60
        while True:   # the URL is printed before uvicorn accepts: wait for the page
            try:
                urllib.request.urlopen(self.url, timeout=5).read()
                break
            except OSError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.stop()
                    raise RuntimeError("the server did not answer")
                time.sleep(0.1)

    @property
    def data_dir(self) -> Path:
        dirs = list(self.tmp.glob("ekf-audit-serve-*"))
        assert len(dirs) == 1, dirs
        return dirs[0]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("serve"), "--workers", "2", "--max-upload-mb", str(MAX_UPLOAD_MB))
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def crafted_log(tmp_path_factory) -> Path:
    """A simulated PX4 flight (the project's own ULog writer) whose console message holds HTML."""
    from auditor.sim.run import run_scenario
    from auditor.sim.ulog_writer import write_ulog

    path = tmp_path_factory.mktemp("crafted") / XSS_NAME
    res = run_scenario("overconfident", "px4", duration=60, seed=1)
    write_ulog(res, str(path), "full", {"scenario": XSS_SCENARIO, "seed": 1})
    return path


def cli_json(path: Path) -> dict:
    """The CLI's own ``check --json -`` object for a log (the reference for the API)."""
    out = subprocess.run([sys.executable, "-m", "auditor", "check", str(path), "--json", "-", "-q"], cwd=str(REPO),
                         env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=120)
    return json.loads(out.stdout)


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = chromium_paths()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--window-size=1400,1000", f"--user-data-dir={tmp_path / 'profile'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    d = webdriver.Chrome(service=Service(driver), options=opts)
    d.set_page_load_timeout(60)
    yield d
    d.quit()
