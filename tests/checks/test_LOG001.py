"""LOG001 nothing-evaluated, and what is not evaluated says why (too few samples, never flew)."""

from __future__ import annotations

import numpy as np

from auditor import AuditConfig, audit

from synthetic_streams import synthetic_log as _log
from synthetic_streams import synthetic_stream as _stream


def test_few_samples_and_ground_time_are_not_evaluated():
    rng = np.random.default_rng(4)
    short = _stream(rng, 12, 1, 1.0, "baro_hgt")
    report = audit(_log([short])).to_dict()
    assert report["sensors"][0]["verdict"] == "not_evaluated"
    assert "only 12 in-air samples" in report["sensors"][0]["reason"]
    ground = audit(_log([_stream(rng, 500, 1, 9.0, "baro_hgt")], in_air=[])).to_dict()
    assert ground["sensors"][0]["verdict"] == "not_evaluated"
    assert "never left the ground" in ground["sensors"][0]["reason"]
    assert any(f["code"] == "LOG001" for f in ground["findings"])
    assert audit(_log([_stream(rng, 500, 1, 9.0, "baro_hgt")], in_air=[]),
                 AuditConfig(include_ground=True)).to_dict()["sensors"][0]["verdict"] == "overconfident"
