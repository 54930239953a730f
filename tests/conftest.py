"""Shared test helpers: where the real logs live, and skipping cleanly when they do not."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS", REPO.parent / "shared" / "real_logs"))


def real_log_path(name: str) -> Path:
    path = REAL_LOGS / name
    if not path.exists():
        pytest.skip(f"real log {name} not found in {REAL_LOGS} (set EKF_AUDITOR_REAL_LOGS to the shared/real_logs "
                    "folder)")
    return path


def real_logs(suffixes: tuple[str, ...]) -> list[str]:
    """Names of the shared real logs with these suffixes (case-insensitive); [] when absent."""
    if not REAL_LOGS.is_dir():
        return []
    return sorted(p.name for p in REAL_LOGS.iterdir() if p.suffix.lower() in suffixes)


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
