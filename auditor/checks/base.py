"""The check registry: the :class:`Check` base class, :func:`register` and :func:`evidence`."""

from __future__ import annotations

import inspect
from string import Template
from typing import Callable, ClassVar

from ..engine import Evidence
from ..report.result import SEVERITIES, Finding, Fix  # noqa: F401  (the checks' vocabulary)
from .thresholds import QUOTED


class Check:
    """Base class; subclasses set ``code``, ``name``, ``scope``, ``needs`` and implement ``run``."""

    code: ClassVar[str] = ""
    name: ClassVar[str] = ""
    scope: ClassVar[str] = "stream"   # "stream", "log", or "post" (a log check after the stream checks)
    needs: ClassVar[tuple[str, ...]] = ()   # the evidence run() asks its context for

    def run(self, ctx) -> list[Finding]:  # pragma: no cover - interface
        raise NotImplementedError

    def finding(self, severity: str, message: str, *, sensor=None, instance=None, t_start=None,
                t_end=None, spans=None, fix: Fix | None = None) -> Finding:
        return Finding(code=self.code, name=self.name, severity=severity, sensor=sensor,
                       instance=instance, t_start=t_start, t_end=t_end, message=message,
                       spans=spans or [], fix=fix)


REGISTRY: dict[str, type[Check]] = {}
EVIDENCE: dict[str, Evidence] = {}


def register(cls: type[Check]) -> type[Check]:
    """Class decorator adding a check to the registry; codes are unique and never reused.

    The docstring's ``${NAME}`` placeholders are filled from :data:`.thresholds.QUOTED`.
    """
    if not cls.code or cls.code in REGISTRY:
        raise ValueError(f"check code {cls.code!r} missing or already registered")
    cls.__doc__ = Template(inspect.cleandoc(cls.__doc__ or "")).substitute(QUOTED)
    REGISTRY[cls.code] = cls
    return cls


def evidence(name: str, *, needs: tuple[str, ...] = (), scope: str = "stream") -> Callable:
    """Decorator declaring ``fn(ctx)`` as the evidence ``name`` (computed once per stream or log)."""
    def declare(fn):
        if name in EVIDENCE:
            raise ValueError(f"evidence {name!r} already declared")
        EVIDENCE[name] = Evidence(name=name, compute=fn, needs=needs, scope=scope,
                                  doc=inspect.cleandoc(fn.__doc__ or "").split("\n\n")[0])
        return fn
    return declare
