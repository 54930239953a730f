"""One recommendation per parameter from the findings' fixes."""

from __future__ import annotations

import numpy as np
import pytest

from auditor import audit

from synthetic_streams import synthetic_log as _log
from synthetic_streams import synthetic_stream as _stream


def test_one_recommendation_per_parameter_takes_the_cautious_value():
    rng = np.random.default_rng(9)
    pos = _stream(rng, 1500, 2, 9.0, "gnss_pos")            # S 9x too small -> noise x3
    hgt = _stream(rng, 1500, 1, 4.0, "gnss_hgt")            # S 4x too small -> noise x2, same parameter
    report = audit(_log([pos, hgt])).to_dict()
    fixes = sorted(f["fix"]["suggested"] for f in report["findings"] if f["code"] == "EKF101")
    assert len(fixes) == 2 and fixes[0] == pytest.approx(1.0, rel=0.1) and fixes[1] == pytest.approx(1.5, rel=0.1)
    (rec,) = [r for r in report["recommendations"] if r["param"] == "EKF2_GPS_P_NOISE"]
    assert rec["suggested"] == pytest.approx(fixes[1]) and rec["current"] == 0.5
    assert {x["sensor"] for x in rec["from"]} == {"gnss_pos", "gnss_hgt"}
