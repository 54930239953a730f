"""Heading error: how far the filter's yaw and the compass are from the true heading.

A filter can absorb a compass offset into its yaw and still show small heading innovations: the
innovation ``nu_psi = psi_hat - psi_mag`` only measures the part of the offset the filter did
*not* follow. What an honest filter cannot hide is the yaw error itself, seen by sensors that do
not use the compass:

**GNSS velocity against the rotated acceleration.** The filter rotates the body specific force
into NED with its own yaw, ``a_nav = Rz(eps) a`` with ``eps = psi_hat - psi`` (the tilt is taken
as known; only the horizontal part matters). Integrated, ``r = int a_nav dt = Rz(eps) v + c`` for a
slowly varying yaw error (``c`` the unknown initial velocity and the accelerometer bias drift, both
removed by the high-pass ``HP``). For a small angle ``Rz(-eps) r ~ r - eps J r`` with
``J (x_N, x_E) = (-x_E, x_N)`` (the vector rotated by +90 degrees), so the GNSS velocity obeys::

    HP[z](t) = HP[r](t - tau) - eps * J HP[r](t) + noise

``eps`` is a regression coefficient on the regressor ``J HP[r]``: the horizontal acceleration
rotated by 90 degrees, integrated. It is fitted jointly with the delay ``tau`` (a delay in a
steady turn also looks like a rotation, ``-omega tau``, but changes sign with the turn direction
and shows along the track in speed changes; the yaw error does neither) and, where the yaw rate is
logged, with the antenna lever arm, by :func:`auditor.stats.delay.estimate_delay` (weighted least
squares at every shift, block-bootstrap spread). Turns and speed changes make it observable; a
straight flight at constant speed does not (the estimate's spread then says so).

**The Gaussian-sum yaw (GSF).** PX4 and ArduPilot run a bank of compass-free yaw filters on GNSS
velocity and the IMU (``yaw_estimator_status``, ``XKY0``). Where it is logged, ``d_t = wrap(psi_hat_t
- psi_gsf_t)`` estimates ``eps`` directly: :func:`angle_offset` gives a Huber mean of ``d`` weighted
by the logged GSF variance, its standard error from 10 s batch means (the GSF error wanders).

**The compass error.** ``nu_psi = psi_hat - psi_mag = eps - b`` where ``b = psi_mag - psi`` is the
compass's own heading error, so ``b = eps - E[nu_psi]``. :func:`compass_error` combines the yaw
error estimates (inverse-variance weighted) and the mean heading innovation (independent noise,
so the variances add).

References
----------
.. [1] Groves, P. D., *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
   Systems*, 2nd ed., Artech House 2013, section 14.2.1 (heading observability from
   horizontal acceleration).
.. [2] PX4 ``EKFGSF_yaw`` (src/modules/ekf2/EKF/yaw_estimator), ArduPilot ``EKFGSF_yaw``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import distributions as dist

from .bias import huber_location
from .delay import estimate_delay, integrate

__all__ = ["YawError", "wrap", "rotated_integral", "yaw_error_from_velocity", "angle_offset", "combine",
           "compass_error", "euler_yaw_rate"]


def wrap(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class YawError:
    """An estimate of a heading error, radians.

    value : the estimate; sd : its standard error; dof : degrees of freedom of the spread (block
    count - 1 for a bootstrap, inf for a normal approximation); n : samples used; source : what it
    was estimated from; delay_s : the delay fitted with it (velocity method only).
    """

    value: float
    sd: float
    dof: float
    n: int
    source: str
    delay_s: float = float("nan")

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.value) and np.isfinite(self.sd) and self.sd > 0)

    def interval(self, alpha: float) -> tuple[float, float]:
        """Two-sided ``1 - alpha`` interval, Student's t with ``dof`` (normal when dof is inf)."""
        q = float(dist.t_ppf(1 - alpha / 2, self.dof)) if np.isfinite(self.dof) else float(dist.norm_ppf(1 - alpha / 2))
        return self.value - q * self.sd, self.value + q * self.sd

    def p_value(self) -> float:
        """Two-sided p-value of value = 0 (same distribution as :meth:`interval`)."""
        if not self.ok:
            return float("nan")
        z = abs(self.value) / self.sd
        return float(2 * (dist.t_sf(z, self.dof) if np.isfinite(self.dof) else dist.norm_sf(z)))


_NAN = float("nan")


def rotated_integral(t_ref: np.ndarray, acc_ne: np.ndarray, t_obs: np.ndarray) -> np.ndarray:
    """``J int a dt`` at ``t_obs``: the integrated horizontal acceleration rotated by +90 degrees,
    ``J (x_N, x_E) = (-x_E, x_N)``, shape (n, 2, 1) (the nuisance layout of ``estimate_delay``).

    >>> t = np.arange(0, 2.01, 0.5); a = np.column_stack([np.ones(5), np.zeros(5)])
    >>> rotated_integral(t, a, np.array([2.0]))[:, :, 0].tolist()
    [[-0.0, 2.0]]
    """
    r = integrate(t_ref, np.asarray(acc_ne, float))
    rn = np.interp(t_obs, t_ref, r[:, 0], left=np.nan, right=np.nan)
    re = np.interp(t_obs, t_ref, r[:, 1], left=np.nan, right=np.nan)
    return np.stack([-re, rn], axis=1)[:, :, None]


def yaw_error_from_velocity(t_obs: np.ndarray, v_ne: np.ndarray, t_ref: np.ndarray, acc_ne: np.ndarray, *,
                            weights: np.ndarray | None = None, segment: np.ndarray | None = None,
                            lever: np.ndarray | None = None, highpass_s: float = 6.0, max_shift_s: float = 0.6,
                            step_s: float = 0.02, bootstrap: int = 200, block_s: float = 4.0) -> YawError:
    """The filter's yaw error ``eps = psi_hat - psi`` from GNSS velocity and its own NED acceleration.

    ``t_obs``, ``v_ne`` (n, 2): GNSS velocity observations (north, east) at their sample times;
    ``t_ref``, ``acc_ne`` (m, 2): the acceleration the filter integrated (rotated with its yaw);
    ``lever``: optional (n, 2, p) further nuisance regressors (the lever-arm signature).
    Model (module docstring): ``HP[z] = HP[r](t - tau) - eps J HP[r] + lever terms + noise``, so
    ``eps`` is minus the coefficient of the rotated integral. The spread is the block-bootstrap
    standard deviation of that coefficient over ``block_s`` blocks (4 s: GNSS velocity residuals
    decorrelate within a second or two, and short blocks give the spread enough degrees of
    freedom on a short flight), with ``blocks - 1`` degrees of freedom.

    >>> rng = np.random.default_rng(0); t = np.arange(0, 120, 0.01)
    >>> th = 2 * np.sin(0.2 * t); sp = 6 + 2 * np.sin(0.5 * t)    # turns both ways, speed changes
    >>> v = np.column_stack([sp * np.cos(th), sp * np.sin(th)])
    >>> a = np.gradient(v, t, axis=0); e = np.radians(5.0)
    >>> a_nav = a @ np.array([[np.cos(e), np.sin(e)], [-np.sin(e), np.cos(e)]])   # Rz(eps) a, row vectors
    >>> tz = t[::20]; z = v[::20] + rng.normal(0, 0.1, (len(tz), 2))
    >>> round(float(np.degrees(yaw_error_from_velocity(tz, z, t, a_nav).value)))
    5
    """
    t_obs = np.asarray(t_obs, float)
    F = rotated_integral(t_ref, acc_ne, t_obs)
    if lever is not None:
        F = np.concatenate([np.asarray(lever, float).reshape(len(t_obs), 2, -1), F], axis=2)
    ref = integrate(np.asarray(t_ref, float), np.asarray(acc_ne, float))
    est = estimate_delay(t_obs, v_ne, t_ref, ref, max_shift_s=max_shift_s, step_s=step_s, highpass_s=highpass_s,
                         segment=segment, weights=weights, bootstrap=bootstrap, nuisance=F, block_s=block_s,
                         reference="filter acceleration integrated")
    if est.coef is None or est.coef_sd is None or est.blocks < 3:
        return YawError(_NAN, _NAN, _NAN, int(est.n), "gnss_velocity", est.delay_s)
    return YawError(value=-float(est.coef[-1]), sd=float(est.coef_sd[-1]), dof=float(est.blocks - 1),
                    n=int(est.n), source="gnss_velocity", delay_s=float(est.delay_s))


def angle_offset(t_s: np.ndarray, a: np.ndarray, b: np.ndarray, variance: np.ndarray | None = None,
                 segment: np.ndarray | None = None, block_s: float = 10.0, source: str = "",
                 corr_s: float | None = None) -> YawError:
    """Mean of ``d = wrap(a - b)`` with a batch-means standard error.

    The location is the Huber mean of ``d`` with per-sample scales ``sqrt(variance)``. Its error
    comes from the means ``m_j`` of ``d`` over consecutive ``block_s`` blocks (within segments):
    ``se = sd(m_j) / sqrt(B)`` with ``B - 1`` degrees of freedom. Batch means rather than an
    autocorrelation sum because a GSF's error wanders over tens of seconds: a short flight holds
    only a few correlation times, too few to estimate the autocorrelation, and an N_eff from it
    would be optimistic; held (repeated) samples add nothing either way.

    >>> rng = np.random.default_rng(1); t = np.arange(0, 100, 0.1); x = rng.uniform(-3, 3, len(t))
    >>> e = angle_offset(t, x + 0.1 + rng.normal(0, 0.03, len(t)), x); round(e.value, 2), e.sd < 0.003, e.dof
    (0.1, True, 8.0)

    A flight too short for three batches (a 90 s flight holds two 20 s batches of converged GSF) has
    no batch-means error. Given the logged ``variance`` and the error's correlation time ``corr_s``,
    the error then comes from that model instead: the mean of a stationary first-order Gauss-Markov
    error of variance ``s2`` over ``T`` seconds has variance ``2 s2 corr_s / T (1 - corr_s / T (1 -
    exp(-T / corr_s)))`` (capped at ``s2``), normal (infinite degrees of freedom: nothing of it is
    estimated from the data; it is as good as the logged variance).

    >>> t = np.arange(0, 40, 0.5); e = angle_offset(t, np.full(len(t), 0.1), np.zeros(len(t)),
    ...                                              np.full(len(t), 0.0025), block_s=20.0, corr_s=10.0)
    >>> round(e.value, 3), round(float(np.degrees(e.sd)), 2), e.dof
    (0.1, 1.77, inf)
    """
    t = np.asarray(t_s, float)
    d = wrap(np.asarray(a, float) - np.asarray(b, float))
    var = np.ones_like(d) if variance is None else np.asarray(variance, float)
    ok = np.isfinite(d) & np.isfinite(var) & (var > 0) & np.isfinite(t)
    n = int(ok.sum())
    if n < 10:
        return YawError(_NAN, _NAN, _NAN, n, source)
    t, d, var = t[ok], d[ok], var[ok]
    seg = np.zeros(n, int) if segment is None else np.asarray(segment)[ok]
    mu, _, _ = huber_location(d, np.sqrt(var))
    means = []
    for s in np.unique(seg):
        m = seg == s
        blk = np.floor((t[m] - t[m][0]) / block_s).astype(int)
        full = int(blk.max())            # the last, partial block is dropped
        means += [float(np.mean(d[m][blk == k])) for k in range(full) if np.any(blk == k)]
    if len(means) < 3:
        if corr_s is None or variance is None:
            return YawError(float(mu), _NAN, _NAN, n, source)
        span = float(sum(np.ptp(t[seg == s]) for s in np.unique(seg)))
        s2 = float(np.mean(var))
        if span <= 0:
            return YawError(float(mu), _NAN, _NAN, n, source)
        r = corr_s / span
        v = min(s2, 2 * s2 * r * (1 - r * (1 - np.exp(-1 / r))))
        return YawError(float(mu), float(np.sqrt(v)), float("inf"), n, source + " (modelled error)")
    se = float(np.std(means, ddof=1) / np.sqrt(len(means)))
    return YawError(float(mu), se, float(len(means) - 1), n, source)


def combine(estimates: list[YawError], source: str = "combined") -> YawError:
    """Inverse-variance weighted mean of independent estimates of one angle:
    ``x = sum(x_i / s_i^2) / sum(1 / s_i^2)``, ``s = sum(1 / s_i^2)^-1/2``; the degrees of freedom
    by Welch-Satterthwaite, ``(sum v_i)^2 / sum(v_i^2 / dof_i)`` on the weighted variances
    ``v_i = w_i^2 s_i^2`` (w the normalised weights).

    >>> combine([YawError(1.0, 1.0, np.inf, 10, "a"), YawError(3.0, 1.0, np.inf, 10, "b")]).value
    2.0
    """
    ok = [e for e in estimates if e.ok]
    if not ok:
        return YawError(_NAN, _NAN, _NAN, 0, source)
    if len(ok) == 1:
        return ok[0]
    inv = np.array([1.0 / e.sd ** 2 for e in ok])
    w = inv / inv.sum()
    value = float(np.sum(w * [e.value for e in ok]))
    v = w ** 2 * np.array([e.sd ** 2 for e in ok])
    dofs = np.array([e.dof for e in ok])
    denom = float(np.sum(np.where(np.isfinite(dofs), v ** 2 / dofs, 0.0)))
    dof = float(v.sum() ** 2 / denom) if denom > 0 else float("inf")
    return YawError(value, float(np.sqrt(1.0 / inv.sum())), dof, int(sum(e.n for e in ok)),
                    source + " (" + " + ".join(e.source for e in ok) + ")")


def compass_error(yaw_error: YawError, innovation_mean: float, innovation_se: float, innovation_dof: float,
                  innovation_n: int) -> YawError:
    """The compass's heading error ``b = eps - E[nu_psi]`` (``nu_psi = psi_hat - psi_mag``).

    Variances add (the two estimates use different sensors' noise); degrees of freedom by
    Welch-Satterthwaite.

    >>> e = compass_error(YawError(0.08, 0.01, 8, 500, "gnss_velocity"), -0.01, 0.005, 50, 900)
    >>> round(e.value, 3), round(e.sd, 4)
    (0.09, 0.0112)
    """
    if not yaw_error.ok or not (np.isfinite(innovation_mean) and np.isfinite(innovation_se)):
        return YawError(_NAN, _NAN, _NAN, 0, "compass")
    v1, v2 = yaw_error.sd ** 2, innovation_se ** 2
    denom = (v1 ** 2 / yaw_error.dof if np.isfinite(yaw_error.dof) else 0.0) + \
            (v2 ** 2 / innovation_dof if np.isfinite(innovation_dof) and innovation_dof > 0 else 0.0)
    dof = (v1 + v2) ** 2 / denom if denom > 0 else float("inf")
    return YawError(float(yaw_error.value - innovation_mean), float(np.sqrt(v1 + v2)), float(dof),
                    int(yaw_error.n + innovation_n), f"{yaw_error.source} - heading innovation")


def quat_matrix(quat: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices, body to NED, of unit quaternions ``quat`` (n, 4) = (w, x, y, z)
    (normalised here; the Hamilton convention PX4 and ArduPilot log).

    >>> np.round(quat_matrix(np.array([[np.cos(0.25 * np.pi), 0.0, 0.0, np.sin(0.25 * np.pi)]]))[0] @ [1, 0, 0], 6).tolist()
    [0.0, 1.0, 0.0]
    """
    q = np.asarray(quat, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)], axis=1)


def euler_yaw_rate(rate_body: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Heading rate from body rates and attitude: ``psi_dot = (q sin(phi) + r cos(phi)) / cos(theta)``.

    ``rate_body`` (n, 3) = (p, q, r) rad/s; ``quat`` (n, 4) = (w, x, y, z) body to NED, on the same
    times. The body z rate alone is ``psi_dot cos(phi) cos(theta)`` in a coordinated turn: at a 20 deg
    bank it reads 6 % low, 5 deg over a 90 deg turn - more than a 150 ms compass delay moves the
    heading at 20 deg/s.

    >>> phi = np.radians(20.0); q = np.array([[np.cos(phi / 2), np.sin(phi / 2), 0.0, 0.0]])
    >>> w = 0.35; rates = np.array([[0.0, w * np.sin(phi), w * np.cos(phi)]])
    >>> round(float(euler_yaw_rate(rates, q)[0]), 6)
    0.35
    """
    w, x, y, z = (np.asarray(quat, float)[:, i] for i in range(4))
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    r = np.asarray(rate_body, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (r[:, 1] * np.sin(phi) + r[:, 2] * np.cos(phi)) / np.cos(theta)
