"""The per-audit context the checks run in, with an explicit evidence cache.

*Evidence* is a named intermediate result several checks share (the delay estimate of a stream,
its glitch bursts, the heading bias of an instance, the NEES against truth). Each is declared
once as an :class:`Evidence` (a name, the function computing it, and the evidence *it* needs)
and computed on demand, at most once per audit and stream. A check (or an evidence function)
declares what it reads in ``needs``; asking for anything else raises, so there is no hidden
order between checks: whichever asks first computes, the others reuse.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal

from parsers.model import FlightLog, InnovationStream

from ..report.result import SensorRecord

from .config import AuditConfig
from .evaluation import StreamEvaluation
from .lanes import selection_summary
from .nees import nees_summary


@dataclass(frozen=True)
class Evidence:
    """A named piece of evidence: ``compute(ctx)`` with ``ctx`` restricted to ``needs``.

    ``scope="stream"``: computed per stream from a :class:`StreamContext`; ``scope="log"``: once
    per audit from a :class:`LogContext`.
    """

    name: str
    compute: Callable[[Any], Any]
    needs: tuple[str, ...] = ()
    scope: Literal["stream", "log"] = "stream"
    doc: str = ""


class EvidenceError(RuntimeError):
    """Evidence asked for without being declared, unknown, or depending on itself."""


def _nees(ctx: "LogContext"):
    return nees_summary(ctx.log, ctx.config)


def _selection(ctx: "LogContext"):
    return selection_summary(ctx.log)


#: Evidence the engine itself provides.
ENGINE_EVIDENCE = (Evidence("nees", _nees, scope="log",
                            doc="NEES per state group against the log's ground truth (None without truth)"),
                   Evidence("selection", _selection, scope="log",
                            doc="primary-instance switches with their evidence, whipsaw episodes (None: no selection)"))


class AuditContext:
    """Everything one audit shares: the log, the config, every stream's evaluation, the evidence."""

    def __init__(self, log: FlightLog, config: AuditConfig, evaluations: list[StreamEvaluation],
                 evidence: list[Evidence] | tuple[Evidence, ...] = ()):
        self.log = log
        self.config = config
        self.evaluations = evaluations
        candidates = [e for e in evaluations if e.record.reason is None]
        #: the per-flight alpha split over the evaluated streams (Bonferroni)
        self.stream_alpha = config.family_alpha / max(1, len(candidates))
        self._by_key: dict[tuple[str, int], StreamEvaluation] = {}
        for ev in evaluations:
            self._by_key.setdefault((ev.stream.sensor, ev.stream.instance), ev)
        self._specs: dict[str, Evidence] = {}
        for spec in (*ENGINE_EVIDENCE, *evidence):
            if spec.name in self._specs:
                raise EvidenceError(f"evidence {spec.name!r} declared twice")
            self._specs[spec.name] = spec
        self._cache: dict[tuple[str, int | None], Any] = {}
        self.findings: list = []        # every stream and log rule's findings, for the "post" rules
        self._computing: set[tuple[str, int | None]] = set()

    def check_needs(self, owner: str, needs: tuple[str, ...]) -> None:
        """Raise unless every name in ``needs`` is known evidence (done once, before any check runs)."""
        unknown = [n for n in needs if n not in self._specs]
        if unknown:
            raise EvidenceError(f"{owner} needs unknown evidence {unknown} (known: {sorted(self._specs)})")

    def evaluation_of(self, sensor: str, instance: int) -> StreamEvaluation | None:
        return self._by_key.get((sensor, instance))

    def stream_context(self, ev: StreamEvaluation, needs: tuple[str, ...] = ()) -> "StreamContext":
        return StreamContext(self, frozenset(needs), evaluation=ev)

    def log_context(self, needs: tuple[str, ...] = ()) -> "LogContext":
        return LogContext(self, frozenset(needs))

    def evidence(self, name: str, ev: StreamEvaluation | None = None):
        """The evidence ``name`` (of stream ``ev`` for stream evidence), computed once."""
        spec = self._specs.get(name)
        if spec is None:
            raise EvidenceError(f"unknown evidence {name!r}")
        if spec.scope == "stream" and ev is None:
            raise EvidenceError(f"evidence {name!r} is per stream; ask for it from a stream context")
        key = (name, None if spec.scope == "log" else id(ev))
        if key in self._cache:
            return self._cache[key]
        if key in self._computing:
            raise EvidenceError(f"evidence {name!r} depends on itself")
        self._computing.add(key)
        try:
            ctx = self.log_context(spec.needs) if spec.scope == "log" else self.stream_context(ev, spec.needs)
            value = spec.compute(ctx)
        finally:
            self._computing.discard(key)
        self._cache[key] = value
        return value


@dataclass
class _View:
    """What every context offers: the log, the config, and the evidence it declared."""

    audit: AuditContext
    allowed: frozenset[str] = field(default_factory=frozenset)

    @property
    def log(self) -> FlightLog:
        return self.audit.log

    @property
    def config(self) -> AuditConfig:
        return self.audit.config

    @property
    def stream_alpha(self) -> float:
        """The per-flight alpha split over the evaluated streams (Bonferroni)."""
        return self.audit.stream_alpha

    def _declared(self, name: str) -> None:
        if name not in self.allowed:
            raise EvidenceError(f"evidence {name!r} used without being declared in needs")


@dataclass
class LogContext(_View):
    """What a log check sees: the log, the config, every evaluation, and its declared evidence."""

    @property
    def evaluations(self) -> list[StreamEvaluation]:
        return self.audit.evaluations

    @property
    def findings(self) -> list:
        """The findings of every stream and log rule (filled before the ``post`` rules run)."""
        return self.audit.findings

    def evidence(self, name: str):
        self._declared(name)
        return self.audit.evidence(name)


@dataclass
class StreamContext(_View):
    """What a stream check sees: one stream's evaluation and record, its alpha, its evidence."""

    evaluation: StreamEvaluation = field(kw_only=True)

    @property
    def stream(self) -> InnovationStream:
        return self.evaluation.stream

    @property
    def record(self) -> SensorRecord:
        return self.evaluation.record

    def evidence(self, name: str):
        """Declared evidence of this stream (or of the log, for log-scope evidence)."""
        self._declared(name)
        return self.audit.evidence(name, self.evaluation)

    def peer(self, sensor: str) -> "StreamContext | None":
        """The context of another sensor of the same EKF instance (same declared evidence), or None."""
        ev = self.audit.evaluation_of(sensor, self.stream.instance)
        return None if ev is None else StreamContext(self.audit, self.allowed, evaluation=ev)
