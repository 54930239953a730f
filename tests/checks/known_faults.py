"""Look-ups in a report dict shared by the rule tests."""

from __future__ import annotations


def sensor(report: dict, name: str, instance: int = 0) -> dict:
    """The sensor record ``name`` of EKF ``instance`` in a report dict."""
    for s in report["sensors"]:
        if s["sensor"] == name and s["instance"] == instance:
            return s
    raise KeyError(name)


def findings(report: dict, code: str, sensor_name: str | None = None) -> list[dict]:
    return [f for f in report["findings"] if f["code"] == code and (sensor_name is None or f["sensor"] == sensor_name)]


#: the diagnostic rule families (whiteness, bias, gating, timing, NEES)
DIAG_CODES = ("EKF2", "EKF3", "EKF4", "EKF5", "EKF6")


def diag_findings(report: dict, severities=("warn", "fail")) -> list[dict]:
    """The diagnostic rules' findings of these severities."""
    return [f for f in report["findings"] if f["code"].startswith(DIAG_CODES) and f["severity"] in severities]
