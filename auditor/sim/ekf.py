"""A real extended Kalman filter, run on the simulated sensors, that logs what firmware logs.

State (11): ``x = [p_N p_E p_D, v_N v_E v_D, psi, b_ax b_ay b_az, b_gz]`` (NED position and
velocity, yaw, body accelerometer bias, body-z gyro bias).  Roll and pitch come from an ideal attitude
reference (the truth), the usual simplification of a position/heading filter.

Prediction at the IMU rate (100 Hz), driven by the measured specific force ``f`` and rates ``w``::

    a   = R(phi, theta, psi) (f - b_a) + g                     (cv_model: a = 0)
    p' = p + v dt + a dt^2 / 2,  v' = v + a dt
    psi' = psi + ((w_y - 0) sin phi + (w_z - b_gz) cos phi) / cos theta * dt
    P'  = F P F^T + Q,   Q = diag(0, (s_acc dt)^2 I3, (s_gyr dt)^2, (s_ab dt)^2 I3, (s_gb dt)^2)

Measurements are fused at their *sample* time (arrival minus the delay the filter is told), i.e. on
the delayed fusion horizon like EKF2/EKF3, as sequential scalar updates ``K = P H^T / S``,
``x -= K nu``, Joseph-free ``P -= K H P`` (symmetrised).  Innovations are ``nu = h(x) - z`` and
``S = H P H^T + R``.  The chi-square gate follows the autopilot being imitated:

* PX4 (``autopilot="px4"``): per axis ``test_ratio_i = nu_i^2 / (gate^2 S_i)``; the whole sample is
  rejected if any axis exceeds 1 (``estimator_aid_src_*``).
* ArduPilot EKF3 (``autopilot="ardupilot"``): GNSS velocity and position use the pooled ratio
  ``sum nu_i^2 / (gate^2 sum S_i)``; the velocity check uses ``R_chk = VELNE^2 + (0.05 |a|)^2``
  on every axis; IVN/IVE/IVD only update when fused (the firmware's stale-innovation quirk).

Every logged number (innovation, variance, ratio, flags, states, covariance diagonal) is taken
from this run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .truth import DT, G, Sensors, Trajectory

IP, IV, IYAW, IBA, IBG = slice(0, 3), slice(3, 6), 6, slice(7, 10), 10
NX = 11
_GVEC = np.array([0.0, 0.0, G])
_ZERO3 = np.zeros(3)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class FilterConfig:
    """What the filter assumes.  These values are written to the log's parameters."""

    autopilot: str = "px4"                 # "px4" or "ardupilot"
    gnss_delay_s: float = 0.110            # EKF2_GPS_DELAY / GPS_DELAY_MS
    mag_delay_s: float = 0.0               # EKF2_MAG_DELAY (EKF3: fixed 60 ms, we log it in MSG)
    gnss_pos_noise: float = 0.5            # EKF2_GPS_P_NOISE / EK3_POSNE_M_NSE (lower bound on hAcc)
    gnss_vel_noise: float = 0.3            # EKF2_GPS_V_NOISE / EK3_VELNE_M_NSE (lower bound on sAcc)
    gnss_veld_noise: float = 0.5           # EK3_VELD_M_NSE (ArduPilot only)
    baro_noise: float = 1.0                # EKF2_BARO_NOISE / EK3_ALT_M_NSE
    heading_noise: float = 0.05            # EKF2_HEAD_NOISE / EK3_YAW_M_NSE
    gnss_pos_gate: float = 5.0
    gnss_vel_gate: float = 5.0
    baro_gate: float = 5.0
    heading_gate: float = 2.6              # EKF2_HDG_GATE 2.6 / EK3_YAW_I_GATE 300 -> 3
    acc_noise: float = 0.35                # EKF2_ACC_NOISE / EK3_ACC_P_NSE
    gyr_noise: float = 0.015
    acc_b_noise: float = 0.003
    gyr_b_noise: float = 0.001
    cv_model: bool = False                 # constant-velocity prediction (ignores the accelerometer)
    lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0)   # EKF2_GPS_POS_* the filter is told

    @classmethod
    def for_autopilot(cls, autopilot: str, **kw) -> "FilterConfig":
        if autopilot == "ardupilot":
            base = dict(autopilot="ardupilot", heading_gate=3.0, baro_noise=1.0, gnss_veld_noise=0.45)
        else:
            base = dict(autopilot="px4")
        base.update(kw)
        return cls(**base)

    @property
    def horizon_s(self) -> float:
        """How far the fusion horizon lags real time (largest configured delay), like EKF2."""
        return max(self.gnss_delay_s, self.mag_delay_s, 0.0) + DT


@dataclass
class FusionLog:
    """All fusion attempts of one source, in the firmware's terms (one row per measurement)."""

    sensor: str
    dim: int
    t_sample: list = field(default_factory=list)      # s, delayed-horizon (sample) time
    obs: list = field(default_factory=list)
    obs_var: list = field(default_factory=list)
    innov: list = field(default_factory=list)
    innov_var: list = field(default_factory=list)
    test_ratio: list = field(default_factory=list)    # per axis, squared (PX4 definition)
    pooled_ratio: list = field(default_factory=list)  # the value the autopilot gates on
    rejected: list = field(default_factory=list)
    fused: list = field(default_factory=list)
    step: list = field(default_factory=list)          # filter step index of the fusion

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(getattr(self, k), dtype=float) for k in
               ("t_sample", "obs", "obs_var", "innov", "innov_var", "test_ratio", "pooled_ratio")}
        for k in ("obs", "obs_var", "innov", "innov_var", "test_ratio"):
            out[k] = out[k].reshape(-1, self.dim)
        out["rejected"] = np.asarray(self.rejected, bool)
        out["fused"] = np.asarray(self.fused, bool)
        out["step"] = np.asarray(self.step, int)
        return out


@dataclass
class FilterRun:
    config: FilterConfig
    t: np.ndarray              # (n,) s, state time (fusion horizon)
    x: np.ndarray              # (n, NX) state after the step's fusions
    p_diag: np.ndarray         # (n, NX) diagonal of P
    a_nav: np.ndarray          # (n, 3) NED acceleration used in the prediction
    fusions: dict[str, dict[str, np.ndarray]]
    baro_ref: float            # baro height at initialisation (EKF height datum)

    def output_predictor(self) -> tuple[np.ndarray, np.ndarray]:
        """Current-time position/velocity: delayed state integrated forward by the IMU over the horizon.

        Row j is the estimate of time ``t[j]``, made from the delayed state at ``t[j] - horizon``.
        """
        h = max(1, int(round(self.config.horizon_s / DT)))
        n = len(self.t)
        a = self.a_nav
        V = np.vstack([np.zeros((1, 3)), np.cumsum(a, axis=0) * DT])       # V[i] = sum a[:i] dt
        j = np.arange(n)
        d = np.maximum(j - h, 0)
        v_now = self.x[d, IV] + (V[j + 1] - V[d + 1])
        SV = np.vstack([np.zeros((1, 3)), np.cumsum(V[1:], axis=0)])       # SV[i] = sum V[1..i]
        win = SV[j + 1] - SV[d + 1] - (j - d)[:, None] * V[d + 1]
        p_now = self.x[d, IP] + (j - d)[:, None] * DT * self.x[d, IV] + win * DT
        return p_now, v_now


def _rot(phi, theta, psi):
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])


class _Ekf:
    def __init__(self, cfg: FilterConfig):
        self.cfg = cfg
        self.x = np.zeros(NX)
        self.P = np.diag([1.0, 1.0, 1.0, 0.25, 0.25, 0.25, 0.1 ** 2, 0.1 ** 2, 0.1 ** 2, 0.1 ** 2, 0.005 ** 2])
        self.Q = np.zeros((NX, NX))
        self.Q[IV, IV] = np.eye(3) * (cfg.acc_noise * DT) ** 2
        self.Q[IYAW, IYAW] = (cfg.gyr_noise * DT) ** 2
        self.Q[IBA, IBA] = np.eye(3) * (cfg.acc_b_noise * DT) ** 2
        self.Q[IBG, IBG] = (cfg.gyr_b_noise * DT) ** 2
        self.F = np.eye(NX)
        self.F[IP, IV] = np.eye(3) * DT

    def predict(self, accel, gyro, phi, theta):
        x, cfg = self.x, self.cfg
        psi = x[IYAW]
        cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
        # R = Rz(psi) Ry(theta) Rx(phi) (body -> NED) and dR/dpsi, sharing the trigonometry
        a_ = sf * st
        b_ = cf * st
        R = np.array([[ct * cp, a_ * cp - cf * sp, b_ * cp + sf * sp],
                      [ct * sp, a_ * sp + cf * cp, b_ * sp - sf * cp],
                      [-st, sf * ct, cf * ct]])
        fb = accel - x[IBA]
        a = _ZERO3 if cfg.cv_model else R @ fb + _GVEC
        c = cf / ct
        x[IP] += x[IV] * DT + 0.5 * a * DT * DT
        x[IV] += a * DT
        x[IYAW] = _wrap(psi + (gyro[1] * sf / ct + (gyro[2] - x[IBG]) * c) * DT)
        F = self.F
        if not cfg.cv_model:
            # d(R fb)/dpsi = [-(row1 . fb), row0 . fb, 0]
            F[IV, IYAW] = np.array([-(R[1] @ fb), R[0] @ fb, 0.0]) * DT
            F[IV, IBA] = -R * DT
        F[IYAW, IBG] = -c * DT
        self.P = F @ self.P @ F.T + self.Q
        return a

    def fuse(self, i: int, nu: float, r: float):
        """Scalar update of direct state measurement ``z = x[i]`` with innovation nu = x[i] - z."""
        P = self.P
        ph = P[:, i].copy()
        s = ph[i] + r
        k = ph / s
        self.x -= k * nu
        self.x[IYAW] = _wrap(self.x[IYAW])
        P -= np.outer(k, ph)
        self.P = 0.5 * (P + P.T)


def run_filter(traj: Trajectory, sens: Sensors, cfg: FilterConfig) -> FilterRun:
    """Run the EKF over the flight; returns states, covariances and every fusion attempt."""
    n = len(traj.t)
    ap = cfg.autopilot == "ardupilot"
    ekf = _Ekf(cfg)
    m = sens.model

    # measurement queue, keyed by sample time on the fusion horizon
    events = []
    for j, t in enumerate(sens.gnss_t):
        events.append((t - cfg.gnss_delay_s, 0, j))
    for j, t in enumerate(sens.baro_t):
        events.append((t, 1, j))
    for j, t in enumerate(sens.mag_t):
        events.append((t - cfg.mag_delay_s, 2, j))
    events.sort()
    ev_t = np.array([e[0] for e in events])
    ev_step = np.ceil(np.round(ev_t / DT, 6)).astype(int)

    logs = {s: FusionLog(s, d) for s, d in (("gnss_vel", 3), ("gnss_pos", 2), ("baro_hgt", 1), ("heading", 1))}
    xs = np.zeros((n, NX))
    ps = np.zeros((n, NX))
    a_nav = np.zeros((n, 3))
    roll, pitch = traj.euler[:, 0], traj.euler[:, 1]
    acc_mag = 0.0
    spd_acc = 0.0                                              # EKF3 gpsSpdAccuracy
    lever = np.asarray(cfg.lever_arm, float)

    # initialise from the first measurements (like EKF alignment on the ground)
    g0 = int(np.argmax(sens.gnss_t - cfg.gnss_delay_s > 0))
    ekf.x[IP] = sens.gnss_pos[g0]
    ekf.x[IP][2] = 0.0
    ekf.x[IYAW] = sens.mag_heading[0]
    baro_ref = float(np.mean(sens.baro_hgt[:5]))
    gate_v, gate_p, gate_h, gate_y = (max(cfg.gnss_vel_gate, 1.0), max(cfg.gnss_pos_gate, 1.0),
                                      max(cfg.baro_gate, 1.0), max(cfg.heading_gate, 1.0))

    e = 0
    ne = len(events)
    for k in range(n):
        if k > 0:
            a = ekf.predict(sens.imu_accel[k], sens.imu_gyro[k], roll[k], pitch[k])
            a_nav[k] = a
            acc_mag += 0.1 * (np.sqrt(a @ a) - acc_mag)          # EKF3 accNavMag: low-passed |a|
        while e < ne and ev_step[e] <= k:
            t_s, kind, j = events[e]
            e += 1
            x = ekf.x
            if kind == 0:
                rot = _rot(roll[k], pitch[k], x[IYAW])
                # velocity
                zv = sens.gnss_vel[j]
                if np.any(lever):
                    zv = zv - rot @ np.cross(traj.rate_body[k], lever)
                if ap:
                    # EKF3 FuseVelPosNED: gated against VELNE^2 + manoeuvre term on every axis, fused
                    # with the receiver's (peak-held) speed accuracy floored at VELNE / VELD
                    if j > 0:
                        spd_acc *= 1.0 - min(0.2 * (sens.gnss_t[j] - sens.gnss_t[j - 1]), 1.0)
                    spd_acc = max(spd_acc, sens.gnss_sacc[j], cfg.gnss_vel_noise)
                    r_chk = cfg.gnss_vel_noise ** 2 + (0.05 * acc_mag) ** 2
                    rv = np.array([spd_acc ** 2] * 2 + [max(spd_acc, cfg.gnss_veld_noise) ** 2])
                    rchk = np.array([r_chk] * 3)
                else:
                    sv = max(sens.gnss_sacc[j], cfg.gnss_vel_noise, 0.01)
                    rv = np.array([sv ** 2, sv ** 2, (1.5 * sv) ** 2])
                    rchk = rv
                _fuse_vector(ekf, logs["gnss_vel"], IV.start, zv, rv, rchk, gate_v, ap, t_s, k)
                # position (NE)
                zp = sens.gnss_pos[j][:2]
                if np.any(lever):
                    zp = zp - (rot @ lever)[:2]
                sp = max(sens.gnss_hacc[j], cfg.gnss_pos_noise, 0.01)
                rp = np.array([sp ** 2, sp ** 2])
                _fuse_vector(ekf, logs["gnss_pos"], 0, zp, rp, rp, gate_p, ap, t_s, k)
            elif kind == 1:
                z = -(sens.baro_hgt[j] - baro_ref)
                _fuse_vector(ekf, logs["baro_hgt"], 2, np.array([z]), np.array([cfg.baro_noise ** 2]),
                             np.array([cfg.baro_noise ** 2]), gate_h, ap, t_s, k)
            else:
                z = sens.mag_heading[j]
                _fuse_vector(ekf, logs["heading"], IYAW, np.array([z]), np.array([cfg.heading_noise ** 2]),
                             np.array([cfg.heading_noise ** 2]), gate_y, ap, t_s, k, angle=True)
        xs[k] = ekf.x
        ps[k] = np.diag(ekf.P)
    return FilterRun(config=cfg, t=traj.t.copy(), x=xs, p_diag=ps, a_nav=a_nav,
                     fusions={s: lg.arrays() for s, lg in logs.items()}, baro_ref=baro_ref)


def _fuse_vector(ekf: _Ekf, log: FusionLog, i0: int, z, r, r_chk, gate, pooled, t_s, k, angle=False):
    """Gate and sequentially fuse a direct measurement of states i0..i0+len(z)-1."""
    d = len(z)
    idx = np.arange(i0, i0 + d)
    pred = ekf.x[idx]
    nu = pred - z
    if angle:
        nu = _wrap(nu)
    pdiag = ekf.P[idx, idx]
    s = pdiag + r
    tr = nu ** 2 / (gate ** 2 * s)
    if pooled and d > 1:
        s_chk = pdiag + r_chk
        pooled_ratio = float(np.sum(nu ** 2) / (gate ** 2 * np.sum(s_chk)))
        rejected = pooled_ratio > 1.0
    else:
        pooled_ratio = float(np.max(tr))
        rejected = bool(np.any(tr > 1.0) or not np.all(np.isfinite(tr)))
    if not rejected:
        for a in range(d):
            i = i0 + a
            nu_a = ekf.x[i] - z[a]            # re-evaluated after the previous axis' update
            if angle:
                nu_a = _wrap(nu_a)
            ekf.fuse(i, nu_a, r[a])
    log.t_sample.append(t_s)
    log.obs.append(z)
    log.obs_var.append(r)
    log.innov.append(nu)
    log.innov_var.append(s)
    log.test_ratio.append(tr)
    log.pooled_ratio.append(pooled_ratio)
    log.rejected.append(rejected)
    log.fused.append(not rejected)
    log.step.append(k)
