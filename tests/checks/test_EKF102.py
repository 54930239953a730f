"""EKF102 nis-underconfident: S over-claimed (R too large)."""

from __future__ import annotations

import pytest

from synthetic_streams import verdict_of as _verdict


def test_s_overclaimed_9x_is_underconfident():
    report, rec = _verdict(1 / 9)
    assert rec["verdict"] == "underconfident"
    assert rec["nis_ratio"] == pytest.approx(1 / 9, rel=0.1)
    assert [f for f in report["findings"] if f["code"] == "EKF102"]
