"""Write a simulated flight as an ArduCopter 4.4 EKF3 DataFlash log (FMT/FMTU/UNIT/MULT of a real log).

Layout as the firmware writes it: FMT records, UNIT and MULT tables, FMTU, PARM, then data.  The
EKF messages (XKF1..XKF5, XKFS, XKQ) are snapshots at the logging rate (10 Hz, or 25 Hz with
``LOG_BITMASK`` ATTITUDE_FAST), so a GNSS fusion at 5 Hz repeats for 2-5 rows; XKV1/XKV2 every
500 ms; SIM (truth) on the XKF cadence, SIM2 at 50 Hz.  XKF4 holds ``100*sqrt(test ratio)``:
SV pooled over the velocity axes, SP over N/E, SH height, SM yaw; XKF3 IVN..IVD keep the last
*fused* velocity innovation (they freeze while GNSS velocity is rejected, as in EKF3).
Scaling follows the format characters (c/C/e/E x100, L x1e7); FMTU multipliers only label.
"""

from __future__ import annotations

import struct

import numpy as np

from .dataflash_formats import FORMATS, MULTS, UNITS
from .ekf import DT, IBA, IBG, IP, IV, IYAW
from .truth import BOOT_US
from .ulog_writer import REF_LAT, REF_LON, _held, _pick, _quat, _unwrap_predict, ne_to_latlon

HEAD = b"\xa3\x95"
FIRMWARE = "ArduCopter V4.4.4 (865cffa5)"     # the reference log's firmware (message layouts match it)
_STRUCT = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "n": "4s",
           "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i", "M": "B", "q": "q", "Q": "Q"}
_SCALE = {"c": 100.0, "C": 100.0, "e": 100.0, "E": 100.0, "L": 1e7}
_NP = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "f": "<f4", "d": "<f8",
       "c": "<i2", "C": "<u2", "e": "<i4", "E": "<u4", "L": "<i4", "M": "u1", "q": "<i8", "Q": "<u8"}
_NP_RANGE = {"i1": (-128, 127), "u1": (0, 255), "<i2": (-32768, 32767), "<u2": (0, 65535),
             "<i4": (-2 ** 31, 2 ** 31 - 1), "<u4": (0, 2 ** 32 - 1)}

#: ArduCopter defaults of the parameters written (the PARM ``Default`` column).
_DEFAULTS = {"EK3_VEL_I_GATE": 500, "EK3_POS_I_GATE": 500, "EK3_HGT_I_GATE": 500, "EK3_YAW_I_GATE": 300,
             "EK3_MAG_I_GATE": 300, "EK3_VELNE_M_NSE": 0.3, "EK3_VELD_M_NSE": 0.5, "EK3_POSNE_M_NSE": 0.5,
             "EK3_ALT_M_NSE": 2.0, "EK3_YAW_M_NSE": 0.5, "EK3_MAG_M_NSE": 0.05, "COMPASS_AUTODEC": 1, "EK3_ACC_P_NSE": 0.35,
             "EK3_GYRO_P_NSE": 0.015, "EK3_ABIAS_P_NSE": 0.02, "EK3_GBIAS_P_NSE": 0.001, "EK3_HGT_DELAY": 60,
             "GPS_DELAY_MS": 0, "EK3_MAG_CAL": 3, "LOG_BITMASK": 176126, "GPS_RATE_MS": 200}


class _Writer:
    def __init__(self):
        self.chunks: list[tuple[np.ndarray, bytes]] = []      # (time_us per record, packed records)
        self.head: list[bytes] = []

    def record(self, name: str, *values) -> bytes:
        typ, length, fmt, cols, _, _ = FORMATS[name]
        vals = []
        for ch, v in zip(fmt, values):
            if ch in "nNZ":
                v = v.encode() if isinstance(v, str) else v
            elif ch in _SCALE:
                v = int(round(v * _SCALE[ch]))
            elif ch in "bBhHiIMqQ":
                v = int(v)
            vals.append(v)
        body = struct.pack("<" + "".join(_STRUCT[c] for c in fmt), *vals)
        assert len(body) + 3 == length, name
        return HEAD + bytes([typ]) + body

    def header(self):
        for name in FORMATS:
            typ, length, fmt, cols, _, _ = FORMATS[name]
            self.head.append(self.record("FMT", typ, length, name, fmt, cols))
        for uid, lab in UNITS:
            self.head.append(self.record("UNIT", 0, ord(uid), lab))
        for mid, mul in MULTS:
            self.head.append(self.record("MULT", 0, ord(mid), mul))
        for name in FORMATS:
            typ, _, _, _, units, mults = FORMATS[name]
            if units is not None:
                self.head.append(self.record("FMTU", 0, typ, units, mults))

    def table(self, name: str, time_us: np.ndarray, **cols):
        """Pack many records of ``name`` at once; ``cols`` are physical values (scaled here)."""
        typ, length, fmt, colnames, _, _ = FORMATS[name]
        names = colnames.split(",")
        n = len(time_us)
        if n == 0:
            return
        dt = np.dtype([("h0", "u1"), ("h1", "u1"), ("t", "u1")] +
                      [(c, _NP[ch] if ch in _NP else f"S{ {'n': 4, 'N': 16, 'Z': 64}[ch]}") for c, ch in zip(names, fmt)])
        assert dt.itemsize == length, name
        arr = np.zeros(n, dt)
        arr["h0"], arr["h1"], arr["t"] = 0xA3, 0x95, typ
        arr["TimeUS"] = time_us
        for c, v in cols.items():
            ch = fmt[names.index(c)]
            if ch in _SCALE:
                v = np.round(np.asarray(v, float) * _SCALE[ch])
            np_t = _NP.get(ch)
            if ch in "ch":
                # firmware casts (int16_t)(100 * x): saturate to int32, then keep the low 16 bits, so an
                # XKF4 ratio above 327.67 comes out negative exactly as in a real log
                v = np.clip(np.nan_to_num(np.asarray(v, float)), -2 ** 31, 2 ** 31 - 1).astype(np.int64)
                v = ((v + 2 ** 15) % 2 ** 16) - 2 ** 15
            elif np_t in _NP_RANGE:
                lo, hi = _NP_RANGE[np_t]
                v = np.clip(np.nan_to_num(np.asarray(v, float)), lo, hi)
            arr[c] = v
        self.chunks.append((np.asarray(time_us, np.int64), arr))

    def event(self, name: str, t_us: int, *values):
        rec = self.record(name, t_us, *values)
        self.chunks.append((np.array([t_us], np.int64), np.frombuffer(rec, np.dtype((np.void, len(rec))))))

    def write(self, path: str):
        times = np.concatenate([c[0] for c in self.chunks])
        recs = []
        for _, arr in self.chunks:
            raw = arr.tobytes()
            sz = arr.dtype.itemsize
            recs.extend(raw[i:i + sz] for i in range(0, len(raw), sz))
        order = np.argsort(times, kind="stable")
        with open(path, "wb") as fh:
            fh.write(b"".join(self.head))
            fh.write(b"".join(recs[i] for i in order))


def ardupilot_parameters(res, rate: str) -> dict[str, float]:
    c = res.run.config
    m = res.sensors.model
    return {
        "AHRS_EKF_TYPE": 3, "EK2_ENABLE": 0, "EK3_ENABLE": 1, "EK3_IMU_MASK": 1, "EK3_PRIMARY": 0,
        "EK3_LOG_LEVEL": 0, "EK3_MAG_CAL": 2, "EK3_SRC1_POSXY": 3, "EK3_SRC1_VELXY": 3, "EK3_SRC1_POSZ": 1,
        "EK3_SRC1_VELZ": 3, "EK3_SRC1_YAW": 1, "EK3_GLITCH_RAD": 25,
        "EK3_VEL_I_GATE": round(c.gnss_vel_gate * 100), "EK3_POS_I_GATE": round(c.gnss_pos_gate * 100),
        "EK3_HGT_I_GATE": round(c.baro_gate * 100), "EK3_YAW_I_GATE": round(c.heading_gate * 100),
        "EK3_MAG_I_GATE": 300,
        "EK3_VELNE_M_NSE": c.gnss_vel_noise, "EK3_VELD_M_NSE": c.gnss_veld_noise,
        "EK3_POSNE_M_NSE": c.gnss_pos_noise, "EK3_ALT_M_NSE": c.baro_noise, "EK3_YAW_M_NSE": c.heading_noise,
        "EK3_MAG_M_NSE": 0.05, "COMPASS_DEC": 0.0, "COMPASS_AUTODEC": 0, "EK3_ACC_P_NSE": c.acc_noise, "EK3_GYRO_P_NSE": c.gyr_noise,
        "EK3_ABIAS_P_NSE": c.acc_b_noise, "EK3_GBIAS_P_NSE": c.gyr_b_noise, "EK3_HGT_DELAY": 0,
        "GPS_TYPE": 1, "GPS_DELAY_MS": round(c.gnss_delay_s * 1000), "GPS_RATE_MS": round(1000 / m.gnss_rate_hz),
        "GPS_POS1_X": c.lever_arm[0], "GPS_POS1_Y": c.lever_arm[1], "GPS_POS1_Z": c.lever_arm[2],
        "INS_POS1_X": 0, "INS_POS1_Y": 0, "INS_POS1_Z": 0,
        "LOG_BITMASK": 176127 if rate == "25hz" else 176126, "FRAME_CLASS": 1, "FRAME_TYPE": 1,
    }


def write_dataflash(res, path: str, rate: str, label: dict) -> None:
    run, traj, sens = res.run, res.traj, res.sensors
    cfg = run.config
    w = _Writer()
    w.header()
    n = len(run.t)
    t_us = BOOT_US + np.round(run.t * 1e6).astype(np.int64)
    h = max(1, int(round(cfg.horizon_s / DT)))
    step_log = 4 if rate == "25hz" else 10
    rows = np.arange(h, n, step_log)          # log ticks (current time); the fusion horizon is rows - h
    tl = t_us[rows]
    dl = rows - h
    nr = len(rows)
    zeros = np.zeros(nr)

    # parameters first (the firmware writes them at log start)
    for name, val in ardupilot_parameters(res, rate).items():
        w.head.append(w.record("PARM", BOOT_US, name, float(val), float(_DEFAULTS.get(name, val))))
    w.event("VER", BOOT_US, 3, 65535, 4, 4, 4, 255, 2254241701, FIRMWARE, 0, 2)
    for i, text in enumerate([FIRMWARE, "Frame: QUAD/X",
                              f"ekf-auditor simulated flight: scenario={label['scenario']} seed={label['seed']}",
                              "EKF3 IMU0 initialised", "EKF3 IMU0 tilt alignment complete",
                              "EKF3 IMU0 MAG0 initial yaw alignment complete", "EKF3 IMU0 origin set",
                              "EKF3 IMU0 is using GPS"]):
        w.event("MSG", BOOT_US + 1000 * (i + 1), text)
    w.event("MODE", BOOT_US + 20_000, 5, 5, 1)                                   # Loiter
    amsl = sens.model.baro_amsl
    for typ in (0, 1):
        w.event("ORGN", BOOT_US + 1_000_000, typ, REF_LAT, REF_LON, amsl)
    t_take = BOOT_US + int(traj.takeoff_s * 1e6)
    t_land = BOOT_US + int(traj.land_s * 1e6)
    end = int(t_us[-1])
    for t, ev in ((t_take - 2_000_000, 10), (t_take - 1_900_000, 15), (t_take + 500_000, 28),
                  (min(end, t_land + 1_000_000), 18), (min(end, t_land + 2_000_000), 11)):
        w.event("EV", int(max(t, BOOT_US + 30_000)), ev)

    # output predictor (current time) for XKF1/ATT; fusion-horizon values for XKF3/4
    p_now, v_now = run.output_predictor()
    yaw_now = _unwrap_predict(run, traj)
    roll, pitch = np.degrees(traj.euler[rows, 0]), np.degrees(traj.euler[rows, 1])
    yaw_deg = np.degrees(yaw_now[rows]) % 360.0
    w.table("XKF1", tl, C=zeros, Roll=roll, Pitch=pitch, Yaw=yaw_deg, VN=v_now[rows, 0], VE=v_now[rows, 1],
            VD=v_now[rows, 2], dPD=v_now[rows, 2], PN=p_now[rows, 0], PE=p_now[rows, 1], PD=p_now[rows, 2],
            GX=zeros, GY=zeros, GZ=np.degrees(run.x[dl, IBG]), OH=np.full(nr, amsl))
    ba = run.x[dl, IBA]
    w.table("XKF2", tl, C=zeros, AX=ba[:, 0], AY=ba[:, 1], AZ=ba[:, 2])
    f = run.fusions
    hv = _held(f["gnss_vel"]["step"], dl)
    fused_v = np.flatnonzero(f["gnss_vel"]["fused"])
    hv_fused = _held(f["gnss_vel"]["step"][fused_v], dl)           # IVN..IVD: last *fused* velocity sample
    iv = _pick(f["gnss_vel"]["innov"][fused_v], hv_fused)
    hp = _held(f["gnss_pos"]["step"], dl)
    ip = _pick(f["gnss_pos"]["innov"], hp)
    hb = _held(f["baro_hgt"]["step"], dl)
    ib = _pick(f["baro_hgt"]["innov"][:, 0], hb)
    hy = _held(f["heading"]["step"], dl)
    iy = _pick(f["heading"]["innov"][:, 0], hy)
    vel_tr = _pick(f["gnss_vel"]["pooled_ratio"], hv)
    pos_tr = _pick(f["gnss_pos"]["pooled_ratio"], hp)
    hgt_tr = _pick(f["baro_hgt"]["pooled_ratio"], hb)
    yaw_tr = _pick(f["heading"]["pooled_ratio"], hy)
    w.table("XKF3", tl, C=zeros, IVN=iv[:, 0], IVE=iv[:, 1], IVD=iv[:, 2], IPN=ip[:, 0], IPE=ip[:, 1], IPD=ib,
            IYAW=np.degrees(iy), ErSc=np.maximum(0.5 * (vel_tr + pos_tr), hgt_tr))
    in_air = traj.in_air[rows]
    ss = (1 | 2 | 4 | 8 | 16 | 32 | 256 | 512 | 8192 | 32768 | 65536) + in_air.astype(int) * 1024
    w.table("XKF4", tl, C=zeros, SV=np.sqrt(vel_tr), SP=np.sqrt(pos_tr), SH=np.sqrt(hgt_tr), SM=np.sqrt(yaw_tr),
            errRP=np.full(nr, 0.005), TS=np.full(nr, 48), SS=ss, PI=zeros)
    w.table("XKF5", tl, C=zeros, HAGL=-p_now[rows, 2], Herr=np.full(nr, 0.5),
            eAng=np.full(nr, 1e-4), eVel=np.full(nr, 1e-3), ePos=np.full(nr, 1e-3))
    w.table("XKFS", tl, C=zeros)
    q = _quat(traj.euler[rows, 0], traj.euler[rows, 1], yaw_now[rows])
    w.table("XKQ", tl, C=zeros, Q1=q[:, 0], Q2=q[:, 1], Q3=q[:, 2], Q4=q[:, 3])
    w.table("ATT", tl, DesRoll=roll, Roll=roll, DesPitch=pitch, Pitch=pitch, DesYaw=yaw_deg, Yaw=yaw_deg,
            ErrRP=np.full(nr, 0.01), ErrYaw=np.full(nr, 0.01), AEKF=np.full(nr, 3))
    # the GSF yaw (XKY0, on the XKF cadence): composite yaw and its 1-sigma in degrees, 0/0 before convergence
    gi = np.searchsorted(sens.gsf_t, run.t[rows], side="right") - 1
    gy = np.where(gi >= 0, sens.gsf_yaw[np.clip(gi, 0, None)], np.nan)
    conv = np.isfinite(gy)
    ycd = np.where(conv, np.degrees(np.nan_to_num(gy)) % 360.0, 0.0)
    w.table("XKY0", tl, C=zeros, YC=ycd, YCS=np.where(conv, np.degrees(sens.model.gsf_sigma), 0.0),
            **{f"Y{i}": ycd for i in range(5)}, **{f"W{i}": np.full(nr, 0.2) for i in range(5)})
    # covariance diagonal at the fusion horizon, every 500 ms; EKF3 bias states are per-dt (delta) units
    kv = rows[::max(1, 500 // (step_log * 10))]
    pv = run.p_diag[kv - h]
    vcols = {f"V{i:02d}": zeros[: len(kv)] for i in range(24)}
    vcols["V00"] = np.full(len(kv), 1e-6)
    vcols["V01"] = np.full(len(kv), 1e-6)
    vcols["V02"] = np.full(len(kv), 1e-6)
    vcols["V03"] = pv[:, IYAW] / 4.0                   # quaternion q3 variance ~ (d_psi / 2)^2 near level
    for i in range(3):
        vcols[f"V{4 + i:02d}"] = pv[:, IV.start + i]
        vcols[f"V{7 + i:02d}"] = pv[:, IP.start + i]
        vcols[f"V{13 + i:02d}"] = pv[:, IBA.start + i] * DT ** 2
    vcols["V12"] = pv[:, IBG] * DT ** 2
    w.table("XKV1", t_us[kv], C=zeros[: len(kv)], **{k: v for k, v in vcols.items() if int(k[1:]) < 12})
    w.table("XKV2", t_us[kv], C=zeros[: len(kv)], **{k: v for k, v in vcols.items() if int(k[1:]) >= 12})

    # truth: SIM on the XKF cadence, SIM2 at 50 Hz (home = origin)
    lat_t, lon_t = ne_to_latlon(traj.pos[rows, 0], traj.pos[rows, 1])
    qt = _quat(*traj.euler[rows].T)
    w.table("SIM", tl, Roll=roll, Pitch=pitch, Yaw=np.degrees(traj.euler[rows, 2]) % 360.0,
            Alt=amsl - traj.pos[rows, 2], Lat=lat_t, Lng=lon_t, Q1=qt[:, 0], Q2=qt[:, 1], Q3=qt[:, 2], Q4=qt[:, 3])
    r2 = np.arange(0, n, 2)
    w.table("SIM2", t_us[r2], PN=traj.pos[r2, 0], PE=traj.pos[r2, 1], PD=traj.pos[r2, 2], VN=traj.vel[r2, 0],
            VE=traj.vel[r2, 1], VD=traj.vel[r2, 2])

    # sensors
    ri = np.arange(0, n, 4)                      # IMU at 25 Hz (MASK_LOG_IMU)
    w.table("IMU", t_us[ri], GyrX=sens.imu_gyro[ri, 0], GyrY=sens.imu_gyro[ri, 1], GyrZ=sens.imu_gyro[ri, 2],
            AccX=sens.imu_accel[ri, 0], AccY=sens.imu_accel[ri, 1], AccZ=sens.imu_accel[ri, 2],
            T=np.full(len(ri), 45.0), GH=np.ones(len(ri)), AH=np.ones(len(ri)), GHz=np.full(len(ri), 1000),
            AHz=np.full(len(ri), 1000))
    g_us = BOOT_US + np.round(sens.gnss_t * 1e6).astype(np.int64)
    ok = g_us <= end
    gp, gv = sens.gnss_pos[ok], sens.gnss_vel[ok]
    lat, lon = ne_to_latlon(gp[:, 0], gp[:, 1])
    gms = 345_600_000 + (g_us[ok] // 1000)
    w.table("GPS", g_us[ok], Status=np.full(ok.sum(), 3), GMS=gms, GWk=np.full(ok.sum(), 2413),
            NSats=np.full(ok.sum(), 14), HDop=np.full(ok.sum(), 0.8), Lat=lat, Lng=lon, Alt=amsl - gp[:, 2],
            Spd=np.hypot(gv[:, 0], gv[:, 1]), GCrs=np.degrees(np.arctan2(gv[:, 1], gv[:, 0])) % 360.0,
            VZ=gv[:, 2], U=np.ones(ok.sum()))
    w.table("GPA", g_us[ok], VDop=np.full(ok.sum(), 1.1), HAcc=sens.gnss_hacc[ok], VAcc=sens.gnss_vacc[ok],
            SAcc=sens.gnss_sacc[ok], VV=np.ones(ok.sum()), SMS=g_us[ok] // 1000,
            Delta=np.full(ok.sum(), round(1000 / sens.model.gnss_rate_hz)))
    b_us = BOOT_US + np.round(sens.baro_t * 1e6).astype(np.int64)
    okb = b_us <= end
    alt = sens.baro_hgt[okb] - run.baro_ref
    press = 101325.0 * (1 - 2.25577e-5 * sens.baro_hgt[okb]) ** 5.25588
    crt = np.gradient(alt, sens.baro_t[okb]) if okb.sum() > 1 else np.zeros(okb.sum())
    w.table("BARO", b_us[okb], Alt=alt, Press=press, Temp=np.full(okb.sum(), 35.0), CRt=crt,
            SMS=b_us[okb] // 1000, Health=np.ones(okb.sum()))
    w.write(path)
