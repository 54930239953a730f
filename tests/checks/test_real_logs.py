"""Every real log gets a result or a one-line error; every evaluated stream carries its evidence."""

from __future__ import annotations

import pytest

from conftest import real_log_path
from conftest import real_logs
from known_faults import DIAG_CODES


@pytest.mark.parametrize("name", real_logs((".ulg", ".bin")) or ["<none>"])
def test_real_logs_give_results_or_reasons(name):
    from auditor import audit_path

    report = audit_path(real_log_path(name)).to_dict()
    if report["status"] == "error":
        assert report["error"]
        return
    for s in report["sensors"]:
        assert set(s["diagnoses"]) <= {"overconfident", "underconfident", "biased", "drifting", "non_white",
                                       "time_delay", "glitches"}
        if s["verdict"] == "not_evaluated":
            assert s["reason"]
        else:
            assert "whiteness" in s and "bias" in s and isinstance(s["rejected"], dict)
    for f in report["findings"]:
        if f["code"].startswith(DIAG_CODES) and f["severity"] != "info":
            assert f["fix"] is not None and f["fix"]["why"]
