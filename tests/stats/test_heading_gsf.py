"""The GSF-yaw comparison's modelled error on flights too short for batch means, against Monte Carlo."""

from __future__ import annotations

import numpy as np

from auditor.stats.heading import angle_offset


def test_modelled_error_of_a_short_gauss_markov_mean_matches_monte_carlo():
    # a GSF yaw error: first-order Gauss-Markov, sigma 0.05 rad, 10 s correlation, logged at 2 Hz for 48 s
    rng = np.random.default_rng(7)
    sigma, tau, dt = 0.05, 10.0, 0.5
    t = np.arange(0, 48, dt)
    phi = np.exp(-dt / tau)
    means, sds = [], []
    for _ in range(800):
        e = np.empty(len(t))
        e[0] = rng.normal(0, sigma)
        for j in range(1, len(t)):
            e[j] = phi * e[j - 1] + np.sqrt(1 - phi * phi) * rng.normal(0, sigma)
        est = angle_offset(t, 0.08 + e, np.zeros(len(t)), np.full(len(t), sigma ** 2), block_s=20.0, corr_s=tau)
        means.append(est.value)
        sds.append(est.sd)
    assert np.isinf(est.dof) and "modelled" in est.source
    # the spread of the estimate over the realisations is the error the model claims (within 10 %)
    assert abs(np.std(means) / np.median(sds) - 1) < 0.10, (np.std(means), np.median(sds))
    assert abs(np.mean(means) - 0.08) < 3 * np.std(means) / np.sqrt(len(means))


def test_no_model_no_error_on_a_short_flight():
    t = np.arange(0, 48, 0.5)
    est = angle_offset(t, np.full(len(t), 0.1), np.zeros(len(t)), np.full(len(t), 0.0025), block_s=20.0)
    assert abs(est.value - 0.1) < 1e-9 and not est.ok


def test_quat_matrix_matches_scipy():
    from scipy.spatial.transform import Rotation
    from auditor.stats.heading import quat_matrix
    q = np.random.default_rng(3).normal(size=(50, 4))
    want = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()        # scipy's (x, y, z, w) order
    assert np.allclose(quat_matrix(q), want, atol=1e-12)
