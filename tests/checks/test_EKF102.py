"""EKF102 nis-underconfident: S over-claimed (R too large)."""

from __future__ import annotations

import pytest

from synthetic_streams import verdict_of as _verdict


def test_s_overclaimed_9x_is_underconfident():
    report, rec = _verdict(1 / 9)
    assert rec["verdict"] == "underconfident"
    assert rec["nis_ratio"] == pytest.approx(1 / 9, rel=0.1)
    assert [f for f in report["findings"] if f["code"] == "EKF102"]


def test_s_overclaimed_a_million_times_keeps_its_effect():
    # the SITL telemetry log's baro ratios: NIS ~1e-6, which 4-decimal rounding turned into effect 0 and
    # "S too large by 1000000000.00x"; the injected factor is the expected value
    report, rec = _verdict(1e-6)
    assert rec["verdict"] == "underconfident"
    assert rec["effect"] == pytest.approx(1e-6, rel=0.15)
    assert rec["nis_mean"] == pytest.approx(2e-6, rel=0.15)
    msg = next(f["message"] for f in report["findings"] if f["code"] == "EKF102")
    factor = float(msg.split("S too large by ")[1].split("x")[0])
    assert factor == pytest.approx(1e6, rel=0.15)
