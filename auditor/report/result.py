"""The typed result of one audit: what every renderer reads.

``AuditResult`` is the single output of the engine. The terminal table, the JSON file, the rerun
timeline, the web page, the HTML report and the fleet's Parquet tables all render it; none of them
re-derives a number. ``to_dict()`` gives the JSON form (``check --json``, schema
``SCHEMA_VERSION``), ``AuditResult.from_dict`` reads it back (the web server and the fleet keep
results as JSON and Parquet).

A sensor record's core fields are typed attributes; the evidence a check attaches to a stream
(``whiteness``, ``bias``, ``drift``, ``motion``, ``glitches``, ``delay`` ...) is kept in
``SensorRecord.evidence`` by the check's own key and serialised after the core fields, so a new
check family adds evidence without a schema change here.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

SCHEMA_VERSION = 1

Verdict = Literal["consistent", "overconfident", "underconfident", "not_evaluated"]
Status = Literal["pass", "warn", "fail", "error"]
Severity = Literal["info", "warn", "fail"]
SEVERITIES: tuple[str, ...] = ("info", "warn", "fail")


@dataclass
class Fix:
    """Repair advice: the real parameter, its value in the log, and a suggested value."""

    param: str | None
    current: float | None
    suggested: float | None
    why: str
    # set by auditor.advice: the parameter as documented, and what happened to the raw estimate
    unit: str | None = None
    documented_range: list[float | None] | None = None     # [min, max]; None where undocumented
    clamped: bool = False                                   # moved into the range or up to the receiver floor
    note: str | None = None                                 # why the value differs, is withheld, or is SITL-only
    real_vehicle: bool = True                               # False on a simulated (SITL) flight


@dataclass
class Finding:
    """One rule's conclusion about one stream (``sensor``/``instance``) or the whole log."""

    code: str
    severity: str                 # info | warn | fail
    sensor: str | None
    instance: int | None
    t_start: float | None         # seconds on the log clock (time_us / 1e6)
    t_end: float | None
    message: str
    name: str = ""
    spans: list[list[float]] = field(default_factory=list)  # [[t_start, t_end], ...]
    fix: Fix | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Finding":
        fix = d.get("fix")
        return cls(**{**d, "fix": Fix(**fix) if fix else None})


@dataclass
class LogInfo:
    """What the log is: file, format, autopilot, firmware, vehicle."""

    path: str
    format: str | None = None
    autopilot: str | None = None
    firmware: str | None = None
    vehicle: str | None = None
    estimator: str | None = None
    duration_s: float | None = None
    start_s: float | None = None
    sha256: str | None = None


@dataclass
class InAir:
    intervals_s: list[list[float]]
    source: str


@dataclass
class SensorRecord:
    """One sensor as seen by one EKF instance: the windowed NIS test and its verdict.

    ``effect`` is the median NIS over the median of chi2(dof): a robust estimate of the factor by
    which S is too small (> 1) or too large (< 1). ``nis_ratio`` is the plain mean NIS / dof.
    """

    sensor: str
    instance: int
    primary: bool
    dim: int
    dof: int
    samples: int
    logged_samples: int
    rate_hz: float | None
    nis_mean: float | None
    nis_ratio: float | None
    nis_band: list[float] | None
    window: int | None
    windows: int
    windows_high: int
    windows_low: int
    effect: float | None
    p_high: float | None
    p_low: float | None
    verdict: str
    reason: str | None
    rejected: dict[str, Any]
    nis_kind: str
    source: str
    gate: float | None
    gate_param: str | None
    noise_param: str | None
    delay_param: str | None
    units: str
    axes: list[str]
    notes: list[str]
    diagnoses: list[str]
    evidence: dict[str, Any] = field(default_factory=dict)   # per-check evidence, by check key

    @property
    def evaluated(self) -> bool:
        return self.verdict != "not_evaluated"

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "evidence"}
        d.update(self.evidence)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SensorRecord":
        core = {f.name for f in fields(cls)} - {"evidence"}
        return cls(**{k: v for k, v in d.items() if k in core},
                   evidence={k: v for k, v in d.items() if k not in core})


@dataclass
class Recommendation:
    """One value per parameter, merged from the findings' fixes (``sources``: which findings)."""

    param: str
    current: float | None
    suggested: float
    why: str
    sources: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)     # the fixes' advice notes (auditor.advice)
    real_vehicle: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {"param": self.param, "current": self.current, "suggested": self.suggested,
                "why": self.why, "from": self.sources, "notes": self.notes, "real_vehicle": self.real_vehicle}

    @classmethod
    def from_dict(cls, d: dict) -> "Recommendation":
        return cls(param=d["param"], current=d.get("current"), suggested=d["suggested"],
                   why=d.get("why", ""), sources=d.get("from", []), notes=d.get("notes", []),
                   real_vehicle=d.get("real_vehicle", True))


@dataclass
class AuditResult:
    """The whole audit of one log (or, with ``status == "error"``, why it could not be read)."""

    log: LogInfo
    status: str
    sensors: list[SensorRecord] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    recommendations: list[Recommendation] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    config: dict[str, Any] | None = None
    in_air: InAir | None = None
    instances: list[int] = field(default_factory=list)
    nees: dict[str, Any] | None = None      # None when the log carries no ground truth
    error: str | None = None                # the one-line error of an unreadable log
    schema_version: int = SCHEMA_VERSION
    # primary-instance selection and lane switches (EKF7xx); None when the log holds no selection
    selection: dict[str, Any] | None = None

    @classmethod
    def failed(cls, path: str, message: str) -> "AuditResult":
        """The result of a log that could not be read."""
        return cls(log=LogInfo(path=path), status="error", error=message)

    def sensor(self, sensor: str, instance: int = 0) -> SensorRecord | None:
        return next((s for s in self.sensors if s.sensor == sensor and s.instance == instance), None)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``check --json``); key order is part of the format."""
        if self.status == "error":
            return {"schema_version": self.schema_version, "log": {"path": self.log.path}, "status": "error",
                    "error": self.error, "sensors": [], "findings": [], "recommendations": [], "warnings": []}
        return {
            "schema_version": self.schema_version,
            "log": asdict(self.log),
            "status": self.status,
            "config": self.config,
            "in_air": asdict(self.in_air) if self.in_air else None,
            "instances": self.instances,
            "sensors": [s.to_dict() for s in self.sensors],
            "nees": self.nees,
            "findings": [f.to_dict() for f in self.findings],
            "recommendations": [r.to_dict() for r in self.recommendations],
            "warnings": self.warnings,
            **({"selection": self.selection} if self.selection is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "AuditResult":
        if d.get("status") == "error":
            return cls.failed(d.get("log", {}).get("path", ""), d.get("error") or "")
        return cls(
            schema_version=d.get("schema_version", SCHEMA_VERSION),
            log=LogInfo(**d["log"]), status=d["status"], config=d.get("config"),
            in_air=InAir(**d["in_air"]) if d.get("in_air") else None,
            instances=list(d.get("instances", [])),
            sensors=[SensorRecord.from_dict(s) for s in d.get("sensors", [])],
            nees=d.get("nees"),
            findings=[Finding.from_dict(f) for f in d.get("findings", [])],
            recommendations=[Recommendation.from_dict(r) for r in d.get("recommendations", [])],
            warnings=list(d.get("warnings", [])),
            selection=d.get("selection"),
        )

    def to_json(self, *, indent: int | None = 2) -> str:
        return to_json(self, indent=indent)


def _strict(obj):
    """Strict JSON: NaN and infinities become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def to_json(results: "AuditResult | list[AuditResult] | dict | list", *, indent: int | None = 2) -> str:
    """JSON text of one result or a list of them (also accepts their dict forms)."""
    def plain(r):
        return r.to_dict() if isinstance(r, AuditResult) else r
    data = [plain(r) for r in results] if isinstance(results, list) else plain(results)
    return json.dumps(_strict(data), indent=indent, allow_nan=False)
