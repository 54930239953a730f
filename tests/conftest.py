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
