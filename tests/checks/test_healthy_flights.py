"""The false-alarm baseline: simulated healthy flights get no diagnosis from any rule."""

from __future__ import annotations

import pytest

from known_faults import diag_findings


@pytest.mark.parametrize("fmt,seed,duration", [("ulog", 21, 150), ("ulog", 22, 150), ("dataflash", 21, 150),
                                                ("dataflash", 22, 300)])
def test_healthy_flight_is_quiet(audited, fmt, seed, duration):
    """A longer DataFlash flight too: the rules whose spread shrinks with time (the antenna offset,
    the delays) meet their biases there first."""
    report, label, _ = audited("healthy", fmt=fmt, seed=seed, duration=duration)
    for s in report["sensors"]:
        if s["verdict"] == "not_evaluated":
            continue
        assert s["diagnoses"] == [], (s["sensor"], s["diagnoses"], s.get("whiteness"), s.get("motion"))
        assert s["whiteness"]["white"] and not s["bias"]["biased"]
    assert diag_findings(report) == []
    assert report["sensors"] and all("rejected" in s and isinstance(s["rejected"], dict) for s in report["sensors"])
