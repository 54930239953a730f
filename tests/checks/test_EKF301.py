"""EKF301 innovation-bias: a non-zero innovation mean (a compass heading bias)."""

from __future__ import annotations

from known_faults import sensor


HEADING_BIAS_FLIGHTS = 8


HEADING_BIAS_POWER = 0.6     # measured: 8 deg on 150 s full-rate flights detected in 17 of 26 seeds (20-25, 100-119)


def test_heading_bias_is_detected_above_the_false_alarm_rate(audited):
    # The filter absorbs most of an 8 deg bias (yaw is observable against GNSS only in manoeuvres): the
    # innovation mean is ~1 deg and the bias test has moderate power. Over a fixed set of flights, the count
    # of detections K must be one that false alarms alone (rate alpha per flight) would reach with
    # probability < 1e-3; at the measured power that count is missed with probability < 1 %.
    from scipy import stats

    detected, alpha = 0, None
    for seed in range(1, HEADING_BIAS_FLIGHTS + 1):
        report, _, _ = audited("heading_bias", seed=seed, bias_deg=8.0)
        h = sensor(report, "heading")
        alpha = h["bias"]["alpha"]
        if "biased" not in h["diagnoses"]:
            continue
        detected += 1
        if h["bias"]["biased"]:                                       # the innovation-mean test (EKF301)
            assert h["bias"]["mean"][0] < 0                               # observation reads high: nu < 0
        # EKF301 (innovation mean) or EKF303 (heading error from GNSS velocity / GSF yaw) gave the diagnosis
        fixes = [f["fix"]["param"] for f in report["findings"]
                 if f["code"] in ("EKF301", "EKF303") and f["sensor"] == "heading" and f["fix"]]
        assert fixes and set(fixes) == {"EKF2_MAG_DECL"}
    n = HEADING_BIAS_FLIGHTS
    k_min = next(k for k in range(n + 1) if stats.binom.sf(k - 1, n, alpha) < 1e-3)
    assert stats.binom.cdf(k_min - 1, n, HEADING_BIAS_POWER) < 0.01        # the test itself rarely flakes
    assert detected >= k_min, f"{detected} of {n} flights, at least {k_min} needed (alpha {alpha:.1e})"
