"""ekf-auditor: was the EKF honest?

Library API (the CLI and every report are thin layers over it)::

    from parsers import open_log
    from auditor import audit, evaluate
    result = audit(open_log("flight.ulg"))      # an AuditResult; result.to_dict() is the JSON
    ev = evaluate(open_log("flight.ulg"))       # the same result (ev.result) and the per-stream
                                                # arrays behind it (ev.streams: StreamEvaluation)

:func:`audit_path` opens and audits, turning a bad file into a ``status: error`` result instead
of an exception, which is what batch screening and the web page need.

This module is where the two halves meet: :mod:`auditor.engine` (which knows no check) runs the
rules and evidence registered in :mod:`auditor.checks`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"
__all__ = ["audit", "audit_path", "evaluate", "AuditConfig", "AuditResult", "Evaluation", "StreamEvaluation",
           "__version__"]

if TYPE_CHECKING:
    from parsers.model import FlightLog

    from .engine import AuditConfig, Evaluation, StreamEvaluation
    from .report.result import AuditResult

#: imported on first use: a process that needs one submodule (the fleet client, which writes
#: and reads results but audits nothing; ``--help``) does not load every check (0.2 s)
_LAZY = {"AuditConfig": ".engine", "Evaluation": ".engine", "StreamEvaluation": ".engine",
         "AuditResult": ".report.result"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def evaluate(log: FlightLog, config: AuditConfig | None = None) -> Evaluation:
    """Audit one flight log with every registered check: the typed result and its per-stream arrays."""
    from .checks import all_checks, all_evidence
    from .engine import run

    return run(log, config, all_checks(), all_evidence())


def audit(log: FlightLog, config: AuditConfig | None = None) -> AuditResult:
    """Audit one flight log: the typed result (``.to_dict()`` is the ``check --json`` object)."""
    return evaluate(log, config).result


def audit_path(path, config: AuditConfig | None = None) -> AuditResult:
    """Open and audit one log; a log that cannot be read, or whose audit fails, gives an error
    result with one line, never a raise (batch screening and the web page go on with the next log)."""
    from parsers import LogError, open_log

    from .report.result import AuditResult

    try:
        log = open_log(path)
    except LogError as exc:
        return AuditResult.failed(str(path), str(exc))
    try:
        return audit(log, config)
    except Exception as exc:  # noqa: BLE001 - an audit bug on one log: one line, the others go on
        return AuditResult.failed(str(path), internal_error(str(path), exc))


def internal_error(path: str, exc: Exception) -> str:
    """The one-line message of an audit that raised (an auditor bug, not a bad log)."""
    from parsers.model import printable

    return printable(f"{path}: internal error in the audit ({type(exc).__name__}: {exc}); please report it with this log")
