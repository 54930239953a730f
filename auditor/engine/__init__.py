"""The engine: from a :class:`~parsers.model.FlightLog` to a typed :class:`AuditResult`.

Layers, each importing only the ones before it::

    config      AuditConfig, the knobs
    selection   which rows count (in air, finite NIS), segments, per-sample NIS, window length
    verdict     the one verdict rule (significance AND effect size), for NIS and NEES
    evaluation  StreamEvaluation: one stream's used rows, windows, bands and SensorRecord
    nees        NEES against ground truth (the report's ``nees`` block)
    lanes       primary-instance switches and their evidence (the report's ``selection`` block)
    context     AuditContext / StreamContext / LogContext and the explicit Evidence cache
    run         run(log, config, rules, evidence) -> Evaluation (result + per-stream arrays)

The engine knows no check: :func:`auditor.evaluate` passes it the registered checks and their
evidence (``auditor.checks``). Public: the names in ``__all__``.
"""

from __future__ import annotations

from .config import AuditConfig
from .context import AuditContext, Evidence, EvidenceError, LogContext, StreamContext
from .evaluation import StreamEvaluation
from .lanes import lane_switches, selection_summary
from .nees import NEES_GROUPS, NeesSeries, nees_series, nees_summary
from .run import Evaluation, Rule, recommendations, run
from .selection import PSEUDO_MEASUREMENTS, air_samples, interp_columns, segments, stream_nis, window_length
from .verdict import verdict, within_effect

__all__ = [
    "AuditConfig", "AuditContext", "Evaluation", "Evidence", "EvidenceError", "LogContext", "NEES_GROUPS",
    "NeesSeries", "PSEUDO_MEASUREMENTS", "Rule", "StreamContext", "StreamEvaluation", "air_samples", "interp_columns",
    "lane_switches", "nees_series", "nees_summary", "recommendations", "run", "segments", "selection_summary",
    "stream_nis", "verdict",
    "window_length", "within_effect",
]
