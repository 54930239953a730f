"""Checks: small rules with stable codes, each documented like a linter rule.

A check is a class with a ``code`` (``EKF101``), a ``name`` (``nis-overconfident``), a ``scope``
(``stream`` or ``log``), the evidence it reads (``needs``), a docstring in sections (*What it
detects*, *Why it matters*, *Example*, *Fix*) and a ``run`` method. Stream checks get an
:class:`~auditor.engine.StreamContext` (one sensor of one EKF instance), log checks a
:class:`~auditor.engine.LogContext`; both return a list of :class:`Finding` and write their
evidence into the sensor record (``rec.evidence[key]``, ``rec.diagnoses``).

Evidence shared by several checks (delay, glitches, heading bias, the used rows ...) is declared
with :func:`.base.evidence` next to the code computing it; the engine computes it once per stream, when
first asked. Thresholds are in :mod:`.thresholds`; docstrings quote them as ``${NAME}``.
``docs/rules.md`` is generated from the docstrings (``python -m auditor.checks``), and a test
keeps it in sync.

Code families, one module each: ``LOG0xx`` :mod:`.data_quality` (what the log cannot tell),
``EKF1xx`` :mod:`.consistency` (NIS), ``EKF2xx`` :mod:`.whiteness`, ``EKF3xx`` :mod:`.bias`
(bias and drift), ``EKF4xx`` :mod:`.gating` (rejected fixes, glitches), ``EKF5xx``
:mod:`.timing` (delays, lever arms), ``EKF6xx`` :mod:`.nees` (NEES against ground truth),
``EKF7xx`` :mod:`.selection` (EKF instance selection, lane switches); streams holding only test
ratios: :mod:`.ratios_only` (``LOG005``, ``EKF403``).
Shared helpers: :mod:`.rows` (the rows the statistics use), :mod:`.common`.
"""

from __future__ import annotations

# importing the family modules registers their checks and evidence
from . import (  # noqa: F401
    bias, consistency, data_quality, gating, heading, height, nees, ratios_only, root_cause, rows, selection,
    timing, whiteness,
)
from ..engine import Evidence
from .base import EVIDENCE, REGISTRY, Check, Finding, Fix, evidence, register  # noqa: F401


def all_checks() -> list[Check]:
    """One instance of every registered check, by code."""
    return [REGISTRY[c]() for c in sorted(REGISTRY)]


def all_evidence() -> list[Evidence]:
    """Every declared evidence, by name."""
    return [EVIDENCE[n] for n in sorted(EVIDENCE)]


def rules_markdown() -> str:
    """The rule documentation, generated from the checks' docstrings."""
    lines = ["# Rules", "", "Generated from the checks' docstrings by `python -m auditor.checks`; "
             "do not edit by hand.", "", "| code | name | scope |", "|---|---|---|"]
    for code in sorted(REGISTRY):
        cls = REGISTRY[code]
        lines.append(f"| [{code}](#{code.lower()}-{cls.name}) | `{cls.name}` | {cls.scope} |")
    for code in sorted(REGISTRY):
        cls = REGISTRY[code]
        lines += ["", f"## {code} {cls.name}", "", (cls.__doc__ or "").strip()]
    return "\n".join(lines) + "\n"


def explain(code: str) -> str | None:
    """A rule's documentation by code (``EKF101``) or name (``nis-overconfident``), else None."""
    cls = REGISTRY.get(code.upper())
    if cls is None:
        for c in REGISTRY.values():
            if c.name == code:
                cls = c
    if cls is None:
        return None
    return f"{cls.code} {cls.name}\n\n" + (cls.__doc__ or "")
