"""The work a Dask worker does for one log: a pure function of the path, plain data out.

:func:`audit_one` opens the log, audits it and works out the vehicle identity next to the audit
(both need the :class:`parsers.FlightLog`, which never leaves the worker). It returns a dict of
plain Python values: ``flight`` (the identity/metadata row) and ``result`` (``AuditResult.to_dict()``,
exactly the ``check --json`` object). It never raises for a bad log: an unreadable file gives an
``error`` result, an engine exception an ``error`` result naming it. The client turns the dict into
table rows and is the only writer.
"""

from __future__ import annotations

import os
import resource
import time


def _rss_peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: kB


def audit_one(path: str, vehicle_from: str = "auto", config: dict | None = None, report: bool = False) -> dict:
    """Audit the log at ``path``; see the module docstring for the returned dict. ``report``: also
    render the single-log HTML report (it needs the FlightLog) as ``report_html``, when the HTML
    report module is installed."""
    from parsers import LogError, file_sha256, open_log

    from .. import __version__
    from .. import AuditConfig, evaluate
    from ..report.result import AuditResult
    from .identity import airframe, start_utc, vehicle_identity, vehicle_kind

    t0 = time.perf_counter()
    log, failure, evaluation = None, None, None
    try:
        log = open_log(path)
        evaluation = evaluate(log, AuditConfig(**(config or {})))
        result = evaluation.result
    except LogError as exc:
        result, failure = AuditResult.failed(path, str(exc)), "unreadable"
    except Exception as exc:  # noqa: BLE001 - an engine bug on one log must not lose the fleet run
        msg = " ".join(str(exc).split())[:300]
        result, failure = AuditResult.failed(path, f"{path}: audit failed ({type(exc).__name__}: {msg})"), "exception"
    vid, vsrc = vehicle_identity(log, path, vehicle_from)
    try:
        sha = log.sha256 if log is not None else file_sha256(path)
    except OSError:
        sha = None
    when = start_utc(log)
    sev = {"info": 0, "warn": 0, "fail": 0}
    for f in result.findings:
        sev[f.severity] = sev.get(f.severity, 0) + 1
    flight = {
        "sha256": sha, "path": os.path.abspath(path), "size_bytes": _size(path),
        "format": log.format if log else None, "autopilot": log.autopilot if log else None,
        "firmware": log.firmware if log else None, "estimator": log.estimator if log else None,
        "vehicle_type": vehicle_kind(log), "hardware": (log.metadata.get("ver_hw") or None) if log else None,
        "vehicle_id": vid, "vehicle_id_source": vsrc, "airframe": airframe(log),
        "start_utc": when, "start_utc_source": "gps" if when else None,
        "duration_s": log.duration_s if log else None,
        "in_air_s": sum(b - a for a, b in log.in_air) * 1e-6 if log else None,
        "status": result.status, "findings_fail": sev["fail"], "findings_warn": sev["warn"],
        "findings_info": sev["info"], "sensors_evaluated": sum(s.evaluated for s in result.sensors),
        "auditor_version": __version__, "schema_version": result.schema_version,
        "error": result.error, "failure": failure,
        "audit_s": time.perf_counter() - t0, "worker_pid": os.getpid(), "worker_peak_rss_mb": _rss_peak_mb(),
    }
    out = {"flight": flight, "result": result.to_dict()}
    if report:
        html = _report_html(log, evaluation or result)
        if html is not None:
            out["report_html"] = html
    return out


def _report_html(log, audited) -> str | None:
    """The HTML report as text (rendered to a worker-local temporary file by the report module)."""
    import tempfile

    try:
        from ..report.html import write_error_report, write_report
    except ImportError:
        return None
    with tempfile.TemporaryDirectory(prefix="ekf-audit-report-") as tmp:
        target = os.path.join(tmp, "report.html")
        try:
            if log is None or not hasattr(audited, "result"):
                write_error_report(getattr(audited, "result", audited), target)
            else:
                write_report(log, audited, target)     # the Evaluation: its plots, no second audit
        except Exception:  # noqa: BLE001 - a report that cannot be drawn must not lose the audit
            return None
        with open(target, encoding="utf-8") as fh:
            return fh.read()


def warm_up() -> int:
    """Import what :func:`audit_one` needs (run on every worker before the first task, so the
    imports are not charged to the first log, nor to its timeout)."""
    import parsers  # noqa: F401
    from .. import AuditConfig, audit  # noqa: F401
    from ..checks import all_checks

    all_checks()
    return os.getpid()


def _size(path: str) -> int | None:
    try:
        return os.path.getsize(path)
    except OSError:
        return None
