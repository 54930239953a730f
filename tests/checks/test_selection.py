"""EKF701 lane-switch and EKF702 lane-switch-whipsaw: switch times, from/to, evidence, whipsaw
episodes, on a PX4 ULog (estimator_selector_status) and a two-core EKF3 DataFlash log (XKF4.PI)."""

from __future__ import annotations

import numpy as np
import pytest

from auditor import audit
from parsers import open_log

from ratio_logs import HGT_EVIDENCE, RATE_HZ, SWITCHES, T0, ratio_log, write_ratio_only_ulog  # noqa: F401

def test_lane_switches_times_evidence_and_whipsaw(ratio_log):
    r = audit(open_log(ratio_log))
    sel = r.selection
    assert sel["source"] == "estimator_selector_status" and sel["initial_primary"] == 0
    got = [(sw["t_s"], sw["from"], sw["to"]) for sw in sel["switches"]]
    assert got == [(pytest.approx(T0 * 1e-6 + t, abs=1e-3), a, b) for t, a, b in SWITCHES]
    assert sel["switch_count"] == 5 and sel["counter_switches"] == 5
    last = sel["switches"][-1]
    assert last["in_air"] is True
    # evidence: the injected 7-sigma height on the outgoing instance 0, ratio (7/5)^2
    top = last["evidence"][0]
    assert top["sensor"] == "baro_hgt" and top["max_test_ratio"] == pytest.approx((7.019 / 5) ** 2, rel=1e-3)
    assert top["over_gate"] == int((HGT_EVIDENCE[1] - HGT_EVIDENCE[0]) * RATE_HZ)
    assert last["selector"] == {"from_combined_test_ratio": 1.5, "to_combined_test_ratio": pytest.approx(0.3),
                                "from_relative_test_ratio": 0.0, "to_relative_test_ratio": pytest.approx(-1.2),
                                "from_healthy": False, "to_healthy": True}
    assert "baro_hgt" in last["why"] and "unhealthy" in last["why"]
    f701 = [f for f in r.findings if f.code == "EKF701"]
    assert len(f701) == 5 and all(f.severity == "warn" for f in f701)   # all in the air
    # whipsaw: the four switches 150-175 s (each < 30 s apart), not the lone one at 300 s
    assert sel["whipsaw"] == [{"t_start": pytest.approx(T0 * 1e-6 + 150.0, abs=1e-3),
                               "t_end": pytest.approx(T0 * 1e-6 + 175.0, abs=1e-3), "count": 4, "instances": [0, 1]}]
    f702 = [f for f in r.findings if f.code == "EKF702"]
    assert len(f702) == 1 and f702[0].severity == "warn" and f702[0].message.startswith("4 primary-instance")
    # the JSON round trip keeps the block
    from auditor.report.result import AuditResult
    assert AuditResult.from_dict(r.to_dict()).selection == r.to_dict()["selection"]


def test_ardupilot_lane_switch_from_pi_with_error_score_and_message(tmp_path):
    """A two-core EKF3 DataFlash log (the project's DataFlash writer): XKF4.PI switches 0 -> 1 at
    100 s after core 0's height ratio went over the gate (sqrt ratio 1.5 .. 1.89 over 96-100 s),
    back to 0 at 200 s; the firmware's "EKF primary changed:1" message is attached."""
    from auditor.sim.dataflash_writer import _Writer

    w = _Writer()
    w.header()
    for name, val in {"EK3_VEL_I_GATE": 500.0, "EK3_POS_I_GATE": 500.0, "EK3_HGT_I_GATE": 500.0,
                      "EK3_MAG_I_GATE": 300.0, "EK3_SRC1_VELZ": 3.0, "EK3_SRC1_POSZ": 1.0, "AHRS_EKF_TYPE": 3.0}.items():
        w.head.append(w.record("PARM", T0, name, val, val))
    t = np.arange(0, 300, 0.1)
    tu = T0 + np.round(t * 1e6).astype(np.int64)
    n = len(t)
    rng = np.random.default_rng(0)
    pi = np.where((t >= 100) & (t < 200), 1, 0)
    bad = (t >= 96) & (t < 100)
    for c in (0, 1):
        sv = np.sqrt(rng.chisquare(3, n) / 3 / 25)
        sp = np.sqrt(rng.chisquare(2, n) / 2 / 25)
        sh = np.sqrt(rng.chisquare(1, n) / 25)
        if c == 0:
            sh[bad] = 1.5 + 0.01 * np.arange(bad.sum())
        w.table("XKF3", tu, C=np.full(n, c), IVN=rng.normal(0, 0.3, n), IVE=rng.normal(0, 0.3, n),
                IVD=rng.normal(0, 0.3, n), IPN=rng.normal(0, 0.5, n), IPE=rng.normal(0, 0.5, n),
                IPD=rng.normal(0, 1, n), ErSc=np.maximum(0.5 * (sv**2 + sp**2), sh**2))
        w.table("XKF4", tu, C=np.full(n, c), SV=sv, SP=sp, SH=sh, SM=np.full(n, 0.1), TS=np.zeros(n),
                SS=np.full(n, 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 8192), PI=pi)
    w.event("MSG", T0 + 100_050_000, "EKF primary changed:1")
    w.event("EV", T0 + 10_000_000, 28)                    # NOT_LANDED: in the air from 10 s
    path = tmp_path / "lanes.bin"
    w.write(str(path))
    r = audit(open_log(path))
    sw = r.selection["switches"]
    assert r.selection["source"] == "XKF4.PI"
    assert [(s["t_s"], s["from"], s["to"]) for s in sw] == [(pytest.approx(T0 * 1e-6 + 100.0, abs=0.01), 0, 1),
                                                            (pytest.approx(T0 * 1e-6 + 200.0, abs=0.01), 1, 0)]
    first = sw[0]
    assert first["messages"] == ["EKF primary changed:1"]
    top = first["evidence"][0]
    # the logged 100 x sqrt ratio is truncated to an integer: 1.89 -> 1.89, squared
    assert top["sensor"] == "baro_hgt" and top["over_gate"] == 40
    assert top["max_test_ratio"] == pytest.approx(1.89**2, abs=0.02)
    assert first["selector"]["from_error_score"] == pytest.approx(top["max_test_ratio"], abs=0.02)
    assert first["selector"]["to_error_score"] < 1.0
    assert [f.severity for f in r.findings if f.code == "EKF701"] == ["warn", "warn"]
    assert not any(f.code == "EKF702" for f in r.findings)      # two switches 100 s apart: no whipsaw




def test_switch_evidence_skips_a_stream_with_no_sample_in_the_window():
    """Found by fuzzing: a stream of the outgoing instance with no sample in the 5 s before the
    switch made reshape(0, -1) raise. It is skipped; a stream with samples there is still read."""
    from types import SimpleNamespace

    import numpy as np

    from auditor.engine.lanes import EVIDENCE_WINDOW_S, _ratio_evidence

    t_switch = 100_000_000
    early = SimpleNamespace(instance=0, n=3, sensor="mag", nis_kind="pooled",
                            time_us=np.array([1_000_000, 2_000_000, 3_000_000]), test_ratio=np.array([0.1, 0.2, 0.3]))
    near = SimpleNamespace(instance=0, n=2, sensor="gnss_vel", nis_kind="pooled",
                           time_us=np.array([t_switch - int(EVIDENCE_WINDOW_S * 1e6) // 2, t_switch]),
                           test_ratio=np.array([[0.5, 2.0], [0.1, 0.2]]))
    ev = _ratio_evidence(SimpleNamespace(streams=[early, near]), 0, t_switch)
    assert [e["sensor"] for e in ev] == ["gnss_vel"]
    assert ev[0]["max_test_ratio"] == 2.0 and ev[0]["over_gate"] == 1 and ev[0]["samples"] == 2
