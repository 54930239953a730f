"""The false-alarm baseline: simulated healthy flights get no diagnosis from any rule."""

from __future__ import annotations

import pytest

from known_faults import diag_findings


@pytest.mark.parametrize("fmt,seed", [("ulog", 21), ("ulog", 22), ("dataflash", 21)])
def test_healthy_flight_is_quiet(audited, fmt, seed):
    report, label, _ = audited("healthy", fmt=fmt, seed=seed)
    for s in report["sensors"]:
        if s["verdict"] == "not_evaluated":
            continue
        assert s["diagnoses"] == [], (s["sensor"], s["diagnoses"], s.get("whiteness"), s.get("motion"))
        assert s["whiteness"]["white"] and not s["bias"]["biased"]
    assert diag_findings(report) == []
    assert report["sensors"] and all("rejected" in s and isinstance(s["rejected"], dict) for s in report["sensors"])
