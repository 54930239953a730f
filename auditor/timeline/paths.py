"""Entity paths shared by the recording and its blueprint.

Kept free of rerun imports so tests and callers can name paths without loading the SDK.
"""

from __future__ import annotations

import re

from auditor.report.result import Finding, SensorRecord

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

#: NIS window (samples) of the nominal band drawn for a stream the audit did not window.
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


def finding_path(finding: Finding) -> str:
    """``/findings/ekf<i>/<sensor>`` for a sensor's finding, ``/findings/log`` otherwise."""
    if finding.sensor and finding.instance is not None:
        return f"{FINDINGS}{stream_path(finding.instance, finding.sensor)}"
    if finding.sensor:
        return f"{FINDINGS}/{part(finding.sensor)}"
    return f"{FINDINGS}/log"


def is_flagged(record: SensorRecord | None) -> bool:
    """A sensor is flagged when its verdict is over/underconfident or it has diagnoses."""
    if record is None:
        return False
    return record.verdict in FLAG_VERDICTS or bool(record.diagnoses)
