"""ekf-auditor: was the EKF honest?

Library API (the CLI and every report are thin layers over it)::

    from parsers import open_log
    from auditor import audit
    result = audit(open_log("flight.ulg"))      # an AuditResult; result.to_dict() is the JSON

:func:`audit_path` does both and turns a bad file into an ``status: error`` report instead of an
exception, which is what batch screening and the web page need.
"""

from __future__ import annotations

from .audit import AuditConfig, audit
from .report.result import AuditResult

__version__ = "0.1.0"
__all__ = ["audit", "audit_path", "AuditConfig", "AuditResult", "__version__"]


def audit_path(path, config: AuditConfig | None = None) -> AuditResult:
    """Open and audit one log; a log that cannot be read gives an error report, never a raise."""
    from parsers import LogError, open_log

    try:
        return audit(open_log(path), config)
    except LogError as exc:
        return AuditResult.failed(str(path), str(exc))
