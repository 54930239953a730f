"""The one verdict rule (significance AND effect), used by the NIS and the NEES verdicts alike."""

from __future__ import annotations

from pathlib import Path

import pytest

from auditor import audit
from auditor.engine import AuditConfig, verdict, within_effect
from parsers import open_log

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


@pytest.mark.parametrize("p_high,p_low,effect,expected", [
    (1e-6, 1.0, 2.0, "overconfident"),     # significant and large
    (1e-6, 1.0, 1.4, "consistent"),        # significant but small (< 1.5)
    (0.02, 1.0, 9.0, "consistent"),        # large but not significant at 0.01
    (1.0, 1e-6, 0.5, "underconfident"),    # 0.5 <= 1/1.5
    (1.0, 1e-6, 0.7, "consistent"),        # 0.7 > 1/1.5 = 0.667
    (1e-6, 1e-6, 1.0, "consistent"),       # both sides significant, no effect either way
])
def test_verdict_table(p_high, p_low, effect, expected):
    assert verdict(p_high, p_low, effect, 0.01, 1.5) == expected


def test_boundaries_are_inclusive():
    assert verdict(0.0, 1.0, 1.5, 0.01, 1.5) == "overconfident"
    assert verdict(1.0, 0.0, 1 / 1.5, 0.01, 1.5) == "underconfident"
    assert within_effect(1.5, 1.5) and within_effect(1 / 1.5, 1.5) and not within_effect(1.51, 1.5)


@pytest.fixture(scope="module")
def overconfident():
    return open_log(SAMPLES / "sim_overconfident_gnss.ulg")


def test_min_effect_of_the_config_decides_the_nis_verdict(overconfident):
    """GNSS noise claimed 3x too small (R 9x): effect ~9; a min_effect above it makes it consistent."""
    default = audit(overconfident).sensor("gnss_pos")
    assert default.verdict == "overconfident" and 6 < default.effect < 13
    strict = audit(overconfident, AuditConfig(min_effect=default.effect * 1.01)).sensor("gnss_pos")
    assert strict.effect == default.effect and strict.verdict == "consistent"
    assert not [f for f in audit(overconfident, AuditConfig(min_effect=20.0)).findings if f.code == "EKF101"]


def test_min_effect_of_the_config_decides_the_nees_verdict(overconfident):
    """The NEES verdict follows the same rule and the same min_effect (no hard-coded 1.5)."""
    default = audit(overconfident)
    ratio = default.nees["groups"]["position"]["nees_ratio"]
    assert default.nees["groups"]["position"]["verdict"] == "overconfident" and ratio > 1.5
    assert any(f.code == "EKF601" and f.message.startswith("position") for f in default.findings)
    strict = audit(overconfident, AuditConfig(min_effect=ratio * 1.01))
    assert strict.nees["groups"]["position"]["verdict"] == "consistent"
    assert not any(f.code == "EKF601" and f.message.startswith("position") for f in strict.findings)
