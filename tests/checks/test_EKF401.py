"""EKF401 rejected-fixes: in-air rejections beyond the gate's chance rate."""

from __future__ import annotations

import math

from known_faults import findings, sensor


def test_overconfident_gnss_rejections_are_a_warning(audited):
    # GNSS noise 3x what the filter is told: innovations 3 sigma-ish, a 5-sigma gate rejects often
    report, _, _ = audited("overconfident")
    pos = sensor(report, "gnss_pos")
    rej = pos["rejected"]
    chance = 1 - (1 - math.erfc(rej["gate"] / math.sqrt(2))) ** pos["dim"]      # 2 Phi(-gate) per axis
    assert rej["chance_fraction"] == round(chance, 5)
    assert rej["count"] > 0 and rej["fraction"] > 3 * chance and rej["in_air_p_value"] < 1e-6
    (f,) = findings(report, "EKF401", "gnss_pos")
    assert f["severity"] == "warn"                       # not glitches: the stream is overconfident
    assert f["fix"]["param"] == pos["gate_param"] and f["fix"]["suggested"] is None
    assert f["spans"] and f["spans"][0] == [rej["intervals"][0]["t_start"], rej["intervals"][0]["t_end"]]
    assert sum(iv["count"] for iv in rej["intervals"]) == rej["count"]
    assert [row[0] for row in rej["fixes"]] == sorted(row[0] for row in rej["fixes"])


def test_healthy_flight_has_no_rejection_finding(audited):
    report, _, _ = audited("healthy")
    assert not findings(report, "EKF401")
