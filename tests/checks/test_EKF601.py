"""EKF601 nees-overconfident: the state covariance against ground truth (process noise too small)."""

from __future__ import annotations


def test_q_too_small_nees_sees_it(audited):
    report, _, _ = audited("q_too_small")
    nees = [f for f in report["findings"] if f["code"] == "EKF601"]
    assert nees and nees[0]["fix"]["param"] == "EKF2_ACC_NOISE"
    assert nees[0]["fix"]["suggested"] > nees[0]["fix"]["current"]


def test_healthy_flight_nees_is_consistent(audited):
    report, _, _ = audited("healthy")
    assert report["nees"] and all(g["verdict"] == "consistent" for g in report["nees"]["groups"].values())
    assert not [f for f in report["findings"] if f["code"] == "EKF601"]
