"""Checks: small rules with stable codes, each documented like a linter rule.

A check is a class with a ``code`` (``EKF101``), a ``name`` (``nis-overconfident``), a docstring
in sections (*What it detects*, *Why it matters*, *Example*, *Fix*) and a ``run`` method.
Stream checks get a :class:`StreamContext` (one sensor of one EKF instance); log checks get a
:class:`LogContext`. Both return a list of :class:`Finding`. ``docs/rules.md`` is generated from
the docstrings (``python -m auditor.checks`` prints it), and a test keeps it in sync.

Code families: ``LOG0xx`` data quality and what the log cannot tell, ``EKF1xx`` NIS consistency,
``EKF2xx`` whiteness, ``EKF3xx`` bias, ``EKF4xx`` gating and rejected fixes, ``EKF5xx`` timing
and geometry (delays, lever arms), ``EKF6xx`` NEES against ground truth, ``EKF7xx`` EKF instance
selection (lane switches).
"""

from __future__ import annotations

import inspect
from typing import ClassVar

from ..report.result import SEVERITIES, Finding, Fix  # noqa: F401  (the checks' vocabulary)


class Check:
    """Base class; subclasses set ``code``, ``name``, ``scope`` and implement ``run``."""

    code: ClassVar[str] = ""
    name: ClassVar[str] = ""
    scope: ClassVar[str] = "stream"   # "stream" or "log"

    def run(self, ctx) -> list[Finding]:  # pragma: no cover - interface
        raise NotImplementedError

    def finding(self, severity: str, message: str, *, sensor=None, instance=None, t_start=None,
                t_end=None, spans=None, fix: Fix | None = None) -> Finding:
        return Finding(code=self.code, name=self.name, severity=severity, sensor=sensor,
                       instance=instance, t_start=t_start, t_end=t_end, message=message,
                       spans=spans or [], fix=fix)


REGISTRY: dict[str, type[Check]] = {}


def register(cls: type[Check]) -> type[Check]:
    """Class decorator adding a check to the registry; codes are unique and never reused."""
    if not cls.code or cls.code in REGISTRY:
        raise ValueError(f"check code {cls.code!r} missing or already registered")
    REGISTRY[cls.code] = cls
    return cls


def all_checks() -> list[Check]:
    _load_builtin()
    return [REGISTRY[c]() for c in sorted(REGISTRY)]


def _load_builtin() -> None:
    # importing the modules registers their checks
    from . import consistency, data_quality, diagnostics, ratios_only, selection  # noqa: F401


def rules_markdown() -> str:
    """The rule documentation, generated from the checks' docstrings."""
    _load_builtin()
    lines = ["# Rules", "", "Generated from the checks' docstrings by `python -m auditor.checks`; "
             "do not edit by hand.", "", "| code | name | scope |", "|---|---|---|"]
    for code in sorted(REGISTRY):
        cls = REGISTRY[code]
        lines.append(f"| [{code}](#{code.lower()}-{cls.name}) | `{cls.name}` | {cls.scope} |")
    for code in sorted(REGISTRY):
        cls = REGISTRY[code]
        lines += ["", f"## {code} {cls.name}", "", inspect.cleandoc(cls.__doc__ or "").strip()]
    return "\n".join(lines) + "\n"


def explain(code: str) -> str | None:
    _load_builtin()
    cls = REGISTRY.get(code.upper())
    if cls is None:
        for c in REGISTRY.values():
            if c.name == code:
                cls = c
    if cls is None:
        return None
    return f"{cls.code} {cls.name}\n\n" + inspect.cleandoc(cls.__doc__ or "")
