"""Entity paths and report look-ups shared by the recording and its blueprint.

Kept free of rerun imports so tests and callers can name paths without loading the SDK.
"""

from __future__ import annotations

import re

#: The one timeline of a recording: flight time on the log's own clock (``time_us``), as a
#: rerun duration, so the viewer shows seconds since the autopilot booted.
TIMELINE = "time"

FINDINGS = "/findings"
PHASES = "/phases"
MOTION = "/motion"
SUMMARY = "/report/summary"

#: Report severities → rerun TextLog levels.
LEVELS = {"info": "INFO", "warn": "WARN", "warning": "WARN", "fail": "ERROR", "error": "ERROR"}
SEVERITY_RANK = {"fail": 3, "error": 3, "warn": 2, "warning": 2, "info": 1}

#: Verdicts that make a sensor "flagged" (shown first in the blueprint).
FLAG_VERDICTS = ("overconfident", "underconfident")

#: Fallback NIS window (samples) when the report does not say which it used.
DEFAULT_WINDOW = 50

_UNSAFE = re.compile(r"[^A-Za-z0-9_\-.]")


def part(name: object) -> str:
    """One entity-path part from a name that came from a log (axis labels, sensor names)."""
    text = _UNSAFE.sub("_", str(name)) or "_"
    return text


def stream_path(instance: int, sensor: str) -> str:
    """``/ekf<instance>/<sensor>``, the root of everything logged for one stream."""
    return f"/ekf{int(instance)}/{part(sensor)}"


def innovation_path(instance: int, sensor: str, axis: str) -> str:
    return f"{stream_path(instance, sensor)}/innovation/{part(axis)}"


def sigma_path(instance: int, sensor: str, axis: str) -> str:
    return f"{stream_path(instance, sensor)}/sigma/{part(axis)}"


def nis_path(instance: int, sensor: str, what: str = "sample") -> str:
    """``…/nis/sample`` (per-sample NIS), ``…/nis/window_mean`` or ``…/nis/band``."""
    return f"{stream_path(instance, sensor)}/nis/{what}"


def test_ratio_path(instance: int, sensor: str, column: str) -> str:
    """``…/test_ratio/<axis|max|pooled>``, and ``…/test_ratio/gate`` for the line at 1."""
    return f"{stream_path(instance, sensor)}/test_ratio/{part(column)}"


def rejected_path(instance: int, sensor: str) -> str:
    return f"{stream_path(instance, sensor)}/rejected"


def finding_path(finding: dict) -> str:
    """``/findings/ekf<i>/<sensor>`` for a sensor's finding, ``/findings/log`` otherwise."""
    sensor, instance = finding.get("sensor"), finding.get("instance")
    if sensor and instance is not None:
        try:
            return f"{FINDINGS}{stream_path(int(instance), str(sensor))}"
        except (TypeError, ValueError):
            pass
    if sensor:
        return f"{FINDINGS}/{part(sensor)}"
    return f"{FINDINGS}/log"


def report_sensors(report: dict | None) -> dict[tuple[int, str], dict]:
    """The report's per-sensor entries keyed by ``(instance, sensor)``; tolerant of gaps."""
    out: dict[tuple[int, str], dict] = {}
    if not isinstance(report, dict):
        return out
    for entry in report.get("sensors") or []:
        if not isinstance(entry, dict) or not entry.get("sensor"):
            continue
        try:
            instance = int(entry.get("instance") or 0)
        except (TypeError, ValueError):
            continue
        out[(instance, str(entry["sensor"]))] = entry
    return out


def report_findings(report: dict | None) -> list[dict]:
    if not isinstance(report, dict):
        return []
    return [f for f in (report.get("findings") or []) if isinstance(f, dict)]


def is_flagged(entry: dict | None) -> bool:
    """A sensor is flagged when its verdict is over/underconfident or it has diagnoses."""
    if not entry:
        return False
    return entry.get("verdict") in FLAG_VERDICTS or bool(entry.get("diagnoses"))


def diagnoses_of(entry: dict | None) -> list[str]:
    """The report's diagnoses as short names (entries may be strings or dicts with a code/name)."""
    out = []
    for d in (entry or {}).get("diagnoses") or []:
        if isinstance(d, dict):
            d = d.get("name") or d.get("code") or ""
        if d:
            out.append(str(d))
    return out


def window_of(entry: dict | None) -> int:
    """The NIS window (samples) the report used for this sensor, else :data:`DEFAULT_WINDOW`."""
    try:
        window = int((entry or {}).get("window") or 0)
    except (TypeError, ValueError):
        window = 0
    return window if window > 0 else DEFAULT_WINDOW
