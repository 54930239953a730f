"""The typed result's JSON form."""

from __future__ import annotations

from synthetic_streams import verdict_of as _verdict


def test_report_is_plain_json():
    import json

    from auditor.report import to_json
    report, _ = _verdict(9.0)
    assert json.loads(to_json(report))["sensors"][0]["verdict"] == "overconfident"
