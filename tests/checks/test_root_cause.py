"""EKF901's motion-model rule: a barometer disturbed by the filter's vertical state error is a
consequence of the prediction, a barometer with a fault of its own is not.

Expected values come from the injected faults: the constant-velocity filter (unmodelled_dynamics)
leaves the barometer honest (its disturbance is the prediction's), an overconfident barometer
(true noise 3x the claim) is faulty whatever the GNSS velocity shows. Seeds are consecutive.
"""

from __future__ import annotations

import numpy as np
import pytest

from auditor.checks.thresholds import MIN_SHARED_R, SHARED_ALPHA, SHARED_MEMORY_S
from auditor.stats.coupling import shared_error, trailing_mean

sim = pytest.importorskip("auditor.sim")

SEEDS = (0, 1, 2, 3, 4)
_CACHE: dict = {}


def _flight(tmp_path_factory, scenario, fmt, rate, seed, **knobs):
    key = (scenario, fmt, rate, seed, tuple(sorted(knobs.items())))
    if key not in _CACHE:
        from auditor import audit
        from parsers import open_log
        path = tmp_path_factory.mktemp("rc") / f"{scenario}_{seed}.{'ulg' if fmt == 'ulog' else 'bin'}"
        sim.simulate(scenario, str(path), fmt=fmt, rate=rate, duration=90.0, seed=seed, truth_json=False, **knobs)
        log = open_log(path)
        _CACHE[key] = log, audit(log).to_dict()
    return _CACHE[key]


def _rec(report, sensor):
    return next(s for s in report["sensors"] if s["sensor"] == sensor and s["instance"] == 0)


def _stream(log, sensor):
    return next(s for s in log.streams if s.sensor == sensor and s.instance == 0)


def test_trailing_mean_by_hand():
    t = np.array([0, 1, 2, 3, 10, 11]) * 1_000_000             # two segments, 1 Hz
    y = np.array([2.0, np.nan, 4.0, 6.0, 1.0, 3.0])
    seg = np.array([0, 0, 0, 0, 1, 1])
    # 2 s window [t-2, t]: the rejected (NaN) sample is left out, not a zero; no window crosses segments
    out = trailing_mean(y, t, 2.0, seg)
    assert out.tolist() == [2.0, 2.0, 3.0, 5.0, 1.0, 2.0]


def test_shared_error_on_smoothed_independent_series_keeps_its_level():
    # H0 true by construction: two independent autocorrelated series, one smoothed like the rule does
    # (150 samples at 2 Hz, 3 s trailing mean). Bartlett's n_eff must keep the rejection rate near alpha.
    rng = np.random.default_rng(20261217)
    t = np.arange(150) * 500_000
    hits = 0
    reps = 400
    for _ in range(reps):
        x = np.zeros(150)
        y = np.zeros(150)
        ex, ey = rng.normal(size=150), rng.normal(size=150)
        for k in range(1, 150):
            x[k] = 0.8 * x[k - 1] + ex[k]
            y[k] = 0.5 * y[k - 1] + ey[k]
        hits += shared_error(x, trailing_mean(y, t, SHARED_MEMORY_S)).shared(SHARED_ALPHA, 0.0)
    # binomial(400, 0.01): P(more than 12) < 1e-3
    assert hits / reps <= 0.03, hits


@pytest.mark.parametrize("fmt,rate", [("ulog", "2hz"), ("dataflash", "10hz")])
@pytest.mark.parametrize("seed", SEEDS)
def test_baro_disturbed_by_unmodelled_dynamics_is_a_consequence(tmp_path_factory, fmt, rate, seed):
    # constant-velocity filter on a climbing, turning vehicle: the GNSS streams carry the injected fault,
    # the barometer is honest; whatever it shows of the missed vertical motion is the prediction's
    log, report = _flight(tmp_path_factory, "unmodelled_dynamics", fmt, rate, seed)
    vel = _rec(report, "gnss_vel")
    assert vel["verdict"] == "overconfident" and not vel.get("consequence_of")
    baro = _rec(report, "baro_hgt")
    assert not set(baro["diagnoses"]) & {"non_white", "overconfident"}, (baro["diagnoses"], baro.get("shared_error"))
    if baro.get("consequence_of"):
        assert baro["consequence_of"]["sensor"] == "gnss_vel"
        assert set(baro["consequences"]) <= {"non_white", "overconfident"}
        s = baro["shared_error"]
        assert s["r"] >= MIN_SHARED_R and s["p_value"] < SHARED_ALPHA and s["velocity_window_s"] == SHARED_MEMORY_S
        roots = [f for f in report["findings"] if f["code"] == "EKF901" and f["sensor"] == "gnss_vel"]
        assert len(roots) == 1 and "baro_hgt" in roots[0]["message"]


@pytest.mark.parametrize("fmt,rate", [("ulog", "2hz"), ("dataflash", "10hz")])
@pytest.mark.parametrize("seed", SEEDS[:3])
def test_a_faulty_baro_on_the_same_path_shares_no_error_with_the_motion(tmp_path_factory, fmt, rate, seed):
    # same seed, same trajectory: an overconfident barometer (3x noise, injected) under a correct filter.
    # Its innovations are independent of the vertical motion the constant-velocity filter misses, so
    # against that filter's GNSS vertical-velocity innovations the test must find no shared error,
    # and the barometer keeps its own diagnosis.
    from auditor.checks.root_cause import shares_state_error
    bad_log, bad = _flight(tmp_path_factory, "overconfident", fmt, rate, seed, sensor="baro_hgt", factor=3.0)
    assert _rec(bad, "baro_hgt")["verdict"] == "overconfident"
    cv_log, _ = _flight(tmp_path_factory, "unmodelled_dynamics", fmt, rate, seed)
    shared, ev = shares_state_error(cv_log, _stream(bad_log, "baro_hgt"), _stream(cv_log, "gnss_vel"))
    assert not shared and abs(ev["r"]) < MIN_SHARED_R, ev
    # the control: the constant-velocity flight's own barometer does share it
    shared, ev = shares_state_error(cv_log, _stream(cv_log, "baro_hgt"), _stream(cv_log, "gnss_vel"))
    assert shared, ev


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_a_height_that_moves_against_the_baro_vetoes_the_shared_error(tmp_path_factory, sign):
    # the constant-velocity flight's baro shares the vertical error (control above); add a GNSS height
    # stream built from the baro innovations: agreeing (sign +1) a state error shows in both, so the
    # baro stays a consequence; moving against it (sign -1) baro and GNSS height disagree with each
    # other, an error of a sensor, so the baro is not a consequence
    import dataclasses
    from auditor.checks.root_cause import shares_state_error
    log, _ = _flight(tmp_path_factory, "unmodelled_dynamics", "ulog", "2hz", 0)
    baro = _stream(log, "baro_hgt")
    rng = np.random.default_rng(7)
    nu = sign * baro.innovation + rng.normal(0, 0.3 * np.nanstd(baro.innovation), baro.innovation.shape)
    hgt = dataclasses.replace(baro, sensor="gnss_hgt", innovation=nu)
    shared, ev = shares_state_error(dataclasses.replace(log, streams=log.streams + [hgt]), baro, _stream(log, "gnss_vel"))
    assert shared == (sign > 0), ev
    if sign < 0:
        assert ev["against"]["sensor"] == "gnss_hgt" and ev["against"]["r"] < -0.5
    else:
        assert "against" not in ev


def test_a_gnss_delay_explains_a_slow_heading_wander():
    """The bundled delayed-GNSS DataFlash sample (0.18 s uncompensated): its honest compass shows a
    long tail of small correlations (5 s sums about 2x what S claims, no large lag correlation):
    the filter turns its yaw towards the late velocities in every turn. The heading's non-whiteness
    is marked as the delay's consequence, and the delay stays the root's own diagnosis."""
    from pathlib import Path

    from auditor import audit
    from parsers import open_log

    path = Path(__file__).resolve().parents[2] / "sample_logs" / "sim_gnss_delay.bin"
    report = audit(open_log(path)).to_dict()
    heading, vel = _rec(report, "heading"), _rec(report, "gnss_vel")
    assert "time_delay" in vel["diagnoses"]
    assert heading["diagnoses"] == [] and heading["consequences"] == ["non_white"]
    assert heading["consequence_of"]["sensor"] == "gnss_vel"
    assert all(f["severity"] == "info" for f in report["findings"] if f["sensor"] == "heading")
