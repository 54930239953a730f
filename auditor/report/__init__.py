"""Rendering of audit results. ``result`` holds the typed result every renderer reads."""

from .result import (  # noqa: F401
    SCHEMA_VERSION, AuditResult, Finding, Fix, InAir, LogInfo, Recommendation, SensorRecord, to_json,
)
from .terminal import render_terminal  # noqa: F401
