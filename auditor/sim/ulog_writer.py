"""Write a simulated flight as a PX4 v1.15 ULog, with the topic formats of a real PX4 log.

Written with pyulog's own writer (``pyulog.ULog.write_ulog``, pyulog >= 1.1): this module fills a
``ULog`` object's definitions (formats, info, parameters, subscriptions, logged strings) and
replaces only ``_make_data_items`` with a numpy-vectorised packer producing the same bytes, because
pyulog's per-field ``struct.pack`` loop takes minutes on a full-rate SITL log.  Trailing
``_padding0`` fields are declared in the formats but not written, as the PX4 logger does.

Logging modes (``rate``):

* ``full`` (SITL / replay profile): every aid-source fusion is logged; estimator snapshot topics
  (``estimator_innovations``, ``..._variances``, ``..._test_ratios``, ``estimator_states``,
  ``estimator_status``) at the 100 Hz filter rate.
* ``2hz`` (hardware default, ``logged_topics.cpp``): every ``estimator*`` topic limited to one sample
  per 500 ms (``estimator_status`` 200 ms), the logger writing the latest sample available when the
  interval has elapsed.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from pyulog import ULog

from .ekf import IBA, IBG, IP, IV, IYAW, DT
from .px4_formats import FORMATS
from .truth import BOOT_US

REF_LAT, REF_LON = 47.397742, 8.545594        # PX4 SITL default home
EARTH_R = 6378137.0
_NP = {"uint64_t": "<u8", "int64_t": "<i8", "uint32_t": "<u4", "int32_t": "<i4", "uint16_t": "<u2",
       "int16_t": "<i2", "uint8_t": "u1", "int8_t": "i1", "float": "<f4", "double": "<f8", "bool": "u1",
       "char": "i1"}


def ne_to_latlon(n, e, ref_lat=REF_LAT, ref_lon=REF_LON):
    """Flat-earth projection around the EKF origin (accurate to mm over a few km)."""
    lat = ref_lat + np.degrees(np.asarray(n) / EARTH_R)
    lon = ref_lon + np.degrees(np.asarray(e) / (EARTH_R * np.cos(np.radians(ref_lat))))
    return lat, lon


def _dtype(name: str) -> tuple[np.dtype, list[str]]:
    fields = list(FORMATS[name])
    while fields and fields[-1][2].startswith("_padding"):
        fields.pop()
    cols = [("_size", "<u2"), ("_type", "u1"), ("_id", "<u2")]
    names = []
    for typ, n, fname in fields:
        if n == 0:
            cols.append((fname, _NP[typ]))
            names.append(fname)
        else:
            for i in range(n):
                cols.append((f"{fname}[{i}]", _NP[typ]))
                names.append(f"{fname}[{i}]")
    return np.dtype(cols), names


class _SimULog(ULog):
    """A ``pyulog.ULog`` assembled in memory; ``write_ulog`` (pyulog's writer) does the file."""

    def __init__(self, start_us: int):
        super().__init__(None)
        self._file_version = 1
        self._start_timestamp = start_us
        self._compat_flags = [0] * 8
        self._incompat_flags = [0] * 8
        self._packed: list[tuple[np.ndarray, np.ndarray]] = []
        self._ids: dict[str, int] = {}

    def add_info(self, key: str, value, typ: str | None = None):
        if isinstance(value, str):
            typ = f"char[{len(value.encode())}]"
        self._msg_info_dict[key] = value
        self._msg_info_dict_types[key] = typ

    def add_topic(self, name: str, data: dict[str, np.ndarray], multi_id: int = 0):
        """``data`` maps flattened field names (``innovation[0]``) to columns; missing fields are 0."""
        n = len(data["timestamp"])
        if n == 0:
            return
        if name not in self._message_formats:
            self._message_formats[name] = SimpleNamespace(name=name, fields=list(FORMATS[name]))
        msg_id = len(self._data_list)
        self._data_list.append(SimpleNamespace(name=name, msg_id=msg_id, multi_id=multi_id))
        dt, names = _dtype(name)
        arr = np.zeros(n, dt)
        arr["_size"] = dt.itemsize - 3
        arr["_type"] = ord("D")
        arr["_id"] = msg_id
        for key, col in data.items():
            if key not in names:
                raise KeyError(f"{name} has no field {key}")
            arr[key] = col
        self._packed.append((arr, arr["timestamp"].astype(np.int64)))

    def _make_data_items(self):
        items = []
        for arr, ts in self._packed:
            raw = arr.tobytes()
            sz = arr.dtype.itemsize
            items.extend(zip(ts.tolist(), (raw[i:i + sz] for i in range(0, len(raw), sz))))
        return items


def logger_select(pub_us: np.ndarray, interval_us: int, tick_us: int = 10_000) -> np.ndarray:
    """Indices the PX4 logger writes for a topic limited to ``interval_us``.

    The logger polls every ``tick_us``; when the interval has elapsed since its last write and a new
    sample exists, it writes the *latest* one (older unwritten samples are lost).
    """
    if interval_us <= 0 or len(pub_us) == 0:
        return np.arange(len(pub_us))
    ticks = np.arange(pub_us[0], pub_us[-1] + tick_us + 1, tick_us)
    latest = np.searchsorted(pub_us, ticks, side="right") - 1
    out = []
    last_idx = -1
    next_ok = -np.inf
    for tk, li in zip(ticks.tolist(), latest.tolist()):
        if tk >= next_ok and li > last_idx:
            out.append(li)
            last_idx = li
            next_ok = tk + interval_us
    return np.asarray(out, int)


def _held(step_of_fusion: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Index of the latest fusion at or before each filter step (-1 if none yet)."""
    return np.searchsorted(step_of_fusion, steps, side="right") - 1


def _pick(values: np.ndarray, idx: np.ndarray, fill=0.0) -> np.ndarray:
    out = np.full((len(idx),) + values.shape[1:], fill, dtype=float)
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def _lpf(t_us, innov, test_ratio, tau=0.5):
    """PX4 ``updateAidSourceStatus`` filtered innovation and signed test ratio (tau 0.5 s, clamp 4)."""
    n, k = innov.shape
    fi = np.zeros_like(innov)
    ft = np.zeros_like(innov)
    last_t = None
    cur_i = np.zeros(k)
    cur_t = np.zeros(k)
    for j in range(n):
        dt = 1.0 if last_t is None else min(max((t_us[j] - last_t) * 1e-6, 0.001), 1.0)
        alpha = dt / (dt + tau)
        cur_t = cur_t + alpha * (np.sign(innov[j]) * test_ratio[j] - cur_t)
        cur_i = cur_i + alpha * (innov[j] - cur_i)
        cur_t = np.clip(cur_t, -4.0, 4.0)
        fi[j], ft[j], last_t = cur_i, cur_t, t_us[j]
    return fi, ft


def _quat(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2),
                              np.cos(yaw / 2), np.sin(yaw / 2))
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)


def px4_parameters(res) -> dict[str, float | int]:
    """EKF2 parameters exactly as the simulated filter used them (int params stay int32)."""
    c = res.run.config
    p: dict[str, float | int] = {
        "EKF2_EN": 1, "EKF2_LOG_VERBOSE": 1, "EKF2_PREDICT_US": int(DT * 1e6), "EKF2_DELAY_MAX": 200.0,
        "EKF2_GPS_CTRL": 5, "EKF2_BARO_CTRL": 1, "EKF2_HGT_REF": 0, "EKF2_MAG_TYPE": 1, "EKF2_RNG_CTRL": 0,
        "EKF2_GPS_P_GATE": c.gnss_pos_gate, "EKF2_GPS_V_GATE": c.gnss_vel_gate, "EKF2_BARO_GATE": c.baro_gate,
        "EKF2_HDG_GATE": c.heading_gate, "EKF2_MAG_GATE": 3.0, "EKF2_MAG_DECL": 0.0, "EKF2_DECL_TYPE": 0,
        "EKF2_GPS_P_NOISE": c.gnss_pos_noise, "EKF2_GPS_V_NOISE": c.gnss_vel_noise,
        "EKF2_BARO_NOISE": c.baro_noise, "EKF2_HEAD_NOISE": c.heading_noise, "EKF2_MAG_NOISE": 0.05,
        "EKF2_GPS_DELAY": round(c.gnss_delay_s * 1000.0, 3), "EKF2_MAG_DELAY": round(c.mag_delay_s * 1000.0, 3),
        "EKF2_BARO_DELAY": 0.0,
        "EKF2_ACC_NOISE": c.acc_noise, "EKF2_GYR_NOISE": c.gyr_noise,
        "EKF2_ACC_B_NOISE": c.acc_b_noise, "EKF2_GYR_B_NOISE": c.gyr_b_noise,
        "EKF2_GPS_POS_X": float(c.lever_arm[0]), "EKF2_GPS_POS_Y": float(c.lever_arm[1]),
        "EKF2_GPS_POS_Z": float(c.lever_arm[2]),
        "EKF2_IMU_POS_X": 0.0, "EKF2_IMU_POS_Y": 0.0, "EKF2_IMU_POS_Z": 0.0,
        "EKF2_NOAID_NOISE": 10.0, "EKF2_REQ_EPH": 3.0, "EKF2_REQ_EPV": 5.0, "EKF2_REQ_SACC": 0.5,
        "EKF2_REQ_NSATS": 6, "EKF2_GND_EFF_DZ": 0.0, "EKF2_GPS_CHECK": 1023,
        "EKF2_MULTI_IMU": 0,
        "MAV_TYPE": 2, "SYS_AUTOSTART": 10016, "SYS_HITL": 0,
    }
    # pyulog writes Python ints as int32 and everything else as float, like PX4's two param types
    return {k: (v if isinstance(v, int) else float(v)) for k, v in p.items()}


def write_ulog(res, path: str, rate: str, label: dict) -> None:
    run, traj, sens = res.run, res.traj, res.sensors
    cfg = run.config
    full = rate == "full"
    h_us = int(round(cfg.horizon_s * 1e6))
    n = len(run.t)
    steps = np.arange(n)
    t_us = BOOT_US + np.round(run.t * 1e6).astype(np.int64)       # sample time of each filter step
    pub_us = t_us + h_us                                           # published when the horizon reaches it
    end_us = int(t_us[-1])
    keep = pub_us <= end_us
    log = _SimULog(BOOT_US)

    log.add_info("sys_name", "PX4")
    log.add_info("ver_hw", "PX4_SITL")
    log.add_info("ver_sw", "0" * 40)                     # no PX4 git hash: not PX4 code
    log.add_info("ver_sw_release", 0x010F00FF, "uint32_t")        # v1.15.0 release
    log.add_info("ver_sw_branch", "ekf-auditor-sim")
    log.add_info("sys_os_name", "Linux")
    log.add_info("sys_toolchain", "GNU GCC")
    log.add_info("ver_data_format", 2, "uint32_t")
    log.add_info("time_ref_utc", 0, "int32_t")
    log.add_info("sys_uuid", "ekf-auditor-sim")
    log._initial_parameters = px4_parameters(res)
    log._initial_parameters["SDLOG_PROFILE"] = 3 if full else 1

    def limit(name: str, pub: np.ndarray) -> np.ndarray:
        if full:
            return np.arange(len(pub))
        return logger_select(pub, 200_000 if name == "estimator_status" else 500_000)

    # --- aid sources: one publication per fusion attempt ----------------------------------------
    lastfuse = {}
    for sensor, topic, device in (("gnss_pos", "estimator_aid_src_gnss_pos", 11010053),
                                  ("gnss_vel", "estimator_aid_src_gnss_vel", 11010053),
                                  ("baro_hgt", "estimator_aid_src_baro_hgt", 6620172)):
        f = run.fusions[sensor]
        ts = BOOT_US + np.round(f["t_sample"] * 1e6).astype(np.int64)
        pub = t_us[f["step"]] + h_us
        fused_ts = np.where(f["fused"], ts, 0)
        tlf = np.maximum.accumulate(fused_ts)
        fi, ft = _lpf(ts, f["innov"], f["test_ratio"])
        lastfuse[sensor] = tlf
        ok = pub <= end_us
        sel = limit(topic, pub[ok])
        idx = np.flatnonzero(ok)[sel]
        d = {"timestamp": pub[idx], "timestamp_sample": ts[idx], "time_last_fuse": tlf[idx],
             "device_id": np.full(len(idx), device), "estimator_instance": np.zeros(len(idx)),
             "innovation_rejected": f["rejected"][idx], "fused": f["fused"][idx]}
        obs = f["obs"][idx]
        if sensor == "gnss_pos":          # v1.15: observation is float64 lat/lon in degrees
            lat, lon = ne_to_latlon(obs[:, 0], obs[:, 1])
            obs = np.stack([lat, lon], axis=1)
        cols = {"observation": obs, "observation_variance": f["obs_var"][idx], "innovation": f["innov"][idx],
                "innovation_filtered": fi[idx], "innovation_variance": f["innov_var"][idx],
                "test_ratio": f["test_ratio"][idx], "test_ratio_filtered": ft[idx]}
        for key, v in cols.items():
            if f["innov"].shape[1] == 1:
                d[key] = v[:, 0]
            else:
                for a in range(v.shape[1]):
                    d[f"{key}[{a}]"] = v[:, a]
        log.add_topic(topic, d)

    # --- snapshot topics at the filter rate: latest value of every source, held between fusions ---
    snap = np.flatnonzero(keep)
    held = {s: _held(run.fusions[s]["step"], steps[snap]) for s in run.fusions}

    def col(sensor, key, axis):
        return _pick(run.fusions[sensor][key][:, axis], held[sensor])

    for topic, key in (("estimator_innovations", "innov"), ("estimator_innovation_variances", "innov_var"),
                       ("estimator_innovation_test_ratios", "test_ratio")):
        sel = limit(topic, pub_us[snap])
        rows = snap[sel]
        hs = {s: v[sel] for s, v in held.items()}
        d = {"timestamp": pub_us[rows], "timestamp_sample": t_us[rows],
             "gps_hvel[0]": _pick(run.fusions["gnss_vel"][key][:, 0], hs["gnss_vel"]),
             "gps_hvel[1]": _pick(run.fusions["gnss_vel"][key][:, 1], hs["gnss_vel"]),
             "gps_vvel": _pick(run.fusions["gnss_vel"][key][:, 2], hs["gnss_vel"]),
             "gps_hpos[0]": _pick(run.fusions["gnss_pos"][key][:, 0], hs["gnss_pos"]),
             "gps_hpos[1]": _pick(run.fusions["gnss_pos"][key][:, 1], hs["gnss_pos"]),
             "baro_vpos": _pick(run.fusions["baro_hgt"][key][:, 0], hs["baro_hgt"]),
             "heading": _pick(run.fusions["heading"][key][:, 0], hs["heading"])}
        log.add_topic(topic, d)

    # estimator_states: v1.15 layout, 25 states (quat, vel, pos, gyro bias, accel bias, mag, wind, terrain);
    # covariances[24] are the error-state diagonal (rot err 0-2, vel 3-5, pos 6-8, ...), shifted by one.
    sel = limit("estimator_states", pub_us[snap])
    rows = snap[sel]
    x, pd = run.x[rows], run.p_diag[rows]
    q = _quat(traj.euler[rows, 0], traj.euler[rows, 1], x[:, IYAW])
    d = {"timestamp": pub_us[rows], "timestamp_sample": t_us[rows], "n_states": np.full(len(rows), 25)}
    for i in range(4):
        d[f"states[{i}]"] = q[:, i]
    for i in range(3):
        d[f"states[{4 + i}]"] = x[:, IV.start + i]
        d[f"states[{7 + i}]"] = x[:, IP.start + i]
        d[f"states[{13 + i}]"] = x[:, IBA.start + i]
        d[f"covariances[{3 + i}]"] = pd[:, IV.start + i]
        d[f"covariances[{6 + i}]"] = pd[:, IP.start + i]
        d[f"covariances[{12 + i}]"] = pd[:, IBA.start + i]
        d[f"covariances[{9 + i}]"] = 1e-7 if i < 2 else pd[:, IBG]
    d["states[12]"] = x[:, IBG]
    d["covariances[0]"] = np.full(len(rows), 1e-5)            # tilt is taken as known (ideal AHRS)
    d["covariances[1]"] = np.full(len(rows), 1e-5)
    d["covariances[2]"] = pd[:, IYAW]
    log.add_topic("estimator_states", d)

    # estimator_status: sqrt test ratios (v1.15 get_innovation_test_status) and flags
    sel = limit("estimator_status", pub_us[snap])
    rows = snap[sel]
    hs = {s: v[sel] for s, v in held.items()}
    in_air = traj.in_air[rows]

    def sq(sensor, ax=None):
        tr = run.fusions[sensor]["test_ratio"]
        v = tr.max(axis=1) if ax is None else tr[:, ax]
        return np.sqrt(_pick(v, hs[sensor]))
    cs = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 4) | (1 << 9)
    gps_glitch = (_pick(run.fusions["gnss_vel"]["test_ratio"].max(1), hs["gnss_vel"]) > 1) | \
                 (_pick(run.fusions["gnss_pos"]["test_ratio"].max(1), hs["gnss_pos"]) > 1)
    d = {"timestamp": pub_us[rows], "timestamp_sample": t_us[rows],
         "control_mode_flags": cs | (in_air.astype(np.int64) << 7),
         "pos_horiz_accuracy": np.sqrt(run.p_diag[rows, 0] + run.p_diag[rows, 1]),
         "pos_vert_accuracy": np.sqrt(run.p_diag[rows, 2]),
         "hdg_test_ratio": sq("heading"), "vel_test_ratio": sq("gnss_vel"), "pos_test_ratio": sq("gnss_pos"),
         "hgt_test_ratio": sq("baro_hgt"),
         "tas_test_ratio": np.full(len(rows), np.nan), "hagl_test_ratio": np.full(len(rows), np.nan),
         "beta_test_ratio": np.full(len(rows), np.nan),
         "solution_status_flags": 0b1111111 | (gps_glitch.astype(int) << 10),
         "accel_device_id": np.full(len(rows), 1310988), "gyro_device_id": np.full(len(rows), 1310988),
         "baro_device_id": np.full(len(rows), 6620172), "mag_device_id": np.full(len(rows), 197388),
         "health_flags": 0, "timeout_flags": 0}
    log.add_topic("estimator_status", {k: (np.broadcast_to(v, (len(rows),)) if np.ndim(v) == 0 else v)
                                       for k, v in d.items()})

    # estimator_status_flags: ~1 Hz and on change of in_air
    chg = np.flatnonzero(np.diff(traj.in_air[snap].astype(int)) != 0) + 1
    rows = np.unique(np.concatenate([snap[::100], snap[chg]]))
    ia = traj.in_air[rows]
    d = {"timestamp": pub_us[rows], "timestamp_sample": t_us[rows],
         "control_status_changes": np.cumsum(np.r_[0, np.diff(ia.astype(int)) != 0]) + 1}
    for k in ("cs_tilt_align", "cs_yaw_align", "cs_gps", "cs_mag_hdg", "cs_baro_hgt"):
        d[k] = np.ones(len(rows))
    d["cs_in_air"] = ia
    log.add_topic("estimator_status_flags", d)

    # --- vehicle topics (output predictor at current time) --------------------------------------
    p_now, v_now = run.output_predictor()
    vlp_step = 10 if not full else 2                 # 10 Hz hardware default, 50 Hz SITL
    rows = np.arange(0, n, vlp_step)
    now_us = t_us[rows]
    yaw_now = _unwrap_predict(run, traj)

    def vlp_common():
        return {"ref_timestamp": BOOT_US, "ref_lat": REF_LAT, "ref_lon": REF_LON, "ref_alt": sens.model.baro_amsl,
                "xy_valid": 1, "z_valid": 1, "v_xy_valid": 1, "v_z_valid": 1, "xy_global": 1, "z_global": 1,
                "heading_good_for_control": 1, "vxy_max": np.inf, "vz_max": np.inf, "hagl_min": np.inf,
                "hagl_max": np.inf}

    def bc(d):
        k = len(d["timestamp"])
        return {key: np.broadcast_to(v, (k,)) for key, v in d.items()}

    a_now = run.a_nav[rows]
    d = vlp_common()
    d.update({"timestamp": now_us, "timestamp_sample": now_us,
              "x": p_now[rows, 0], "y": p_now[rows, 1], "z": p_now[rows, 2], "vx": v_now[rows, 0],
              "vy": v_now[rows, 1], "vz": v_now[rows, 2], "z_deriv": v_now[rows, 2],
              "ax": a_now[:, 0], "ay": a_now[:, 1], "az": a_now[:, 2], "heading": yaw_now[rows],
              "heading_var": run.p_diag[rows, IYAW],
              "eph": np.sqrt(run.p_diag[rows, 0] + run.p_diag[rows, 1]), "epv": np.sqrt(run.p_diag[rows, 2]),
              "evh": np.sqrt(run.p_diag[rows, 3] + run.p_diag[rows, 4]), "evv": np.sqrt(run.p_diag[rows, 5]),
              "dist_bottom": -p_now[rows, 2]})
    log.add_topic("vehicle_local_position", bc(d))

    rows = np.arange(0, n, 2 if full else 10)       # SITL groundtruth 50 Hz; 10 Hz in the 2 Hz profile
    d = vlp_common()
    d.update({"timestamp": t_us[rows], "timestamp_sample": t_us[rows],
              "x": traj.pos[rows, 0], "y": traj.pos[rows, 1], "z": traj.pos[rows, 2],
              "vx": traj.vel[rows, 0], "vy": traj.vel[rows, 1], "vz": traj.vel[rows, 2],
              "z_deriv": traj.vel[rows, 2], "ax": traj.acc[rows, 0], "ay": traj.acc[rows, 1],
              "az": traj.acc[rows, 2], "heading": traj.euler[rows, 2]})
    log.add_topic("vehicle_local_position_groundtruth", bc(d))

    att_step = 2 if full else 5
    rows = np.arange(0, n, att_step)
    q = _quat(traj.euler[rows, 0], traj.euler[rows, 1], yaw_now[rows])
    log.add_topic("vehicle_attitude", {"timestamp": t_us[rows], "timestamp_sample": t_us[rows],
                                       **{f"q[{i}]": q[:, i] for i in range(4)}})
    qt = _quat(*traj.euler[rows].T)
    log.add_topic("vehicle_attitude_groundtruth", {"timestamp": t_us[rows], "timestamp_sample": t_us[rows],
                                                   **{f"q[{i}]": qt[:, i] for i in range(4)}})
    rows = np.arange(0, n, 1 if full else 2)
    w = sens.imu_gyro[rows].copy()
    w[:, 2] -= run.x[rows, IBG]                     # bias-corrected, as vehicle_angular_velocity is
    log.add_topic("vehicle_angular_velocity", {"timestamp": t_us[rows], "timestamp_sample": t_us[rows],
                                               **{f"xyz[{i}]": w[:, i] for i in range(3)}})

    # land detector: on change and at 1 Hz
    ia = traj.in_air
    chg = np.flatnonzero(np.diff(ia.astype(int)) != 0) + 1
    rows = np.unique(np.concatenate([np.arange(0, n, 100), chg]))
    landed = ~ia[rows]
    log.add_topic("vehicle_land_detected", {"timestamp": t_us[rows], "landed": landed, "maybe_landed": landed,
                                            "ground_contact": landed, "at_rest": landed,
                                            "has_low_throttle": landed})

    # GNSS receiver output (what the driver published, arrival time)
    g_us = BOOT_US + np.round(sens.gnss_t * 1e6).astype(np.int64)
    ok = g_us <= end_us
    lat, lon = ne_to_latlon(sens.gnss_pos[ok, 0], sens.gnss_pos[ok, 1])
    gv = sens.gnss_vel[ok]
    log.add_topic("vehicle_gps_position", {
        "timestamp": g_us[ok], "timestamp_sample": g_us[ok], "latitude_deg": lat, "longitude_deg": lon,
        "altitude_msl_m": sens.model.baro_amsl - sens.gnss_pos[ok, 2],
        "altitude_ellipsoid_m": sens.model.baro_amsl + 47.0 - sens.gnss_pos[ok, 2],
        "device_id": np.full(ok.sum(), 11010053), "s_variance_m_s": sens.gnss_sacc[ok],
        "eph": sens.gnss_hacc[ok], "epv": sens.gnss_vacc[ok], "hdop": np.full(ok.sum(), 0.8),
        "vdop": np.full(ok.sum(), 1.1), "vel_m_s": np.hypot(gv[:, 0], gv[:, 1]), "vel_n_m_s": gv[:, 0],
        "vel_e_m_s": gv[:, 1], "vel_d_m_s": gv[:, 2], "cog_rad": np.arctan2(gv[:, 1], gv[:, 0]),
        "heading": np.full(ok.sum(), np.nan), "heading_offset": np.zeros(ok.sum()),
        "fix_type": np.full(ok.sum(), 3), "vel_ned_valid": np.ones(ok.sum()),
        "satellites_used": np.full(ok.sum(), 14)})

    # barometer (vehicle_air_data; 200 ms in the default profile) and the GSF yaw (1 s there)
    b_us = BOOT_US + np.round(sens.baro_t * 1e6).astype(np.int64)
    b_rows = np.flatnonzero(b_us <= end_us)
    b_rows = b_rows if full else b_rows[logger_select(b_us[b_rows], 200_000)]
    press = 101325.0 * (1 - 2.25577e-5 * sens.baro_hgt[b_rows]) ** 5.25588
    log.add_topic("vehicle_air_data", {
        "timestamp": b_us[b_rows], "timestamp_sample": b_us[b_rows], "baro_device_id": np.full(len(b_rows), 6620172),
        "baro_alt_meter": sens.baro_hgt[b_rows], "baro_temp_celcius": np.full(len(b_rows), 35.0),
        "baro_pressure_pa": press, "rho": np.full(len(b_rows), 1.17), "eas2tas": np.ones(len(b_rows)),
        "calibration_count": np.zeros(len(b_rows))})
    y_us = BOOT_US + np.round(sens.gsf_t * 1e6).astype(np.int64)
    y_rows = np.flatnonzero(y_us <= end_us)
    y_rows = y_rows if full else y_rows[logger_select(y_us[y_rows], 1_000_000)]
    gy = sens.gsf_yaw[y_rows]
    valid = np.isfinite(gy)
    d = {"timestamp": y_us[y_rows], "timestamp_sample": y_us[y_rows], "yaw_composite": np.nan_to_num(gy),
         "yaw_variance": np.where(valid, sens.model.gsf_sigma ** 2, 1.0), "yaw_composite_valid": valid}
    for i in range(5):
        d[f"yaw[{i}]"] = np.nan_to_num(gy)
        d[f"weight[{i}]"] = np.full(len(y_rows), 0.2)
    log.add_topic("yaw_estimator_status", d)

    # console messages like a real flight, plus one naming the generator
    t_take = BOOT_US + int(traj.takeoff_s * 1e6)
    t_land = BOOT_US + int(traj.land_s * 1e6)
    msgs = [(BOOT_US + 1000, "[logger] Start file log (type: full)"),
            (BOOT_US + 2000, f"[ekf-auditor] simulated flight: scenario={label['scenario']} seed={label['seed']} "
                             f"rate={rate} (not a real vehicle)"),
            (max(BOOT_US + 3000, t_take - 2_000_000), "[commander] Armed by external command"),
            (t_take + 500_000, "[commander] Takeoff detected"),
            (t_land + 1_000_000, "[commander] Landing detected"),
            (min(end_us, t_land + 3_000_000), "[commander] Disarmed by landing")]
    log._logged_messages = [SimpleNamespace(log_level=ord("6"), timestamp=int(t), message=m) for t, m in msgs]
    log.write_ulog(path)


def _unwrap_predict(run, traj) -> np.ndarray:
    """Current-time yaw: delayed yaw plus the gyro-integrated change over the fusion horizon."""
    h = max(1, int(round(run.config.horizon_s / DT)))
    yaw = np.unwrap(run.x[:, IYAW])
    d = np.maximum(np.arange(len(yaw)) - h, 0)
    true_u = np.unwrap(traj.euler[:, 2])
    now = yaw[d] + (true_u - true_u[d])           # rate integration over the horizon (gyro ~ truth here)
    return (now + np.pi) % (2 * np.pi) - np.pi
