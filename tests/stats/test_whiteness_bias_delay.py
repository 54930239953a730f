"""Whiteness, bias and delay statistics (auditor/stats/whiteness.py, bias.py, delay.py) on signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auditor.stats.bias import dcs_weights, effective_sample_size, huber_location, trend_test, zero_mean_test
from auditor.stats.delay import estimate_delay, highpass, integrate, lever_arm_fit, motion_regression
from auditor.stats.whiteness import (acf_shape, autocorrelation, ljung_box, max_lag_for_rate, normalised_innovations,
                                     variance_ratio, whiteness)


def _ar1(phi, n, seed):
    rng = np.random.default_rng(seed)
    e = rng.normal(size=n)
    x = np.zeros(n)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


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


# --- variance ratio ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n,m", [(300, 25), (150, 12)])
def test_variance_ratio_null_is_calibrated(n, m):
    # white data: the one-sided test rejects at most alpha of the time (the definition of alpha),
    # and is not so conservative that it never rejects
    rng = np.random.default_rng(7)
    p = np.array([variance_ratio(rng.normal(size=n), m).p_value for _ in range(3000)])
    for alpha in (0.05, 0.01):
        se = math.sqrt(alpha * (1 - alpha) / len(p))
        assert 0.2 * alpha < np.mean(p < alpha) < alpha + 3 * se


def test_variance_ratio_dof_is_lo_mackinlay():
    # without gaps Var(VR) = 2 (2m-1)(m-1) / (3 m N) (Lo and MacKinlay 1988), so dof = 2 / Var
    n, m = 2000, 20
    v = variance_ratio(np.random.default_rng(1).normal(size=n), m)
    assert v.dof == pytest.approx(3 * m * n / ((2 * m - 1) * (m - 1)), rel=0.02)


def test_variance_ratio_gap_forms_no_cross_products():
    # two halves with opposite constant offsets look like a slow error when joined, but each half
    # alone is white: split into segments, no lag product crosses the jump
    rng = np.random.default_rng(2)
    y = rng.normal(size=1000) + np.r_[np.full(500, 1.5), np.full(500, -1.5)]
    joined = variance_ratio(y, 25)
    split = variance_ratio(y - np.r_[np.full(500, 1.5), np.full(500, -1.5)], 25, np.r_[np.zeros(500), np.ones(500)])
    assert joined.vr > 10 and joined.p_value < 1e-10
    assert split.p_value > 0.001


def _scalar_q_small_vr(q_filter, m, q_true=0.3, r=0.09, steps=20, dt=0.01):
    """Steady-state VR(m) and NIS ratio of a 1-D IMU-aided velocity filter, by hand.

    Prior error e_{k+1} = a e_k + K n_k + w_k (a = 1 - K), innovation nu_k = e_k - n_k, so
    Var(e) = (K^2 r + q) / (1 - a^2), Cov(nu_{k+j}, nu_k) = a^(j-1) (a Var(e) - K r).
    """
    qf, q = steps * (q_filter * dt) ** 2, steps * (q_true * dt) ** 2
    p = (qf + math.sqrt(qf * qf + 4 * qf * r)) / 2
    k = p / (p + r)
    a = 1 - k
    pt = (k * k * r + q) / (1 - a * a)
    j = np.arange(1, m)
    rho = a ** (j - 1) * (a * pt - k * r) / (pt + r)
    return 1 + 2 * float(np.sum((1 - j / m) * rho)), (pt + r) / (p + r)


def test_variance_ratio_sees_process_noise_too_small_where_nis_barely_moves():
    # the IMU noise is 0.3 m/s^2 per sample; the filter claims 0.03 (Q 100x too small). By hand:
    # NIS only 1.22x, but 5 s sums of innovations vary 5.2x what S claims
    vr_hand, nis_hand = _scalar_q_small_vr(0.03, 25)
    assert vr_hand == pytest.approx(5.19, abs=0.01) and nis_hand == pytest.approx(1.22, abs=0.01)
    got, nis = [], []
    for seed in range(4):
        d = _filter_like(0.0, seed, duration=3000.0, q_sigma=0.03)
        y = normalised_innovations(d["innov"], d["var"])[500:]          # after the gain settled
        v = variance_ratio(y, 25)
        assert v.p_value < 1e-12
        got.append(v.vr)
        nis.append(np.mean(y ** 2))
    assert np.mean(got) == pytest.approx(vr_hand, rel=0.15)
    assert np.mean(nis) == pytest.approx(nis_hand, rel=0.05)
    # the right Q: VR 1 by hand, and the test stays quiet
    assert _scalar_q_small_vr(0.3, 25)[0] == pytest.approx(1.0, abs=1e-9)
    for seed in range(4):
        d = _filter_like(0.0, seed, duration=3000.0, q_sigma=0.3)
        v = variance_ratio(normalised_innovations(d["innov"], d["var"])[500:], 25)
        assert abs(v.vr - 1) < 0.15 and v.p_value > 0.01


# --- delay spread ------------------------------------------------------------------------------------------


def _turns(seed, delay=0.15, sigma=0.05):
    """Heading with three 6 s turns at 20 deg/s (both ways) over 90 s: a 100 Hz reference and
    10 Hz observations ``delay`` s late with white noise ``sigma`` rad."""
    t = np.arange(0, 90, 0.01)
    rate = np.zeros_like(t)
    for start, sign in ((20.0, 1), (50.0, -1), (70.0, 1)):
        rate[(t >= start) & (t < start + 6.0)] = sign * np.radians(20.0)
    rate = np.convolve(rate, np.hanning(101) / np.hanning(101).sum(), mode="same")   # 1 s roll-in
    psi = np.cumsum(rate) * 0.01
    tz = np.arange(0.5, 89.5, 0.1)
    z = np.interp(tz - delay, t, psi) + np.random.default_rng(seed).normal(0, sigma, len(tz))
    return t, psi, rate, tz, z


def test_delay_spread_is_the_least_squares_bound():
    # hand calculation: for z = r(t - tau) + white noise, the least-squares delay has variance
    # sigma^2 / sum_i g_i^2 with g the high-passed rate at the samples (the Cramer-Rao bound)
    sigma, hp = 0.05, 30.0
    t, psi, rate, tz, z = _turns(0, sigma=sigma)
    g = highpass(tz, np.interp(tz - 0.15, t, rate), hp)
    bound = sigma / np.sqrt(np.sum(g * g))
    est = estimate_delay(tz, z[:, None], t, psi[:, None], highpass_s=hp, step_s=0.02, bootstrap=20, block_s=4.0)
    assert abs(est.delay_s - 0.15) < 4 * bound
    assert est.sd_s == pytest.approx(bound, rel=0.15)
    assert est.dof > 500                      # the noise level comes from every sample, not from blocks


def test_delay_spread_matches_the_seed_to_seed_spread():
    # three turns in 22 blocks of 4 s: the spread seen over noise draws (not the formula) must
    # match the reported one
    t, psi, _, tz, _ = _turns(0)
    ests = []
    for seed in range(60):
        _, _, _, _, z = _turns(seed)
        ests.append(estimate_delay(tz, z[:, None], t, psi[:, None], highpass_s=30.0, step_s=0.02, bootstrap=10,
                                   block_s=4.0))
    spread = np.std([e.delay_s for e in ests], ddof=1)
    reported = np.sqrt(np.mean([e.sd_s ** 2 for e in ests]))
    assert 0.75 < reported / spread < 1.33
    assert abs(np.mean([e.delay_s for e in ests]) - 0.15) < 3 * spread / np.sqrt(60)


def test_nuisance_least_squares_spread_matches_hand_calculation_and_replications():
    """coef_ls_sd of a nuisance regressor fitted jointly with the delay: by hand, with white noise
    sigma and no high-pass, sd(beta) = sigma / sqrt(sum f^2) (the shift held at its estimate);
    and over independent noise draws the estimates scatter by that much (not by the wider block
    bootstrap spread)."""
    t = np.arange(0, 120, 0.01)
    ref = np.sin(0.9 * t) + np.sin(2.3 * t)
    tz = t[::20]
    f = np.sin(0.37 * tz) * (np.abs(np.sin(0.05 * tz)) > 0.7)       # the regressor shows in bursts, like turns
    sigma, beta, lag = 0.3, 0.6, 0.08
    hand = sigma / np.sqrt(np.sum(f ** 2))
    rng = np.random.default_rng(5)
    est, sds = [], []
    for _ in range(60):
        z = np.sin(0.9 * (tz - lag)) + np.sin(2.3 * (tz - lag)) + beta * f + sigma * rng.normal(size=len(tz))
        e = estimate_delay(tz, z[:, None], t, ref[:, None], highpass_s=None, nuisance=f[:, None, None],
                           bootstrap=50)
        est.append(float(e.coef[0]))
        sds.append(float(e.coef_ls_sd[0]))
    assert abs(np.median(sds) / hand - 1) < 0.1
    assert abs(np.mean(est) - beta) < 3 * hand / np.sqrt(60)
    assert 0.75 < np.std(est, ddof=1) / hand < 1.3          # chi-square(59): +-25 % holds at ~99 %
