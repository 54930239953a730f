"""Shared test helpers: the one place that finds the real logs and the browser.

The real logs are in ``$EKF_AUDITOR_REAL_LOGS``, else ``../shared/real_logs`` next to the repository.
Outside CI a missing log or browser skips the tests that need it, saying so; with ``CI=true`` it fails
the run instead: a CI that silently skips what it cannot find proves nothing.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or REPO.parent / "shared" / "real_logs")
IN_CI = os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def pytest_sessionstart(session):
    if IN_CI and not REAL_LOGS.is_dir():
        pytest.exit(f"CI=true but the real-log folder {REAL_LOGS} does not exist (set EKF_AUDITOR_REAL_LOGS)",
                    returncode=pytest.ExitCode.TESTS_FAILED)


def missing(what: str):
    """Skip the test for lack of ``what``, or fail it under CI=true."""
    if IN_CI:
        pytest.fail(f"CI=true and {what}", pytrace=False)
    pytest.skip(what)


def real_log_path(name: str) -> Path:
    path = REAL_LOGS / name
    if not path.exists():
        missing(f"real log {name} not found in {REAL_LOGS} (set EKF_AUDITOR_REAL_LOGS to the shared/real_logs "
                "folder)")
    return path


def real_logs(suffixes: tuple[str, ...]) -> list[str]:
    """Names of the shared real logs with these suffixes (case-insensitive); [] when absent (CI fails earlier)."""
    if not REAL_LOGS.is_dir():
        return []
    return sorted(p.name for p in REAL_LOGS.iterdir() if p.suffix.lower() in suffixes)


def chromium_paths() -> tuple[str, str]:
    """(browser binary, chromedriver) for selenium: Debian's /usr/bin/chromium and /usr/bin/chromedriver, else
    whatever is on PATH; skips the test when either is missing (fails it under CI=true)."""
    browser = next((p for p in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser"))
                    if p and os.access(p, os.X_OK)), None)
    driver = next((p for p in ("/usr/bin/chromedriver", shutil.which("chromedriver")) if p and os.access(p, os.X_OK)),
                  None)
    if not (browser and driver):
        missing(f"no {'chromium' if not browser else 'chromedriver'} found (Debian: apt-get install chromium "
                "chromium-driver)")
    return browser, driver


@pytest.fixture(scope="session")
def logs():
    """``logs(name)``: the shared real log ``name`` through ``open_log``, opened once per session."""
    from parsers import open_log
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = open_log(real_log_path(name))
        return cache[name]
    return get


# known-fault logs for the rule tests (tests/checks/): the simulator's scenarios, simulated once per session
SIM_DURATION = 150.0


@pytest.fixture(scope="session")
def audited(tmp_path_factory):
    """``audited(scenario, fmt="ulog", rate="full", seed=21, duration=150, **knobs)`` ->
    ``(report dict, truth label, FlightLog)`` of a simulated flight with that injected fault."""
    from auditor import audit
    from auditor.sim import simulate
    from parsers import open_log

    folder = tmp_path_factory.mktemp("rules")
    cache: dict = {}

    def get(scenario, fmt="ulog", rate="full", seed=21, duration=SIM_DURATION, **knobs):
        key = (scenario, fmt, rate, seed, duration, tuple(sorted(knobs.items())))
        if key not in cache:
            ext = "ulg" if fmt == "ulog" else "bin"
            name = f"{scenario}_{fmt}_{rate}_{seed}_{duration:g}_" + "_".join(f"{k}{v}" for k, v in sorted(knobs.items()))
            path = folder / f"{name}.{ext}"
            label = simulate(scenario, str(path), fmt=fmt, rate=rate, duration=duration, seed=seed, **knobs)
            log = open_log(path)
            cache[key] = (audit(log).to_dict(), label, log)
        return cache[key]
    return get



def fuzz_module():
    """benchmarks/fuzz.py as a module (the mutation harness, and its format walkers)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("ekf_fuzz", REPO / "benchmarks" / "fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod          # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def ulog_messages(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, type, size) of a ULog's messages by a naive sequential walk: a reference independent
    of the reader (the fuzz harness's walker)."""
    return fuzz_module().ulog_messages(raw, limit=10**9)
