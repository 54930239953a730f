"""EKF103 test-ratio-mismatch: the gate the firmware used differs from the parameter."""

from __future__ import annotations

import numpy as np
import pytest

from auditor import audit

from synthetic_streams import synthetic_log as _log
from synthetic_streams import synthetic_stream as _stream


def test_test_ratio_mismatch_names_the_implied_gate():
    rng = np.random.default_rng(6)
    s = _stream(rng, 800, 2, 1.0)
    s.test_ratio = s.innovation**2 / (3.0**2 * s.innovation_variance)  # firmware used gate 3, parameter says 5
    report = audit(_log([s])).to_dict()
    f = [f for f in report["findings"] if f["code"] == "EKF103"]
    assert f and f[0]["fix"]["suggested"] == pytest.approx(3.0, rel=0.01)
