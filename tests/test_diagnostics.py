"""The diagnostic toolkit: statistics on draws with known answers, then fault classes on simulated logs.

Unit tests use numpy draws (white noise, AR(1), a sinusoid, MA(1), a glitch burst, a filter-like
signal with a known delay). The simulated-log tests write short flights with the simulator
(``auditor.sim``) and check the right finding on the right sensor, silence on healthy flights,
and the delay estimate at full rate. Real logs must give results or honest reasons, never raise.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, real_log_path, real_logs
from auditor.stats.bias import dcs_weights, effective_sample_size, huber_location, trend_test, zero_mean_test
from auditor.stats.delay import estimate_delay, highpass, integrate, lever_arm_fit, motion_regression
from auditor.stats.whiteness import acf_shape, autocorrelation, ljung_box, max_lag_for_rate, whiteness

DIAG_CODES = ("EKF2", "EKF3", "EKF4", "EKF5", "EKF6")


# ----------------------------------------------------------------------------------------------
# whiteness
# ----------------------------------------------------------------------------------------------

def _ar1(phi, n, seed):
    rng = np.random.default_rng(seed)
    e = rng.normal(size=n)
    x = np.zeros(n)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


@pytest.mark.parametrize("seed", range(5))
def test_white_noise_is_white(seed):
    w = whiteness(np.random.default_rng(seed).normal(size=3000), rate_hz=10.0)
    assert w.white(0.01)
    assert w.shape == "white"
    assert w.breach_fraction < 0.2
    assert w.lags == 30


def test_ar1_is_non_white_decaying():
    w = whiteness(_ar1(0.8, 3000, 1), rate_hz=10.0)
    assert not w.white(0.01)
    assert w.shape == "decaying"
    assert abs(w.rho[0] - 0.8) < 0.05
    assert w.p_value < 1e-10


def test_sinusoid_is_oscillating():
    rng = np.random.default_rng(2)
    t = np.arange(3000) / 10.0
    x = np.sin(2 * np.pi * 0.5 * t) + 0.5 * rng.normal(size=3000)   # 2 s period at 10 Hz
    w = whiteness(x, rate_hz=10.0)
    assert not w.white(0.01)
    assert w.shape == "oscillating"


def test_ma1_is_lag1_only():
    e = np.random.default_rng(3).normal(size=5001)
    x = e[1:] + 0.7 * e[:-1]                                         # rho_1 = 0.47, rho_k = 0
    w = whiteness(x, rate_hz=10.0)
    assert w.shape == "lag1"
    assert not w.white(0.01)


def test_autocorrelation_never_crosses_a_gap():
    x = np.r_[np.ones(5), -np.ones(5)]
    rho, pairs = autocorrelation(x, 2, segment=np.r_[np.zeros(5), np.ones(5)], demean=False)
    assert pairs.tolist() == [8, 6]
    assert rho[0] == pytest.approx(8 / 10)            # only within-segment products (+1 each)
    rho_all, pairs_all = autocorrelation(x, 2, demean=False)
    assert pairs_all.tolist() == [9, 8] and rho_all[0] == pytest.approx(7 / 10)


def test_ljung_box_against_hand_formula():
    rng = np.random.default_rng(4)
    x = rng.normal(size=500)
    rho, pairs = autocorrelation(x, 10)
    q, p = ljung_box(rho, 500, pairs)
    n = 500
    q_hand = n * (n + 2) * sum(rho[k - 1] ** 2 / (n - k) for k in range(1, 11))
    assert q == pytest.approx(q_hand)
    from scipy import stats
    assert p == pytest.approx(stats.chi2.sf(q_hand, 10))


def test_rate_note_for_decimated_logs():
    w = whiteness(np.random.default_rng(5).normal(size=400), rate_hz=2.0)
    assert w.notes and "2 Hz" in w.notes[0]
    assert max_lag_for_rate(2.0, 400) == 6


def test_shape_labels_on_exact_acfs():
    assert acf_shape(0.9 ** np.arange(1, 21), 0.05) == "decaying"
    assert acf_shape(np.zeros(20), 0.05) == "white"


# ----------------------------------------------------------------------------------------------
# bias
# ----------------------------------------------------------------------------------------------

def test_huber_location_ignores_a_glitch_burst():
    rng = np.random.default_rng(6)
    x = rng.normal(size=2000)
    x[500:560] += 30.0                                   # a 3 % burst, 30 sigma
    assert np.mean(x) > 0.8
    mu, sigma, w = huber_location(x)
    assert abs(mu) < 0.1
    assert 0.9 < sigma < 1.2
    assert np.all(w[500:560] < 0.1)
    t = zero_mean_test(x, np.ones_like(x), alpha=0.01)
    assert not t.biased(0.01)


def test_dcs_downweights_large_nis():
    w = dcs_weights(np.array([0.1, 1.0, 100.0]))
    assert w[0] == 1.0 and w[1] == 1.0 and w[2] < 1e-3


def test_zero_mean_detects_bias_and_respects_autocorrelation():
    rng = np.random.default_rng(7)
    assert zero_mean_test(rng.normal(size=3000) + 0.4, alpha=0.01).biased(0.01)
    # AR(1) 0.95 noise: a naive t-test on its mean is wildly overconfident; N_eff fixes that
    false = 0
    for seed in range(20):
        x = _ar1(0.95, 3000, 100 + seed) * math.sqrt(1 - 0.95 ** 2)
        t = zero_mean_test(x, alpha=0.01)
        false += t.p_value < 0.01
        assert t.n_eff < 0.1 * t.n
    assert false <= 2


def test_effective_sample_size_white_and_ar1():
    n_eff, _ = effective_sample_size(np.random.default_rng(8).normal(size=5000))
    assert n_eff > 0.8 * 5000
    n_eff, _ = effective_sample_size(_ar1(0.8, 20000, 9))
    assert 0.08 < n_eff / 20000 < 0.15


def test_trend_test():
    rng = np.random.default_rng(10)
    t = np.arange(3000) * 0.1
    assert trend_test(t, rng.normal(size=3000) + 0.005 * t, alpha=0.01).drifting(0.01)
    assert not trend_test(t, rng.normal(size=3000), alpha=0.01).drifting(0.01)


# ----------------------------------------------------------------------------------------------
# delay and lever arm on a filter-like signal
# ----------------------------------------------------------------------------------------------

def _filter_like(delay_s, seed, duration=240.0, q_sigma=4.0):
    """1-D IMU-aided velocity filter fusing GNSS velocity that is ``delay_s`` older than it thinks.

    Truth: v(t) a sum of random sinusoids (0.1-0.5 Hz). IMU: a + N(0, 0.3) at 100 Hz. GNSS at 5 Hz,
    sigma 0.3 m/s, describing t - delay but fused at t. Returns what a log holds.
    """
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = np.arange(0, duration, dt)
    f = rng.uniform(0.1, 0.5, 6)
    ph = rng.uniform(0, 2 * np.pi, 6)
    amp = rng.uniform(0.5, 1.5, 6)
    v = (amp * np.sin(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)
    a = (amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)
    a_imu = a + rng.normal(0, 0.3, len(t))
    tg = np.arange(1.0, duration - 1.0, 0.2)
    z = np.interp(tg - delay_s, t, v) + rng.normal(0, 0.3, len(tg))
    x, P, q, r = 0.0, 1.0, (q_sigma * dt) ** 2, 0.3 ** 2
    xs = np.zeros(len(t))
    innov, var = [], []
    g = 0
    for k in range(len(t)):
        x += a_imu[k] * dt
        P += q
        while g < len(tg) and tg[g] <= t[k] + 1e-9:
            nu = x - z[g]
            s = P + r
            innov.append(nu)
            var.append(s)
            K = P / s
            x -= K * nu
            P -= K * P
            g += 1
        xs[k] = x
    return dict(t=t, a=a, a_imu=a_imu, v_hat=xs, tg=tg[:len(innov)], z=z[:len(innov)],
                innov=np.array(innov), var=np.array(var))


@pytest.mark.parametrize("delay", [0.05, 0.15, 0.3])
def test_delay_recovered_on_a_filter_like_signal(delay):
    d = _filter_like(delay, seed=int(delay * 1000))
    ref = integrate(d["t"], d["a_imu"][:, None])          # IMU-only velocity: no corrections
    est = estimate_delay(d["tg"], d["z"][:, None], d["t"], ref, highpass_s=6.0, bootstrap=100)
    assert abs(est.delay_s - delay) < 0.025
    lo, hi = est.interval_s
    assert lo < est.delay_s < hi
    if delay >= 0.15:
        # the naive slope of innovation on acceleration under-states the lag (the filter absorbs
        # part of it), and so does aligning with the filter's own corrected velocity
        a_g = np.interp(d["tg"], d["t"], d["a"])
        naive = motion_regression(d["innov"], {"acc": a_g}, d["var"]).coef[0]
        assert naive < 0.8 * delay
        own = estimate_delay(d["tg"], d["z"][:, None], d["t"], d["v_hat"][:, None], highpass_s=6.0, bootstrap=20)
        assert own.delay_s < 0.85 * delay


def test_no_delay_on_a_filter_like_signal():
    d = _filter_like(0.0, seed=11)
    ref = integrate(d["t"], d["a_imu"][:, None])
    est = estimate_delay(d["tg"], d["z"][:, None], d["t"], ref, highpass_s=6.0, bootstrap=100)
    assert abs(est.delay_s) < 0.02


def test_highpass_removes_offsets_and_ramps():
    t = np.arange(0, 60, 0.1)
    out = highpass(t, 3.0 + 0.01 * t, 4.0)
    assert np.nanmax(np.abs(out[30:-30])) < 1e-9


def test_lever_arm_fit_recovers_offset():
    rng = np.random.default_rng(12)
    n = 5000
    w = rng.normal(0, 0.4, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    dx, dy = 0.5, -0.3
    nu = np.column_stack([w * (dx * np.sin(psi) + dy * np.cos(psi)),
                          w * (dy * np.sin(psi) - dx * np.cos(psi))]) + 0.05 * rng.normal(size=(n, 2))
    f = lever_arm_fit(nu, np.full((n, 2), 0.05 ** 2), w, psi)
    assert f.significant(0.01)
    assert np.allclose(f.offset_m, [dx, dy], atol=0.03)


# ----------------------------------------------------------------------------------------------
# NEES Monte-Carlo, rules, CLI
# ----------------------------------------------------------------------------------------------

def test_monte_carlo_nees_band_fraction():
    from auditor.commands.nees import monte_carlo_nees

    rng = np.random.default_rng(13)
    good = [{"velocity": (np.arange(0, 200, 0.5), rng.chisquare(3, 400), 3)} for _ in range(25)]
    r = monte_carlo_nees(good, step=0.5)["velocity"]
    assert r["runs"] == 25 and r["fraction_inside"] > 0.9
    bad = [{"velocity": (np.arange(0, 200, 0.5), 3 * rng.chisquare(3, 400), 3)} for _ in range(25)]
    assert monte_carlo_nees(bad, step=0.5)["velocity"]["fraction_inside"] < 0.05


def test_rules_md_in_sync():
    from auditor.checks import rules_markdown

    assert (REPO / "docs" / "rules.md").read_text(encoding="utf-8") == rules_markdown(), \
        "docs/rules.md is stale: run `python -m auditor.checks`"


def test_every_registered_check_is_documented():
    from auditor.checks import REGISTRY, all_checks

    all_checks()
    assert {"EKF101", "EKF102", "EKF103", "EKF201", "EKF301", "EKF302", "EKF401", "EKF402", "EKF501", "EKF502",
            "EKF601", "LOG001", "LOG002", "LOG003", "LOG004"} <= set(REGISTRY)
    for code, check in REGISTRY.items():
        doc = check.__doc__ or ""
        for section in ("What it detects", "Why it matters", "Example", "Fix"):
            assert f"{section}\n" in doc, (code, section)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "auditor", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=120)


def test_nees_cli_bad_input(tmp_path):
    p = _cli("nees", str(tmp_path / "missing.ulg"))
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a log at all")
    p = _cli("nees", str(junk))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------------------------
# simulated logs
# ----------------------------------------------------------------------------------------------

from auditor import sim  # noqa: E402
DURATION = 150.0


@pytest.fixture(scope="module")
def simdir(tmp_path_factory):
    return tmp_path_factory.mktemp("sim_diag")


_CACHE: dict = {}


def _audited(simdir, scenario, fmt="ulog", rate="full", seed=21, **knobs):
    key = (scenario, fmt, rate, seed, tuple(sorted(knobs.items())))
    if key not in _CACHE:
        from auditor import audit
        from parsers import open_log

        ext = "ulg" if fmt == "ulog" else "bin"
        path = simdir / (f"{scenario}_{fmt}_{rate}_{seed}_" + "_".join(f"{k}{v}" for k, v in sorted(knobs.items()))
                         + f".{ext}")
        label = sim.simulate(scenario, str(path), fmt=fmt, rate=rate, duration=DURATION, seed=seed, **knobs)
        log = open_log(path)
        _CACHE[key] = (audit(log).to_dict(), label, log)
    return _CACHE[key]


def _sensor(report, name, instance=0):
    for s in report["sensors"]:
        if s["sensor"] == name and s["instance"] == instance:
            return s
    raise KeyError(name)


def _diag_findings(report, severities=("warn", "fail")):
    return [f for f in report["findings"] if f["code"].startswith(DIAG_CODES) and f["severity"] in severities]


@pytest.mark.parametrize("fmt,seed", [("ulog", 21), ("ulog", 22), ("dataflash", 21)])
def test_healthy_flight_is_quiet(simdir, fmt, seed):
    report, label, _ = _audited(simdir, "healthy", fmt=fmt, seed=seed)
    for s in report["sensors"]:
        if s["verdict"] == "not_evaluated":
            continue
        assert s["diagnoses"] == [], (s["sensor"], s["diagnoses"], s.get("whiteness"), s.get("motion"))
        assert s["whiteness"]["white"] and not s["bias"]["biased"]
    assert _diag_findings(report) == []
    assert report["sensors"] and all("rejected" in s and isinstance(s["rejected"], dict) for s in report["sensors"])


def test_gnss_delay_found_named_and_estimated(simdir):
    report, label, log = _audited(simdir, "gnss_delay", delay=0.18)
    vel = _sensor(report, "gnss_vel")
    assert "time_delay" in vel["diagnoses"]
    assert "time_delay" in _sensor(report, "gnss_pos")["diagnoses"]
    assert abs(vel["motion"]["delay_s"] - 0.18) < 0.025
    lo, hi = vel["motion"]["delay_interval_s"]
    assert lo < 0.18 < hi
    (f,) = [f for f in report["findings"] if f["code"] == "EKF501"]
    assert f["sensor"] == "gnss_vel" and f["fix"]["param"] == "EKF2_GPS_DELAY"
    assert f["fix"]["suggested"] == pytest.approx(f["fix"]["current"] + 1000 * vel["motion"]["delay_s"], abs=0.2)
    assert "time_delay" not in _sensor(report, "heading")["diagnoses"]
    assert _sensor(report, "baro_hgt")["diagnoses"] == []


@pytest.mark.parametrize("delay,seed", [(0.05, 23), (0.3, 24)])
def test_gnss_delay_accuracy_full_rate(simdir, delay, seed):
    report, _, _ = _audited(simdir, "gnss_delay", seed=seed, delay=delay)
    est = _sensor(report, "gnss_vel")["motion"]["delay_s"]
    assert abs(est - delay) < 0.025, est


def test_gnss_delay_dataflash(simdir):
    # ArduPilot logs no GNSS observation in the EKF messages; the parser rebuilds the NED
    # acceleration from IMU + ATT, an unbiased reference, so the delay lands at full-rate accuracy
    report, _, _ = _audited(simdir, "gnss_delay", fmt="dataflash", seed=23, delay=0.18)
    vel = _sensor(report, "gnss_vel")
    assert vel["motion"]["unbiased_reference"] is True
    assert abs(vel["motion"]["delay_s"] - 0.18) < 0.025
    assert "time_delay" in vel["diagnoses"]
    (f,) = [f for f in report["findings"] if f["code"] == "EKF501"]
    assert f["fix"]["param"] in ("GPS_DELAY_MS", "GPS1_DELAY_MS")
    assert f["fix"]["suggested"] > f["fix"]["current"]


def test_gnss_delay_at_2hz_is_estimated_with_a_wider_interval(simdir):
    report, _, _ = _audited(simdir, "gnss_delay", rate="2hz", delay=0.18)
    m = _sensor(report, "gnss_vel").get("motion")
    assert m is not None and m["delay_s"] is not None
    # measured at 2 Hz on 180 s flights (6 seeds x 4 delays): within +-35 ms, rms 19 ms (full rate: +-20 ms)
    assert abs(m["delay_s"] - 0.18) < 0.06


HEADING_BIAS_FLIGHTS = 8
HEADING_BIAS_POWER = 0.6     # measured: 8 deg on 150 s full-rate flights detected in 17 of 26 seeds (20-25, 100-119)


def test_heading_bias_is_detected_above_the_false_alarm_rate(simdir):
    # The filter absorbs most of an 8 deg bias (yaw is observable against GNSS only in manoeuvres): the
    # innovation mean is ~1 deg and the bias test has moderate power. Over a fixed set of flights, the count
    # of detections K must be one that false alarms alone (rate alpha per flight) would reach with
    # probability < 1e-3; at the measured power that count is missed with probability < 1 %.
    from scipy import stats

    detected, alpha = 0, None
    for seed in range(1, HEADING_BIAS_FLIGHTS + 1):
        report, _, _ = _audited(simdir, "heading_bias", seed=seed, bias_deg=8.0)
        h = _sensor(report, "heading")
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


def test_glitches_are_glitches_not_overconfidence(simdir):
    report, label, _ = _audited(simdir, "glitches", glitch_rate=3.0)
    p = _sensor(report, "gnss_pos")
    assert "glitches" in p["diagnoses"], (p["diagnoses"], p.get("rejected"))
    assert p["verdict"] == "consistent"
    assert "overconfident" not in p["diagnoses"] and "biased" not in p["diagnoses"]
    assert "non_white" not in p["diagnoses"]
    assert p["rejected"]["count"] > 0 and p["rejected"]["intervals"]
    iv = p["rejected"]["intervals"][0]
    assert {"t_start", "t_end", "count", "max_test_ratio", "would_pass", "phase"} <= set(iv)
    assert _sensor(report, "gnss_vel")["diagnoses"] == []


def test_q_too_small_is_non_white_and_nees_sees_it(simdir):
    report, _, _ = _audited(simdir, "q_too_small")
    assert "non_white" in _sensor(report, "gnss_pos")["diagnoses"]
    nees = [f for f in report["findings"] if f["code"] == "EKF601"]
    assert nees and nees[0]["fix"]["param"] == "EKF2_ACC_NOISE"
    assert nees[0]["fix"]["suggested"] > nees[0]["fix"]["current"]


def test_nees_summary_healthy_and_cli(simdir):
    from auditor.engine import nees_summary

    _, _, log = _audited(simdir, "healthy", seed=21)
    s = nees_summary(log)
    assert s and set(s["groups"]) == {"position", "velocity"}
    assert all(g["verdict"] == "consistent" for g in s["groups"].values())
    paths = [str(p) for p in sorted(simdir.glob("healthy_ulog_full_*.ulg"))]
    p = _cli("nees", *paths)
    assert p.returncode == 0, p.stderr
    assert "position" in p.stdout and "velocity" in p.stdout and "%" in p.stdout


# ----------------------------------------------------------------------------------------------
# real logs
# ----------------------------------------------------------------------------------------------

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


def test_baro_drift_is_reported_on_the_barometer(simdir):
    # the barometer is the only height sensor: the filter follows it, so the drift shows in the
    # GNSS vertical-velocity innovation and is attributed to the barometer (0.2 m/s; the default
    # 0.05 m/s is below what a 150 s flight resolves)
    report, _, _ = _audited(simdir, "baro_drift", drift=0.2)
    baro = _sensor(report, "baro_hgt")
    assert "drifting" in baro["diagnoses"]
    assert baro["drift"]["via_gnss_vel_d"]["mean_m_s"] < 0          # height drifting up: nu_vD < 0
    vel = _sensor(report, "gnss_vel")
    assert "biased" not in vel["diagnoses"] and vel["bias"].get("attributed_to") == "baro_hgt"


def test_autocorrelation_equals_direct_within_segment_sums():
    """The FFT autocorrelation counts only products inside a segment (a run of equal ids)."""
    from auditor.stats.whiteness import autocorrelation
    rng = np.random.default_rng(0)
    x = rng.normal(size=3000)
    seg = np.repeat(np.arange(30), 100)
    seg[2000:] = 3                      # an id that comes back later is still a new segment
    x = x - x.mean()
    rho, pairs = autocorrelation(x, 25, seg, demean=False)
    runs = np.concatenate([[0], np.cumsum(seg[1:] != seg[:-1])])
    for k in range(1, 26):
        same = runs[:-k] == runs[k:]
        assert pairs[k - 1] == same.sum()
        assert rho[k - 1] == pytest.approx(np.dot(x[:-k][same], x[k:][same]) / np.dot(x, x), abs=1e-12)
