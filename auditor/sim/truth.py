"""Truth: a multicopter flight and the raw sensors it would produce.

Trajectory (NED, metres, 100 Hz): on the ground, take-off climb, hover, then random legs
(accelerate to 5-15 m/s, fly straight, coordinated turn at 10-30 deg/s, sometimes stop and hover),
descent and landing.  The commanded speed/course/climb profile is passed through a critically damped
second-order filter (natural frequency ``W_N``) so velocity, acceleration and jerk are continuous,
as a real position controller would fly it.

Attitude follows from the acceleration: the thrust axis is along ``-(a - g)`` (specific force), the
heading is the course over ground while moving, so a turn is a coordinated (banked) turn.

Sensors (``Sensors``) sample this truth:

* IMU at the truth rate: ``gyro = w_b + b_g + n_g``, ``accel = R_nb^T (a - g) + b_a + n_a``.
* GNSS at 5-10 Hz (position noise white, or Gauss-Markov with ``gnss_pos_corr_s``), arriving ``lag`` seconds after the instant it describes, antenna at ``lever_arm``
  (body frame): ``p = p(t-lag) + R r + n_p + glitch``, ``v = v(t-lag) + R (w x r) + n_v``.
* Barometer at 20 Hz: ``h = -p_D + n_b + drift * t``.
* Magnetometer heading at 10 Hz: ``psi = psi(t-lag) + bias + n_psi``.
* The autopilot's compass-free Gaussian-sum yaw estimator (GSF, ``yaw_estimator_status`` /
  ``XKY0``), modelled by its output rather than re-implemented: ``psi_gsf = psi + e`` at 5 Hz with
  ``e`` first-order Gauss-Markov (``gsf_sigma``, ``gsf_corr_s``: a bank of GNSS-velocity yaw filters
  wanders slowly), valid from 5 s after the vehicle first flies faster than 3 m/s (it needs
  horizontal acceleration to converge), its reported variance ``gsf_sigma**2``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

G = 9.80665
DT = 0.01          # truth / IMU / filter step (100 Hz)
W_N = 1.6          # rad/s, bandwidth of the simulated position controller
BOOT_US = 20_000_000   # log clock of simulation time 0: logs start 20 s after boot, like real ones


@dataclass
class Trajectory:
    t: np.ndarray          # (n,) s
    pos: np.ndarray        # (n, 3) NED m
    vel: np.ndarray        # (n, 3) m/s
    acc: np.ndarray        # (n, 3) m/s^2
    euler: np.ndarray      # (n, 3) roll, pitch, yaw rad
    rate_body: np.ndarray  # (n, 3) rad/s
    rot: np.ndarray        # (n, 3, 3) body -> NED
    in_air: np.ndarray     # (n,) bool
    takeoff_s: float
    land_s: float

    @property
    def dt(self) -> float:
        return DT


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _commands(duration: float, rng: np.random.Generator, aggressiveness: float):
    """Piecewise commands (speed, course rate, climb rate) per step, plus take-off/landing times."""
    n = int(round(duration / DT))
    speed = np.zeros(n)
    course_rate = np.zeros(n)
    vdown = np.zeros(n)
    ground0 = min(8.0, 0.08 * duration)
    cruise_alt = float(rng.uniform(25.0, 40.0)) if duration >= 90 else 12.0
    climb_rate = 2.0
    climb_s = cruise_alt / climb_rate
    descent_rate = 1.5
    descent_s = cruise_alt / descent_rate
    ground1 = min(6.0, 0.05 * duration)
    takeoff = ground0
    land_start = duration - ground1 - descent_s - 3.0     # 3 s settle margin for the 2nd-order lag
    if land_start - (takeoff + climb_s) < 5.0:
        raise ValueError(f"duration {duration:.0f} s is too short for a flight (need >= 60 s)")

    def idx(ts):
        return int(np.clip(round(ts / DT), 0, n))

    vdown[idx(takeoff):idx(takeoff + climb_s)] = -climb_rate
    vdown[idx(land_start):idx(land_start + descent_s)] = descent_rate
    t = takeoff + climb_s + 3.0            # hover after the climb
    vmax = min(15.0, 5.0 + 10.0 * aggressiveness)
    while t < land_start - 6.0:
        v = float(rng.uniform(5.0, vmax))
        straight = float(rng.uniform(6.0, 15.0))
        rate = np.radians(rng.uniform(10.0, 30.0)) * rng.choice([-1.0, 1.0])
        angle = np.radians(rng.uniform(60.0, 180.0))
        turn = angle / abs(rate)
        end = min(t + straight + turn, land_start - 6.0)
        speed[idx(t):idx(end)] = v
        course_rate[idx(t + straight):idx(end)] = rate
        t = end
        if rng.uniform() < 0.35 and t < land_start - 12.0:        # stop and hover
            t += float(rng.uniform(3.0, 6.0))
    return n, speed, course_rate, vdown, takeoff, land_start + descent_s


def _second_order(cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Critically damped 2nd-order response y'' = w^2 (u - y) - 2 w y'; returns y and y'."""
    y = np.zeros_like(cmd)
    yd = np.zeros_like(cmd)
    y[0] = cmd[0]
    w = W_N
    for k in range(1, len(cmd)):
        ydd = w * w * (cmd[k - 1] - y[k - 1]) - 2 * w * yd[k - 1]
        yd[k] = yd[k - 1] + ydd * DT
        y[k] = y[k - 1] + yd[k] * DT
    return y, yd


def make_trajectory(duration: float, rng: np.random.Generator, aggressiveness: float = 1.0) -> Trajectory:
    n, speed, course_rate, vdown, takeoff, land = _commands(duration, rng, aggressiveness)
    course0 = float(rng.uniform(-np.pi, np.pi))
    course = course0 + np.cumsum(course_rate) * DT
    vn_cmd = np.stack([speed * np.cos(course), speed * np.sin(course), vdown], axis=1)
    vel = np.zeros((n, 3))
    acc = np.zeros((n, 3))
    for i in range(3):
        vel[:, i], acc[:, i] = _second_order(vn_cmd[:, i])
    # p, v, a stay exactly consistent (no clamping): the climb and descent commands integrate to the
    # same height, so the flight ends on the ground (|p_D| < a few cm) without forcing it there.
    pos = np.cumsum(vel, axis=0) * DT
    t = np.arange(n) * DT
    in_air = (t >= takeoff) & (t <= land + 1.0) & (pos[:, 2] < -0.2)

    # heading: course over ground when moving, held in hover; smoothed like the velocity
    hspeed = np.hypot(vel[:, 0], vel[:, 1])
    yaw_cmd = np.empty(n)
    last = course0
    for k in range(n):
        if hspeed[k] > 2.0:
            c = np.arctan2(vel[k, 1], vel[k, 0])
            last = last + _wrap(c - last)
        yaw_cmd[k] = last
    yaw, _ = _second_order(yaw_cmd)

    # attitude from specific force: thrust axis z_b = -(a - g)/|a - g|
    f = acc - np.array([0.0, 0.0, G])
    zb = -f / np.linalg.norm(f, axis=1, keepdims=True)
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], axis=1)
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=1, keepdims=True)
    xb = np.cross(yb, zb)
    rot = np.stack([xb, yb, zb], axis=2)             # columns are body axes in NED
    roll = np.arctan2(rot[:, 2, 1], rot[:, 2, 2])
    pitch = -np.arcsin(np.clip(rot[:, 2, 0], -1, 1))
    yaw_e = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    # body rates from successive rotations: skew(w) dt ~ R_k^T R_{k+1} - I
    d = np.einsum("nji,njk->nik", rot[:-1], rot[1:])
    w = np.stack([d[:, 2, 1] - d[:, 1, 2], d[:, 0, 2] - d[:, 2, 0], d[:, 1, 0] - d[:, 0, 1]], axis=1) / (2 * DT)
    rate = np.vstack([w, w[-1:]])
    return Trajectory(t=t, pos=pos, vel=vel, acc=acc, euler=np.stack([roll, pitch, yaw_e], axis=1),
                      rate_body=rate, rot=rot, in_air=in_air, takeoff_s=takeoff, land_s=land)


#: glitch bursts start and end at least this long after take-off and before touch-down
GLITCH_AIR_MARGIN_S = 3.0


@dataclass
class SensorModel:
    """True sensor behaviour (what the hardware does, not what the filter assumes)."""

    gnss_rate_hz: float = 5.0
    gnss_lag_s: float = 0.110
    gnss_pos_sigma: float = 0.5         # m, horizontal; vertical is 1.5x
    gnss_vel_sigma: float = 0.3         # m/s, horizontal; vertical is 1.5x
    gnss_pos_corr_s: float = 0.0        # > 0: position noise is first-order Gauss-Markov with this time constant
    lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    glitch_rate_per_min: float = 0.0    # GNSS multipath bursts
    glitch_len_s: float = 2.0
    glitch_jump_m: float = 0.0
    baro_rate_hz: float = 20.0
    baro_sigma: float = 1.0
    baro_drift_m_s: float = 0.0
    baro_amsl: float = 488.0
    mag_rate_hz: float = 10.0
    mag_lag_s: float = 0.0
    heading_sigma: float = 0.05         # rad
    heading_bias: float = 0.0           # rad
    gsf_sigma: float = 0.05             # rad, error of the compass-free GSF yaw estimate
    gsf_corr_s: float = 10.0            # s, its correlation time
    accel_sigma: float = 0.30           # m/s^2 per 100 Hz sample (vibration included)
    gyro_sigma: float = 0.010           # rad/s per sample
    accel_bias_sigma: float = 0.05      # m/s^2, turn-on bias spread
    gyro_bias_sigma: float = 0.002      # rad/s
    # claimed accuracies reported by the receiver (what the filter is told)
    gnss_hacc_claim: float | None = None
    gnss_sacc_claim: float | None = None


@dataclass
class Sensors:
    model: SensorModel
    imu_accel: np.ndarray               # (n, 3) m/s^2 body
    imu_gyro: np.ndarray                # (n, 3) rad/s body
    gnss_t: np.ndarray                  # (m,) arrival time s
    gnss_pos: np.ndarray                # (m, 3) NED m (antenna)
    gnss_vel: np.ndarray                # (m, 3)
    gnss_hacc: np.ndarray               # (m,) m, reported
    gnss_vacc: np.ndarray
    gnss_sacc: np.ndarray
    gnss_glitch: np.ndarray             # (m,) bool, sample carries a glitch
    baro_t: np.ndarray
    baro_hgt: np.ndarray                # (k,) m AMSL
    mag_t: np.ndarray
    mag_heading: np.ndarray             # (j,) rad
    gsf_t: np.ndarray = field(default_factory=lambda: np.zeros(0))      # GSF yaw output times, s
    gsf_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))    # rad, NaN while not converged
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    glitch_bursts: list = field(default_factory=list)   # [(start_s, end_s, jump_m)] of the injected bursts


def _interp(traj_t, values, t):
    t = np.clip(t, traj_t[0], traj_t[-1])
    if values.ndim == 1:
        return np.interp(t, traj_t, values)
    return np.stack([np.interp(t, traj_t, values[:, i]) for i in range(values.shape[1])], axis=1)


def make_sensors(traj: Trajectory, m: SensorModel, rng: np.random.Generator) -> Sensors:
    n = len(traj.t)
    ba = rng.normal(0, m.accel_bias_sigma, 3)
    bg = rng.normal(0, m.gyro_bias_sigma, 3)
    f_n = traj.acc - np.array([0.0, 0.0, G])
    f_b = np.einsum("nji,nj->ni", traj.rot, f_n)
    accel = f_b + ba + rng.normal(0, m.accel_sigma, (n, 3))
    gyro = traj.rate_body + bg + rng.normal(0, m.gyro_sigma, (n, 3))

    t_end = traj.t[-1]
    gt = np.arange(1.0, t_end, 1.0 / m.gnss_rate_hz)
    ts = gt - m.gnss_lag_s                               # instant the fix describes
    p = _interp(traj.t, traj.pos, ts)
    v = _interp(traj.t, traj.vel, ts)
    k = np.clip(np.round(ts / DT).astype(int), 0, n - 1)
    r = np.asarray(m.lever_arm, float)
    if np.any(r):
        rot = traj.rot[k]
        p = p + rot @ r
        v = v + np.einsum("nij,nj->ni", rot, np.cross(traj.rate_body[k], r))
    sp = np.array([m.gnss_pos_sigma, m.gnss_pos_sigma, 1.5 * m.gnss_pos_sigma])
    sv = np.array([m.gnss_vel_sigma, m.gnss_vel_sigma, 1.5 * m.gnss_vel_sigma])
    white = rng.normal(0, 1, p.shape)
    if m.gnss_pos_corr_s > 0:
        # Gauss-Markov: e_k = phi e_{k-1} + sqrt(1 - phi^2) w_k keeps the stationary sigma, adds memory
        phi = np.exp(-1.0 / (m.gnss_rate_hz * m.gnss_pos_corr_s))
        e = np.empty_like(white)
        e[0] = white[0]
        for j in range(1, len(e)):
            e[j] = phi * e[j - 1] + np.sqrt(1 - phi * phi) * white[j]
        white = e
    p = p + white * sp
    v = v + rng.normal(0, 1, v.shape) * sv
    glitch = np.zeros(len(gt), bool)
    bursts = []
    if m.glitch_rate_per_min > 0 and m.glitch_jump_m > 0:
        # bursts while airborne (GLITCH_AIR_MARGIN_S clear of take-off and touch-down, where the audit
        # looks), Poisson in number but at least one: a flight with the fault carries it
        airborne = traj.t[traj.in_air]
        t0, t1 = (airborne[0], airborne[-1]) if len(airborne) else (0.0, t_end)
        t0, t1 = t0 + GLITCH_AIR_MARGIN_S, max(t0 + GLITCH_AIR_MARGIN_S, t1 - GLITCH_AIR_MARGIN_S)
        nb = max(1, rng.poisson(m.glitch_rate_per_min * (t1 - t0) / 60.0))
        for start in rng.uniform(t0, max(t0, t1 - m.glitch_len_s), nb):
            sel = (gt >= start) & (gt < start + m.glitch_len_s)
            ang = rng.uniform(-np.pi, np.pi)
            jump = m.glitch_jump_m * rng.uniform(0.7, 1.3)
            p[sel, 0] += jump * np.cos(ang)
            p[sel, 1] += jump * np.sin(ang)
            glitch |= sel
            bursts.append((float(start), float(start + m.glitch_len_s), float(jump)))
    hacc = np.full(len(gt), m.gnss_hacc_claim if m.gnss_hacc_claim is not None else m.gnss_pos_sigma)
    sacc = np.full(len(gt), m.gnss_sacc_claim if m.gnss_sacc_claim is not None else m.gnss_vel_sigma)

    bt = np.arange(0.5, t_end, 1.0 / m.baro_rate_hz)
    bh = (m.baro_amsl - _interp(traj.t, traj.pos[:, 2], bt) + m.baro_drift_m_s * bt
          + rng.normal(0, m.baro_sigma, len(bt)))

    mt = np.arange(0.5, t_end, 1.0 / m.mag_rate_hz)
    yaw_unwrapped = np.unwrap(traj.euler[:, 2])
    mh = _wrap(_interp(traj.t, yaw_unwrapped, mt - m.mag_lag_s) + m.heading_bias
               + rng.normal(0, m.heading_sigma, len(mt)))
    # GSF output (drawn last: the other sensors' draws do not depend on it)
    yt = np.arange(0.5, t_end, 0.2)
    phi = np.exp(-0.2 / m.gsf_corr_s)
    e = np.empty(len(yt))
    w = rng.normal(0, m.gsf_sigma, len(yt))
    if len(yt):
        e[0] = w[0]
        for j in range(1, len(yt)):
            e[j] = phi * e[j - 1] + np.sqrt(1 - phi * phi) * w[j]
    fast = np.flatnonzero(traj.in_air & (np.hypot(traj.vel[:, 0], traj.vel[:, 1]) > 3.0))
    t_conv = traj.t[fast[0]] + 5.0 if len(fast) else np.inf
    gy = np.where(yt >= t_conv, _wrap(_interp(traj.t, yaw_unwrapped, yt) + e), np.nan)
    return Sensors(model=m, imu_accel=accel, imu_gyro=gyro, gnss_t=gt, gnss_pos=p, gnss_vel=v,
                   gnss_hacc=hacc, gnss_vacc=1.5 * hacc, gnss_sacc=sacc, gnss_glitch=glitch, glitch_bursts=bursts,
                   baro_t=bt, baro_hgt=bh, mag_t=mt, mag_heading=mh, accel_bias=ba, gyro_bias=bg,
                   gsf_t=yt, gsf_yaw=gy)
