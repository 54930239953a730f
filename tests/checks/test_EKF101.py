"""EKF101 nis-overconfident: S under-claimed (R too small), with the noise fix."""

from __future__ import annotations

import pytest

from synthetic_streams import verdict_of as _verdict


def test_s_underclaimed_9x_is_overconfident_with_fix():
    report, rec = _verdict(9.0)
    assert rec["verdict"] == "overconfident"
    assert rec["nis_ratio"] == pytest.approx(9.0, rel=0.1)
    f = [f for f in report["findings"] if f["code"] == "EKF101"][0]
    assert f["severity"] == "fail" and f["sensor"] == "gnss_pos" and f["spans"]
    assert f["fix"]["param"] == "EKF2_GPS_P_NOISE" and f["fix"]["current"] == 0.5
    assert f["fix"]["suggested"] == pytest.approx(1.5, rel=0.1)   # 0.5 * sqrt(9)
    assert report["status"] == "fail"
