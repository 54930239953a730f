"""The registry and the rule docs: every code documented, docs/rules.md in sync, thresholds quoted."""

from __future__ import annotations

import re
from pathlib import Path

from auditor.checks import REGISTRY, all_checks, all_evidence, explain, rules_markdown
from auditor.checks.common import DIAGNOSES
from auditor.checks.thresholds import MIN_DELAY_S, QUOTED

RULES_MD = Path(__file__).resolve().parents[2] / "docs" / "rules.md"
SECTIONS = ("What it detects", "Why it matters", "Example", "Fix")


def test_rules_md_is_generated_from_the_docstrings():
    assert RULES_MD.read_text(encoding="utf-8") == rules_markdown(), "run `python -m auditor.checks`"


def test_every_code_has_its_section_and_table_row():
    text = RULES_MD.read_text(encoding="utf-8")
    codes = re.findall(r"^## ([A-Z]{3}\d{3}) ", text, flags=re.M)
    assert codes == sorted(REGISTRY)
    assert {"LOG001", "LOG002", "LOG003", "LOG004", "EKF101", "EKF102", "EKF103", "EKF201", "EKF301", "EKF302",
            "EKF303", "EKF304", "EKF401", "EKF402", "EKF501", "EKF502", "EKF601", "EKF901"} <= set(codes)
    for code, cls in REGISTRY.items():
        assert f"| [{code}](#{code.lower()}-{cls.name}) | `{cls.name}` | {cls.scope} |" in text
        doc = cls.__doc__
        positions = [doc.index(f"{s}\n") for s in SECTIONS]       # each a section heading, in this order
        assert positions == sorted(positions), code
        assert explain(code).startswith(f"{code} {cls.name}") and explain(cls.name) == explain(code)


def test_docstrings_quote_the_threshold_table():
    for cls in REGISTRY.values():
        assert "${" not in cls.__doc__, cls.code                 # every placeholder filled
    assert f"|delay| >= {1000 * MIN_DELAY_S:g} ms" in REGISTRY["EKF501"].__doc__
    assert "|delay| >= 40 ms" in REGISTRY["EKF501"].__doc__       # the threshold the code uses
    assert f"at least {QUOTED['MIN_EFFECT']}" in REGISTRY["EKF101"].__doc__


def test_every_check_declares_known_evidence():
    known = {e.name for e in all_evidence()} | {"nees", "selection"}   # the engine's own evidence
    for check in all_checks():
        assert set(check.needs) <= known, (check.code, check.needs)
        assert check.scope in ("stream", "log", "post")


def test_diagnosis_vocabulary():
    assert DIAGNOSES == ("overconfident", "underconfident", "biased", "drifting", "non_white", "time_delay", "glitches")
