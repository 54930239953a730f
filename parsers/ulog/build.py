"""PX4 ULog → :class:`FlightLog`, for every EKF2 logging generation.

Source ladder per sensor and EKF instance (the first that has data wins, see px4-ulog.md §6):

1. ``estimator_aid_src_<src>`` (v1.14+): per-axis innovation, variance, test ratio, ``fused``
   and ``innovation_rejected``; published only for new samples, de-duplicated on
   ``timestamp_sample``.
2. ``estimator_innovations`` + ``estimator_innovation_variances`` (+ ``_test_ratios``)
   (v1.11–v1.13, and v1.14+ for sources without an aid-source topic such as ``heading``):
   snapshots that repeat the last innovation of every source, de-duplicated on value.
3. ``ekf2_innovations`` (≤ v1.10) with the square-root, max-over-axes ratios of
   ``estimator_status`` joined on the exact publication timestamp.

Version detection is by field presence, never by version string.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct

import numpy as np

from ..intervals import time_intervals
from ..model import (
    Event, FlightLog, InnovationStream, LogError, Motion, Provenance, ReceiverAccuracy, SensorHeight, StateHistory,
    Truth, hold_onto, printable, utc_iso,
)

# --------------------------------------------------------------------------------------------
# Field maps (data, not code paths)

AID_SRC_SENSOR = {  # topic suffix -> our sensor name
    "baro_hgt": "baro_hgt", "ev_hgt": "ev_hgt", "gnss_hgt": "gnss_hgt", "rng_hgt": "rng_hgt",
    "airspeed": "airspeed", "sideslip": "sideslip", "fake_hgt": "fake_hgt",
    "mag_heading": "heading", "gnss_yaw": "gnss_yaw", "ev_yaw": "ev_yaw",
    "terrain_range_finder": "hagl", "ranging_beacon": "ranging_beacon",
    "ev_pos": "ev_pos", "fake_pos": "fake_pos", "gnss_pos": "gnss_pos", "aux_vel": "aux_vel",
    "optical_flow": "optical_flow", "terrain_optical_flow": "terrain_optical_flow",
    "aux_global_position": "aux_global_position", "drag": "drag",
    "ev_vel": "ev_vel", "gnss_vel": "gnss_vel", "gravity": "gravity", "mag": "mag",
}

# Snapshot topic fields: sensor -> list of field names (in axis order).
SNAPSHOT_FIELDS = {
    "gnss_vel": ["gps_hvel[0]", "gps_hvel[1]", "gps_vvel"],
    "gnss_pos": ["gps_hpos[0]", "gps_hpos[1]"],
    "gnss_hgt": ["gps_vpos"],
    "ev_vel": ["ev_hvel[0]", "ev_hvel[1]", "ev_vvel"],
    "ev_pos": ["ev_hpos[0]", "ev_hpos[1]"],
    "ev_hgt": ["ev_vpos"],
    "rng_hgt": ["rng_vpos"],
    "baro_hgt": ["baro_vpos"],
    "aux_vel": ["aux_hvel[0]", "aux_hvel[1]"],
    "optical_flow": ["flow[0]", "flow[1]"],
    "heading": ["heading"],
    "mag": ["mag_field[0]", "mag_field[1]", "mag_field[2]"],
    "gravity": ["gravity[0]", "gravity[1]", "gravity[2]"],
    "drag": ["drag[0]", "drag[1]"],
    "airspeed": ["airspeed"],
    "sideslip": ["beta"],
    "hagl": ["hagl"],
    "fake_pos": ["fake_hpos[0]", "fake_hpos[1]"],
    "fake_hgt": ["fake_vpos"],
}

# ekf2_innovations (<= v1.10): sensor -> (innovation fields, variance fields)
LEGACY_FIELDS = {
    "gnss_vel": (["vel_pos_innov[0]", "vel_pos_innov[1]", "vel_pos_innov[2]"],
                 ["vel_pos_innov_var[0]", "vel_pos_innov_var[1]", "vel_pos_innov_var[2]"]),
    "gnss_pos": (["vel_pos_innov[3]", "vel_pos_innov[4]"],
                 ["vel_pos_innov_var[3]", "vel_pos_innov_var[4]"]),
    "_height": (["vel_pos_innov[5]"], ["vel_pos_innov_var[5]"]),
    "mag": (["mag_innov[0]", "mag_innov[1]", "mag_innov[2]"],
            ["mag_innov_var[0]", "mag_innov_var[1]", "mag_innov_var[2]"]),
    "heading": (["heading_innov"], ["heading_innov_var"]),
    "airspeed": (["airspeed_innov"], ["airspeed_innov_var"]),
    "sideslip": (["beta_innov"], ["beta_innov_var"]),
    "optical_flow": (["flow_innov[0]", "flow_innov[1]"], ["flow_innov_var[0]", "flow_innov_var[1]"]),
    "hagl": (["hagl_innov"], ["hagl_innov_var"]),
    "drag": (["drag_innov[0]", "drag_innov[1]"], ["drag_innov_var[0]", "drag_innov_var[1]"]),
}
# Which sqrt ratio of the old estimator_status applies to which sensor (max over axes/sources).
LEGACY_STATUS_RATIO = {
    "gnss_vel": "vel_test_ratio", "gnss_pos": "pos_test_ratio", "baro_hgt": "hgt_test_ratio",
    "gnss_hgt": "hgt_test_ratio", "rng_hgt": "hgt_test_ratio", "ev_hgt": "hgt_test_ratio",
    "mag": "mag_test_ratio", "heading": "mag_test_ratio", "airspeed": "tas_test_ratio",
    "sideslip": "beta_test_ratio", "hagl": "hagl_test_ratio",
}
# EKF2_HGT_MODE (<= v1.13): 0 baro, 1 GNSS, 2 range, 3 vision
LEGACY_HEIGHT_SENSOR = {0: "baro_hgt", 1: "gnss_hgt", 2: "rng_hgt", 3: "ev_hgt"}

# sensor -> (axes, units, gate params (first present wins), hard-coded gate, noise param, delay param).
# Only parameters PX4 defines: the GNSS-yaw noise is the receiver's yaw accuracy floored by a constant
# (common.h gps_heading_noise), and the auxiliary-velocity gate and noise floor are constants (common.h
# auxvel_gate 5, auxvel_noise 0.5): no parameter sets them. EKF2_EV_GATE is the vision gate before
# EKF2_EVP_GATE / EKF2_EVV_GATE (v1.13 has those; v1.7 logs carry EKF2_EV_GATE).
SENSOR_INFO = {
    "gnss_pos": (("N", "E"), "m", ["EKF2_GPS_P_GATE"], None, "EKF2_GPS_P_NOISE", "EKF2_GPS_DELAY"),
    "gnss_vel": (("N", "E", "D"), "m/s", ["EKF2_GPS_V_GATE"], None, "EKF2_GPS_V_NOISE", "EKF2_GPS_DELAY"),
    "gnss_hgt": (("D",), "m", ["EKF2_GPS_P_GATE"], None, "EKF2_GPS_P_NOISE", "EKF2_GPS_DELAY"),
    "gnss_yaw": (("yaw",), "rad", ["EKF2_HDG_GATE"], None, None, "EKF2_GPS_DELAY"),
    "baro_hgt": (("D",), "m", ["EKF2_BARO_GATE"], None, "EKF2_BARO_NOISE", "EKF2_BARO_DELAY"),
    "rng_hgt": (("D",), "m", ["EKF2_RNG_GATE"], None, "EKF2_RNG_NOISE", "EKF2_RNG_DELAY"),
    "mag": (("X", "Y", "Z"), "gauss", ["EKF2_MAG_GATE"], None, "EKF2_MAG_NOISE", "EKF2_MAG_DELAY"),
    "heading": (("yaw",), "rad", ["EKF2_HDG_GATE"], None, "EKF2_HEAD_NOISE", "EKF2_MAG_DELAY"),
    "airspeed": (("tas",), "m/s", ["EKF2_TAS_GATE"], None, "EKF2_EAS_NOISE", "EKF2_ASP_DELAY"),
    "sideslip": (("beta",), "rad", ["EKF2_BETA_GATE"], None, "EKF2_BETA_NOISE", None),
    "optical_flow": (("X", "Y"), "rad/s", ["EKF2_OF_GATE"], None, "EKF2_OF_N_MIN",
                     "EKF2_OF_DELAY"),
    "terrain_optical_flow": (("X", "Y"), "rad/s", ["EKF2_OF_GATE"], None,
                             "EKF2_OF_N_MIN", "EKF2_OF_DELAY"),
    "ev_pos": (("N", "E"), "m", ["EKF2_EVP_GATE", "EKF2_EV_GATE"], None, "EKF2_EVP_NOISE", "EKF2_EV_DELAY"),
    "ev_vel": (("N", "E", "D"), "m/s", ["EKF2_EVV_GATE", "EKF2_EV_GATE"], None, "EKF2_EVV_NOISE",
               "EKF2_EV_DELAY"),
    "ev_hgt": (("D",), "m", ["EKF2_EVP_GATE", "EKF2_EV_GATE"], None, "EKF2_EVP_NOISE", "EKF2_EV_DELAY"),
    "ev_yaw": (("yaw",), "rad", ["EKF2_HDG_GATE"], None, "EKF2_EVA_NOISE", "EKF2_EV_DELAY"),
    "gravity": (("X", "Y", "Z"), "g", [], 0.25, "EKF2_GRAV_NOISE", None),
    "drag": (("X", "Y"), "m/s^2", [], 5.0, "EKF2_DRAG_NOISE", None),
    "aux_vel": (("N", "E"), "m/s", [], 5.0, None, "EKF2_AVEL_DELAY"),
    "aux_global_position": (("N", "E"), "m", ["EKF2_AGP_GATE", "EKF2_AGP0_GATE"], None,
                            "EKF2_AGP_NOISE", "EKF2_AGP_DELAY"),
    "fake_pos": (("N", "E"), "m", [], None, None, None),
    "fake_hgt": (("D",), "m", [], None, None, None),
    "hagl": (("D",), "m", ["EKF2_RNG_GATE"], None, "EKF2_RNG_NOISE", "EKF2_RNG_DELAY"),
    "ranging_beacon": (("r",), "m", [], None, None, None),
}

# Control-status flags saying a source is being fused (estimator_status_flags, v1.12+; any listed
# flag true = active), and the matching control_mode_flags bits of older estimator_status.
ACTIVE_FLAGS = {
    "gnss_pos": (["cs_gps", "cs_gnss_pos"], [2]), "gnss_vel": (["cs_gps", "cs_gnss_vel", "cs_gnss_pos"], [2]),
    "gnss_hgt": (["cs_gps_hgt"], [11]), "baro_hgt": (["cs_baro_hgt"], [9]), "rng_hgt": (["cs_rng_hgt"], [10]),
    "mag": (["cs_mag_3d"], [5]), "heading": (["cs_mag_hdg", "cs_ev_yaw", "cs_gps_yaw", "cs_gnss_yaw"], [4, 13, 22]),
    "ev_pos": (["cs_ev_pos"], [12]), "ev_vel": (["cs_ev_vel"], [24]), "ev_hgt": (["cs_ev_hgt"], [14]),
    "ev_yaw": (["cs_ev_yaw"], [13]), "gnss_yaw": (["cs_gps_yaw", "cs_gnss_yaw"], [22]),
    "optical_flow": (["cs_opt_flow"], [3]), "airspeed": (["cs_fuse_aspd"], [19]),
    "sideslip": (["cs_fuse_beta"], [15]),
}

CONTEXT_TOPICS = [
    "estimator_status", "estimator_status_flags", "estimator_selector_status", "estimator_states",
    "estimator_event_flags", "vehicle_land_detected", "vehicle_local_position",
    "vehicle_angular_velocity", "vehicle_local_position_groundtruth", "vehicle_status",
    "yaw_estimator_status", "vehicle_gps_position", "vehicle_air_data", "distance_sensor",
    "sensor_gps",
]
INNOVATION_TOPICS = (["estimator_aid_src_" + s for s in AID_SRC_SENSOR]
                     + ["estimator_innovations", "estimator_innovation_variances",
                        "estimator_innovation_test_ratios", "ekf2_innovations"])
TOPICS = INNOVATION_TOPICS + CONTEXT_TOPICS

MAV_TYPES = {1: "fixed wing", 2: "quadrotor", 3: "coaxial", 4: "helicopter", 10: "ground rover",
             11: "surface boat", 12: "submarine", 13: "hexarotor", 14: "octorotor",
             15: "tricopter", 19: "VTOL tailsitter", 20: "VTOL tiltrotor", 21: "VTOL tiltrotor",
             22: "VTOL standard"}


# --------------------------------------------------------------------------------------------
# Reading


def _load(path: str):
    """Read only the needed topics: the lean numpy reader, or pyulog where the reader declines.

    The lean reader (parsers/ulog/reader.py) gives pyulog's exact fields and rows several times
    faster.  pyulog is used only where the reader declares a layout unsupported
    (:class:`ULogReaderUnsupported`: appended data), and a note says
    so.  Any other exception from the reader is a reader bug: it is reported as one, not hidden
    behind a silent (and slow) fallback.  pyulog prints its warnings to stdout, so they are
    captured (``--json -`` must stay clean).
    """
    from .reader import ULogReaderError, ULogReaderUnsupported, read_ulog_topics

    try:
        ulog = read_ulog_topics(path, TOPICS)
        missing = sorted(getattr(ulog, "missing_message_ids", []) or [])
        notes = [f"data messages with unsubscribed message id(s) {', '.join(map(str, missing[:5]))} were skipped"] \
            if missing else []
        return ulog, notes
    except ULogReaderUnsupported as exc:
        unsupported = str(exc)
    except ULogReaderError as exc:
        raise LogError(path, f"corrupt ULog ({exc})") from exc
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - a reader bug: say so, in one line
        raise LogError(path, f"internal error in the ULog reader ({type(exc).__name__}: {exc}); "
                             "please report it with this log") from exc
    return _load_pyulog(path, unsupported)


def _load_pyulog(path: str, why: str):
    """pyulog's filtered parse, for the layouts the lean reader declines (``why``)."""
    from pyulog import ULog

    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        try:
            ulog = ULog(path, message_name_filter_list=TOPICS, disable_str_exceptions=True)
        except (IndexError, ValueError, KeyError, TypeError, AssertionError, EOFError, struct.error) as exc:
            raise LogError(path, f"corrupt ULog header or definitions ({type(exc).__name__}: {exc})") from exc
    notes = [f"read with pyulog: the fast reader does not reproduce this layout ({why})"]
    notes += [line.strip() for line in captured.getvalue().splitlines() if line.strip()]
    return ulog, notes


def read_ulog(path: str) -> FlightLog:
    """Read a PX4 ULog into the normalised model (see module docstring for the source ladder)."""
    from concurrent.futures import ThreadPoolExecutor

    from .. import file_sha256

    # hashlib releases the GIL: hash the file on the second core while the reader parses it
    with ThreadPoolExecutor(max_workers=1) as pool:
        sha = pool.submit(file_sha256, path)
        ulog, parser_notes = _load(path)
        sha256 = sha.result()
    topics: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    untimed: list[str] = []
    for d in ulog.data_list:
        if "timestamp" not in d.data:     # every ULog topic starts with it: a damaged definition
            untimed.append(printable(d.name))
            continue
        topics[(d.name, d.multi_id)] = d.data
    params, bad_params = _parameters(ulog.initial_parameters)
    warnings: list[str] = []
    if untimed:
        warnings.append(f"{len(untimed)} topic(s) without a timestamp field (a damaged format definition) "
                        f"ignored: {', '.join(sorted(set(untimed))[:5])}")
    if ulog.file_corruption:
        warnings.append("the ULog is corrupt (bad message sizes or ids); data in corrupted sections is missing")
    damaged = getattr(ulog, "damaged_records", [])
    damage = ""
    if damaged:
        at, typ, problem = damaged[0]
        damage = printable(f"{ulog.n_damaged} damaged record(s) skipped, the first at byte {at} "
                           f"(message type {typ!r}: {problem})")
        warnings.append(damage)
    if bad_params:
        warnings.append(printable(f"{len(bad_params)} parameter(s) with a value that is not a number skipped "
                                  f"({', '.join(bad_params[:3])})"))
    for n in parser_notes[:3]:
        warnings.append(f"ULog reader: {n}")
    changed = [(t, n, v) for t, n, v in ulog.changed_parameters if n.startswith("EKF2_")]
    if changed:
        names = sorted({n for _, n, _ in changed})
        warnings.append(f"EKF2 parameters changed in flight ({', '.join(names[:6])}); gates and noise "
                        "are taken from the values at start")

    start_us = int(ulog.start_timestamp)
    end_us = int(ulog.last_timestamp)
    if end_us <= start_us and not any(len(t) for d in topics.values() for t in d.values()):
        raise LogError(path, "no data records: the ULog ends in its header or definitions (cut before the "
                             "flight)" + (f"; {damage}" if damage else ""))

    streams, stream_warnings = _streams(topics, params)
    warnings += stream_warnings
    if not streams:
        present = sorted({name for name, _ in topics if name in INNOVATION_TOPICS})
        if not present:
            warnings.append("no estimator innovation topic in this log (estimator_aid_src_*, "
                            "estimator_innovations or ekf2_innovations)")
        else:
            warnings.append("estimator innovation topics are present but hold no active source")

    in_air, in_air_source = _in_air(topics, start_us, end_us)
    info = ulog.msg_info_dict
    firmware = _firmware(info)
    mav_type = int(params.get("MAV_TYPE", -1))
    vehicle = " ".join(x for x in [MAV_TYPES.get(mav_type, f"MAV_TYPE {mav_type}" if mav_type >= 0 else ""),
                                   info.get("ver_hw", "")] if x).strip()
    return FlightLog(
        path=os.path.abspath(path), format="ulog", autopilot="PX4", firmware=firmware,
        vehicle=vehicle or "unknown", start_us=start_us, end_us=end_us, sha256=sha256,
        streams=streams, in_air=in_air, in_air_source=in_air_source, parameters=params,
        primary=_primary(topics, start_us), motion=_motion(topics), states=_states(topics),
        truth=_truth(topics), receiver=_receiver(topics), events=_events(topics, ulog), warnings=warnings, estimator="EKF2",
        selection=_selection(topics, start_us),
        metadata=_metadata(info, topics, start_us),
        heights=_heights(topics),
    )


def _metadata(info: dict, topics, start_us: int) -> dict[str, str]:
    """The info fields that say what and whose the log is, plus ``utc_start`` from the GPS clock."""
    md = {k: str(v) for k, v in info.items() if k.startswith(("ver_", "sys_", "time_ref"))}
    for name in ("vehicle_gps_position", "sensor_gps"):
        gps = topics.get((name, 0))
        if gps is not None and "time_utc_usec" in gps:
            ok = np.flatnonzero(np.asarray(gps["time_utc_usec"]) > 0)
            if len(ok):
                i = ok[0]
                utc = utc_iso(float(gps["time_utc_usec"][i]) * 1e-6 - (int(gps["timestamp"][i]) - start_us) * 1e-6)
                if utc:
                    md["utc_start"] = utc
                    break
    return md


def _heights(topics) -> list[SensorHeight]:
    """Raw height sensors: GNSS ``vehicle_gps_position.altitude_msl_m`` (3-D fixes, ``epv``),
    baro ``vehicle_air_data.baro_alt_meter``, downward range finders ``distance_sensor``
    (orientation 25, valid readings: inside [min, max] distance and signal quality not 0)."""
    out = []
    g = topics.get(("vehicle_gps_position", 0))
    alt = None if g is None else g.get("altitude_msl_m", g.get("alt"))
    if alt is not None and len(alt):
        alt = np.asarray(alt, dtype=float) * (1e-3 if "altitude_msl_m" not in g else 1.0)   # <= v1.13: mm
        ok = np.isfinite(alt) & (np.asarray(g["fix_type"]) >= 3 if "fix_type" in g else np.isfinite(alt))
        epv = np.asarray(g["epv"], dtype=float) if "epv" in g else np.full(len(alt), np.nan)
        out.append(SensorHeight("gnss_hgt", np.asarray(g["timestamp"], dtype=np.int64)[ok], alt[ok], epv[ok] ** 2,
                                "vehicle_gps_position.altitude_msl_m"))
    a = topics.get(("vehicle_air_data", 0))
    if a is not None and "baro_alt_meter" in a and len(a["baro_alt_meter"]):
        h = np.asarray(a["baro_alt_meter"], dtype=float)
        ok = np.isfinite(h)
        out.append(SensorHeight("baro_hgt", np.asarray(a.get("timestamp_sample", a["timestamp"]), dtype=np.int64)[ok],
                                h[ok], np.full(int(ok.sum()), np.nan), "vehicle_air_data.baro_alt_meter"))
    d = topics.get(("distance_sensor", 0))
    if d is not None and "current_distance" in d and len(d["current_distance"]):
        h = np.asarray(d["current_distance"], dtype=float)
        ok = np.isfinite(h)
        if "orientation" in d:
            ok &= np.asarray(d["orientation"]) == 25
        if "min_distance" in d and "max_distance" in d:
            ok &= (h >= np.asarray(d["min_distance"], float)) & (h <= np.asarray(d["max_distance"], float))
        if "signal_quality" in d:
            ok &= np.asarray(d["signal_quality"]) != 0
        if ok.sum():
            out.append(SensorHeight("rng_hgt", np.asarray(d["timestamp"], dtype=np.int64)[ok], h[ok],
                                    np.full(int(ok.sum()), np.nan), "distance_sensor.current_distance"))
    return out


def _parameters(raw: dict) -> tuple[dict[str, float], list[str]]:
    """Numeric parameters, and the names of those whose (damaged) value is no number."""
    params, bad = {}, []
    for k, v in raw.items():
        try:
            params[k] = float(v)
        except (TypeError, ValueError):
            bad.append(str(k))
    return params, bad


def _firmware(info: dict) -> str:
    release = info.get("ver_sw_release")
    if isinstance(release, (int, np.integer)) and release:
        r = int(release)
        major, minor, patch, kind = (r >> 24) & 0xFF, (r >> 16) & 0xFF, (r >> 8) & 0xFF, r & 0xFF
        suffix = {255: "", 192: "-rc", 128: "-beta", 64: "-alpha", 0: "-dev"}.get(kind, f"-{kind}")
        text = f"PX4 v{major}.{minor}.{patch}{suffix}"
    else:
        text = "PX4 (version unknown)"
    if info.get("ver_sw"):
        text += f" ({printable(str(info['ver_sw'])[:8])})"
    return text


def _gate(sensor: str, params: dict[str, float]) -> tuple[float | None, str | None]:
    _, _, names, fixed, _, _ = SENSOR_INFO[sensor]
    for name in names:
        if name in params:
            return max(params[name], 1.0), name  # firmware uses max(gate, 1)
    if fixed is not None:
        return fixed, None      # a constant in EKF2: no parameter to name
    return None, None


def _stack(data: dict[str, np.ndarray], fields: list[str]) -> np.ndarray:
    return np.column_stack([np.asarray(data[f], dtype=float) for f in fields])


def _make_stream(sensor, instance, params, t, innov, var, ratio, fused, rejected, prov, *,
                 obs=None, obs_var=None, ratio_kind="per_axis") -> InnovationStream:
    axes, units, _, _, noise, delay = SENSOR_INFO[sensor]
    k = innov.shape[1]
    if len(axes) != k:
        axes = tuple(f"{i}" for i in range(k))
    gate, gate_param = _gate(sensor, params)
    return InnovationStream(
        sensor=sensor, instance=instance, time_us=t.astype(np.int64), innovation=innov,
        innovation_variance=var, test_ratio=ratio, gate=gate, fused=fused, rejected=rejected,
        axes=axes, units=units, provenance=prov, nis_kind="per_axis", test_ratio_kind=ratio_kind,
        gate_param=gate_param, noise_param=noise, delay_param=delay, observation=obs,
        observation_variance=obs_var,
    )


def _dedup_aid_src(t_sample: np.ndarray) -> np.ndarray:
    """Keep the first row of each new ``timestamp_sample`` (the logger may repeat a sample)."""
    keep = np.ones(len(t_sample), dtype=bool)
    keep[1:] = t_sample[1:] != t_sample[:-1]
    return keep


def _aid_src_stream(sensor, instance, data, params, topic) -> InnovationStream | None:
    fields = [f for f in data if f == "innovation" or f.startswith("innovation[")]
    k = len(fields)
    if k == 0:
        return None
    names = lambda base: [base] if k == 1 and base in data else [f"{base}[{i}]" for i in range(k)]  # noqa: E731
    t = np.asarray(data.get("timestamp_sample", data["timestamp"]), dtype=np.int64)
    innov = _stack(data, names("innovation"))
    var = _stack(data, names("innovation_variance"))
    ratio = _stack(data, names("test_ratio"))
    obs_var = _stack(data, names("observation_variance"))
    obs = _stack(data, names("observation")) if all(f in data for f in names("observation")) else None
    fused = np.asarray(data.get("fused", np.ones(len(t))), dtype=bool)
    rejected = np.asarray(data.get("innovation_rejected", np.zeros(len(t))), dtype=bool)
    prov = Provenance(topic=topic, fields=names("innovation") + names("innovation_variance")
                      + names("test_ratio") + ["fused", "innovation_rejected", "timestamp_sample"])
    keep = _dedup_aid_src(t)
    prov.dropped_duplicates = int((~keep).sum())
    # Resets write innovation = 0 with variance = observation variance (resetAidSourceStatusZeroInnovation).
    reset = np.all(innov == 0, axis=1) & np.all(np.isclose(var, obs_var), axis=1)
    # A sample that was neither fused nor rejected was not in use (source inactive): not an innovation
    # the filter acted on.
    inactive = ~fused & ~rejected
    invalid = ~np.all(np.isfinite(innov), axis=1) | ~np.all(var > 0, axis=1)
    prov.dropped_resets = int((reset & keep).sum())
    prov.dropped_invalid = int(((inactive | invalid) & keep & ~reset).sum())
    if prov.dropped_invalid:
        prov.notes.append(f"{prov.dropped_invalid} samples neither fused nor rejected (source not in use) "
                          "or with invalid variance were dropped")
    m = keep & ~reset & ~inactive & ~invalid
    if not m.any():
        return None
    return _make_stream(sensor, instance, params, t[m], innov[m], var[m], ratio[m], fused[m], rejected[m],
                        prov, obs=None if obs is None else obs[m], obs_var=obs_var[m])


JOIN_TOLERANCE_US = 50_000  # the three snapshot topics are logged separately, a few ms apart


def _snapshot_stream(sensor, instance, innovs, variances, ratios, params, ecl_era) -> InnovationStream | None:
    fields = SNAPSHOT_FIELDS[sensor]
    if not all(f in innovs for f in fields) or not all(f in variances for f in fields):
        return None
    t_pub = np.asarray(innovs["timestamp"], dtype=np.int64)
    t = np.asarray(innovs.get("timestamp_sample", innovs["timestamp"]), dtype=np.int64)
    innov = _stack(innovs, fields)
    # Variances and test ratios are separate topics, logged independently (at 2 Hz on hardware the
    # logger may pick a different EKF update for each): join on the nearest publication time.
    var, var_same = _join(t_pub, t, variances, fields)
    if ratios is not None and all(f in ratios for f in fields):
        ratio, ratio_same = _join(t_pub, t, ratios, fields)
        # a ratio from another EKF update says nothing about this innovation
        ratio[~ratio_same] = np.nan
    else:
        ratio = np.full_like(innov, np.nan)
    ratio_kind = "per_axis"
    if ecl_era and innov.shape[1] > 1:
        # ECL era (v1.11-v1.13): the ratio of a vector field is the max over its axes, in element 0;
        # gps_vvel has its own ratio, so velocity is [max(N,E), NaN, D].
        ratio[:, 1] = np.nan
        if sensor not in ("gnss_vel", "ev_vel"):
            ratio[:, 2:] = np.nan
        ratio_kind = "max_over_axes"
    prov = Provenance(topic="estimator_innovations", fields=fields,
                      notes=["variances from estimator_innovation_variances, test ratios from "
                             "estimator_innovation_test_ratios, joined on the nearest publication time"])
    # A source that is not active is logged as zeros; a held snapshot repeats the last fusion.
    inactive = np.all(innov == 0, axis=1)
    invalid = ~np.all(np.isfinite(innov), axis=1) | ~np.all(var > 0, axis=1)
    same = np.zeros(len(t), dtype=bool)
    same[1:] = np.all(innov[1:] == innov[:-1], axis=1)
    m = ~inactive & ~invalid & ~same
    prov.dropped_duplicates = int((same & ~inactive).sum())
    prov.dropped_resets = int(inactive.sum())
    prov.dropped_invalid = int((invalid & ~inactive & ~same).sum())
    prov.notes.append("snapshot topic: repeated innovations dropped as held snapshots; exact zeros dropped "
                      "as inactive source or reset; fused/rejected inferred from the test ratio")
    if m.sum() == 0:
        return None
    other_update = int((~var_same[m]).sum())
    if other_update:
        prov.notes.append(f"{other_update} of {int(m.sum())} innovations were joined to a variance logged from "
                          "a neighbouring EKF update (decimated logging)")
    r, v, i = ratio[m], var[m], innov[m]
    gate, _ = _gate(sensor, params)
    with np.errstate(invalid="ignore", divide="ignore"):
        recomputed = i**2 / v / (gate**2 if gate else np.inf)
    worst = np.nanmax(np.where(np.isfinite(r), r, recomputed), axis=1)
    rej = worst > 1.0
    return _make_stream(sensor, instance, params, t[m], i, v, r, ~rej, rej, prov, ratio_kind=ratio_kind)


def _join(t_pub: np.ndarray, t_sample: np.ndarray, other: dict[str, np.ndarray] | None,
          fields: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``other`` nearest in publication time (within tolerance), and whether they come
    from the same EKF update (equal ``timestamp_sample``)."""
    out = np.full((len(t_pub), len(fields)), np.nan)
    same = np.zeros(len(t_pub), dtype=bool)
    if other is None or not len(other["timestamp"]):
        return out, same
    t_other = np.asarray(other["timestamp"], dtype=np.int64)
    idx = np.clip(np.searchsorted(t_other, t_pub), 0, len(t_other) - 1)
    prev = np.clip(idx - 1, 0, len(t_other) - 1)
    idx = np.where(np.abs(t_other[prev] - t_pub) < np.abs(t_other[idx] - t_pub), prev, idx)
    ok = np.abs(t_other[idx] - t_pub) <= JOIN_TOLERANCE_US
    out[ok] = _stack(other, fields)[idx[ok]]
    if "timestamp_sample" in other:
        same = ok & (np.asarray(other["timestamp_sample"], dtype=np.int64)[idx] == t_sample)
    else:  # pre-v1.12 topics have no timestamp_sample: only an exact publication match is safe
        same = ok & (t_other[idx] == t_pub)
    return out, same


def _legacy_streams(instance, innovs, status, params) -> list[InnovationStream]:
    out = []
    t = np.asarray(innovs["timestamp"], dtype=np.int64)
    height_sensor = LEGACY_HEIGHT_SENSOR.get(int(params.get("EKF2_HGT_MODE", 0)), "baro_hgt")
    for key, (ifields, vfields) in LEGACY_FIELDS.items():
        sensor = height_sensor if key == "_height" else key
        if not all(f in innovs for f in ifields + vfields):
            continue
        innov, var = _stack(innovs, ifields), _stack(innovs, vfields)
        ratio = np.full_like(innov, np.nan)
        ratio_field = LEGACY_STATUS_RATIO.get(sensor)
        kind = "none"
        if status is not None and ratio_field in status:
            # sqrt ratio, max over the axes (and sources) -> square it, store in element 0
            vals, same_update = _join(t, t, status, [ratio_field])
            ratio[:, 0] = np.where(same_update, vals[:, 0], np.nan) ** 2
            kind = "max_over_axes" if innov.shape[1] > 1 else "per_axis"
        inactive = np.all(innov == 0, axis=1)
        invalid = ~np.all(np.isfinite(innov), axis=1) | ~np.all(var > 0, axis=1)
        same = np.zeros(len(t), dtype=bool)
        same[1:] = np.all(innov[1:] == innov[:-1], axis=1) & np.all(var[1:] == var[:-1], axis=1)
        m = ~inactive & ~invalid & ~same
        if m.sum() == 0:
            continue
        prov = Provenance(topic="ekf2_innovations", fields=ifields + vfields,
                          notes=["<= v1.10 topic: held values and zeros dropped; test ratio is the "
                                 f"estimator_status.{ratio_field} (square root, max over axes/sources) "
                                 "squared, joined on the exact timestamp" if kind != "none" else
                                 "<= v1.10 topic: no test ratio for this source"],
                          dropped_duplicates=int((same & ~inactive).sum()), dropped_resets=int(inactive.sum()),
                          dropped_invalid=int((invalid & ~inactive).sum()))
        if key == "_height":
            prov.notes.append(f"vel_pos_innov[5] is the active height source; EKF2_HGT_MODE="
                              f"{int(params.get('EKF2_HGT_MODE', 0))} -> {sensor}")
        r = ratio[m]
        rej = np.where(np.isfinite(r[:, 0]), r[:, 0], 0.0) > 1.0
        out.append(_make_stream(sensor, instance, params, t[m], innov[m], var[m], r, ~rej, rej, prov,
                                ratio_kind=kind))
    return out


def _active(topics, instance: int, sensor: str, t: np.ndarray) -> np.ndarray | None:
    """Whether the EKF was fusing ``sensor`` at each time, from its control-status flags.

    Flags are published at ~1 Hz or on change, so each sample takes the last flag value before it.
    Returns None when the log has no usable flags (nothing is dropped then).
    """
    names, bits = ACTIVE_FLAGS.get(sensor, ([], []))
    flags = topics.get(("estimator_status_flags", instance))
    values = None
    if flags is not None and any(n in flags for n in names):
        tf = np.asarray(flags["timestamp"], dtype=np.int64)
        values = np.zeros(len(tf), dtype=bool)
        for n in names:
            if n in flags:
                values |= np.asarray(flags[n], dtype=bool)
    else:
        status = topics.get(("estimator_status", instance))
        if status is None or "control_mode_flags" not in status or not bits:
            return None
        tf = np.asarray(status["timestamp"], dtype=np.int64)
        cm = np.asarray(status["control_mode_flags"]).astype(np.uint64)
        values = np.zeros(len(tf), dtype=bool)
        for b in bits:
            values |= ((cm >> np.uint64(b)) & np.uint64(1)) == 1
    if not len(tf):
        return None
    idx = np.searchsorted(tf, t, side="right") - 1
    out = values[np.clip(idx, 0, len(tf) - 1)]
    out[idx < 0] = values[0]
    return out


def _drop_inactive(stream: InnovationStream | None, topics, flag_note: str) -> InnovationStream | None:
    """Remove samples logged while the EKF was not fusing the source (flags say so)."""
    if stream is None:
        return None
    active = _active(topics, stream.instance, stream.sensor, stream.time_us)
    if active is None or active.all():
        return stream
    dropped = int((~active).sum())
    if not active.any():
        return None
    out = stream.select(active)
    out.provenance.dropped_invalid += dropped
    out.provenance.notes.append(f"{dropped} samples logged while {flag_note} said the source was not "
                                "fused were dropped")
    return out


def _field_safe(build, what: str, warnings: list[str]):
    """``build()``, or None with a warning when a field it reads is missing: a format definition
    damaged in the file renames fields (found by fuzzing; it was a KeyError, an internal error)."""
    try:
        return build()
    except KeyError as exc:
        warnings.append(printable(f"{what}: field {exc} is missing (a damaged format definition): not read"))
        return None


def _streams(topics, params) -> tuple[list[InnovationStream], list[str]]:
    streams: dict[tuple[int, str], InnovationStream] = {}
    warnings: list[str] = []
    for (name, multi_id), data in sorted(topics.items()):
        if name.startswith("estimator_aid_src_"):
            sensor = AID_SRC_SENSOR.get(name[len("estimator_aid_src_"):])
            if sensor is None:
                continue
            inst = int(data["estimator_instance"][0]) if "estimator_instance" in data and len(
                data["estimator_instance"]) else multi_id
            s = _field_safe(lambda: _drop_inactive(_aid_src_stream(sensor, inst, data, params, name), topics,
                                                   "estimator_status_flags"), name, warnings)
            if s is not None:
                streams[(inst, sensor)] = s
    has_aid_src = any(n.startswith("estimator_aid_src_") for n, _ in topics)
    for (name, multi_id), data in sorted(topics.items()):
        if name == "estimator_innovations":
            variances = topics.get(("estimator_innovation_variances", multi_id))
            ratios = topics.get(("estimator_innovation_test_ratios", multi_id))
            # v1.14+ copies per-axis aid-source ratios into the snapshot; the ECL era (v1.11-1.13,
            # no gravity field, no aid-source topics) stored the max over axes in element 0.
            ecl_era = not has_aid_src and "gravity[0]" not in data
            if variances is None:
                warnings.append(f"estimator_innovations instance {multi_id} has no innovation variances "
                                "logged: NIS cannot be computed from it")
                continue
            for sensor in SNAPSHOT_FIELDS:
                if (multi_id, sensor) in streams:
                    continue  # the aid-source topic is better (real dedup, fused/rejected flags)
                s = _field_safe(lambda: _drop_inactive(_snapshot_stream(sensor, multi_id, data, variances, ratios,
                                                                        params, ecl_era=ecl_era),
                                                       topics, "the control-status flags"),
                                f"estimator_innovations {sensor}", warnings)
                if s is not None:
                    streams[(multi_id, sensor)] = s
        elif name == "ekf2_innovations":
            status = topics.get(("estimator_status", multi_id))
            for s in _field_safe(lambda: list(_legacy_streams(multi_id, data, status, params)),
                                 "ekf2_innovations", warnings) or []:
                s = _drop_inactive(s, topics, "estimator_status.control_mode_flags")
                if s is not None:
                    streams.setdefault((multi_id, s.sensor), s)
    _add_status_streams(topics, params, streams, warnings)
    return [streams[k] for k in sorted(streams)], warnings


def _add_status_streams(topics, params, streams: dict, warnings: list[str]) -> None:
    """Instances with no innovation topic: their estimator_status test ratios (parsers/ulog/status.py)."""
    from .status import status_streams

    covered = {inst for inst, _ in streams}
    for (name, multi_id), data in sorted(topics.items()):
        if name != "estimator_status" or multi_id in covered:
            continue
        found = status_streams(multi_id, data, params, SENSOR_INFO, _gate)
        for s in found:
            streams.setdefault((multi_id, s.sensor), s)
        if found:
            warnings.append(f"EKF instance {multi_id}: no innovation topic logged; its estimator_status test "
                            f"ratios ({', '.join(s.sensor for s in found)}) are audited instead")
        else:
            warnings.append(f"EKF instance {multi_id}: no innovation topic logged and every estimator_status "
                            "test ratio is 0 or NaN (no source in use)")


# --------------------------------------------------------------------------------------------
# Context: in-air, primary, motion, states, truth, events


def _in_air(topics, start_us, end_us) -> tuple[list[tuple[int, int]], str]:
    """In-air intervals from ``vehicle_land_detected.landed``; fallbacks documented in the source."""
    land = topics.get(("vehicle_land_detected", 0))
    if land is not None and "landed" in land and len(land["landed"]):
        t = np.asarray(land["timestamp"], dtype=np.int64)
        flying = ~np.asarray(land["landed"], dtype=bool)
        return time_intervals(t, flying, end=end_us), "vehicle_land_detected.landed"
    # Fallback 1: the estimator's own in-air flag.
    flags = topics.get(("estimator_status_flags", 0))
    if flags is not None and "cs_in_air" in flags:
        t = np.asarray(flags["timestamp"], dtype=np.int64)
        return (time_intervals(t, np.asarray(flags["cs_in_air"], bool), end=end_us),
                "estimator_status_flags.cs_in_air (no vehicle_land_detected)")
    # Fallback 2: control_mode_flags bit 7 (CS_IN_AIR) of estimator_status.
    status = topics.get(("estimator_status", 0))
    if status is not None and "control_mode_flags" in status:
        t = np.asarray(status["timestamp"], dtype=np.int64)
        bits = np.asarray(status["control_mode_flags"]).astype(np.uint64)
        flying = (bits >> np.uint64(7)) & np.uint64(1) == 1
        return (time_intervals(t, flying, end=end_us),
                "estimator_status.control_mode_flags bit 7 (no vehicle_land_detected)")
    return [], "unknown: no vehicle_land_detected, estimator_status_flags or control_mode_flags"


def _primary(topics, start_us) -> list[tuple[int, int]]:
    sel = topics.get(("estimator_selector_status", 0))
    if sel is None or "primary_instance" not in sel or not len(sel["primary_instance"]):
        return [(start_us, 0)]
    t = np.asarray(sel["timestamp"], dtype=np.int64)
    p = np.asarray(sel["primary_instance"], dtype=int)
    change = np.concatenate([[True], p[1:] != p[:-1]])
    out = [(int(ti), int(pi)) for ti, pi in zip(t[change], p[change])]
    out[0] = (min(start_us, out[0][0]), out[0][1])
    return out


def _selection(topics, start_us):
    from .status import selector_history
    return selector_history(topics.get(("estimator_selector_status", 0)), start_us)


def _motion(topics) -> Motion | None:
    lp = topics.get(("vehicle_local_position", 0))
    if lp is None or "vx" not in lp:
        return None
    av = topics.get(("vehicle_angular_velocity", 0))
    acc = (np.column_stack([lp["ax"], lp["ay"], lp["az"]]).astype(float) if "ax" in lp else None)
    return Motion(
        time_us=np.asarray(lp["timestamp"], dtype=np.int64),
        velocity_ned=np.column_stack([lp["vx"], lp["vy"], lp["vz"]]).astype(float),
        angular_rate=(np.column_stack([av["xyz[0]"], av["xyz[1]"], av["xyz[2]"]]).astype(float)
                      if av is not None and "xyz[0]" in av else None),
        angular_rate_time_us=(np.asarray(av["timestamp"], dtype=np.int64) if av is not None else None),
        acceleration_ned=acc,
        yaw=np.asarray(lp["heading"], dtype=float) if "heading" in lp else None,
        source="vehicle_local_position, vehicle_angular_velocity",
    )


def _receiver(topics) -> ReceiverAccuracy | None:
    gps = topics.get(("vehicle_gps_position", 0))
    if gps is None or "eph" not in gps or "s_variance_m_s" not in gps:
        return None
    return ReceiverAccuracy(time_us=np.asarray(gps["timestamp"], dtype=np.int64),
                            horizontal_m=np.asarray(gps["eph"], dtype=float),
                            speed_m_s=np.asarray(gps["s_variance_m_s"], dtype=float),
                            source="vehicle_gps_position.eph, s_variance_m_s")


def _quat_yaw(q0, q1, q2, q3):
    return np.arctan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))


def _states(topics) -> dict[int, StateHistory]:
    """Filter state and covariance diagonal per instance, covariance layout by field count.

    ``estimator_states`` (v1.12+) or ``estimator_status.states`` (older). Covariance index of
    velocity/position: 4-6 / 7-9 when P has the same layout as the states (<= v1.14), 3-5 / 6-8
    for the error-state EKF (v1.15+: 23 covariances with 24 states, or 24 with 25 states).
    """
    out = {}
    for (name, inst), d in topics.items():
        if name == "estimator_status" and ("estimator_states", inst) in topics:
            continue
        if name not in ("estimator_states", "estimator_status") or "states[7]" not in d:
            continue
        n_states = sum(1 for k in d if k.startswith("states["))
        n_cov = sum(1 for k in d if k.startswith("covariances["))
        if n_cov == 0:
            continue
        error_state = n_cov < n_states
        vi, pi = (3, 6) if error_state else (4, 7)
        cov = lambda i: np.asarray(d[f"covariances[{i}]"], dtype=float)  # noqa: E731
        st = lambda i: np.asarray(d[f"states[{i}]"], dtype=float)  # noqa: E731
        t_us = np.asarray(d.get("timestamp_sample", d["timestamp"]), dtype=np.int64)
        gsf_yaw, gsf_var = _gsf_yaw(topics.get(("yaw_estimator_status", inst)), t_us)
        quat = np.column_stack([st(0), st(1), st(2), st(3)])
        if not np.mean(np.abs(np.linalg.norm(quat, axis=1) - 1.0) < 0.01) > 0.5:
            quat = None   # states[0:4] are mostly not a unit quaternion: an older state layout
        out[inst] = StateHistory(
            instance=inst, time_us=t_us,
            position_ned=np.column_stack([st(7), st(8), st(9)]),
            velocity_ned=np.column_stack([st(4), st(5), st(6)]),
            position_var=np.column_stack([cov(pi), cov(pi + 1), cov(pi + 2)]),
            velocity_var=np.column_stack([cov(vi), cov(vi + 1), cov(vi + 2)]),
            yaw=None if quat is None else _quat_yaw(*quat.T), source=name,
            covariance_note="diagonal of P only (" + ("error-state layout" if error_state else
                                                    "state layout") + f", {n_cov} entries)",
            attitude=quat, gsf_yaw=gsf_yaw,
            gsf_yaw_var=gsf_var,
        )
    return out


def _gsf_yaw(d, t_us: np.ndarray):
    """(yaw, variance) of the Gaussian-sum yaw estimator held onto ``t_us`` (NaN where it was
    not valid or older than 2 s; yaw_estimator_status is logged at ~1 Hz), or (None, None)."""
    if d is None or "yaw_composite" not in d:
        return None, None
    t = np.asarray(d.get("timestamp_sample", d["timestamp"]), dtype=np.int64)
    yaw = np.asarray(d["yaw_composite"], dtype=float)
    var = np.asarray(d["yaw_variance"], dtype=float)
    valid = np.isfinite(yaw) & (var > 0)
    if "yaw_composite_valid" in d:
        valid &= np.asarray(d["yaw_composite_valid"]) > 0
    return (hold_onto(t, yaw, t_us, 2_000_000, valid), hold_onto(t, var, t_us, 2_000_000, valid))


def _truth(topics) -> Truth | None:
    gt = topics.get(("vehicle_local_position_groundtruth", 0))
    if gt is None or "x" not in gt:
        return None
    return Truth(
        time_us=np.asarray(gt["timestamp"], dtype=np.int64),
        position_ned=np.column_stack([gt["x"], gt["y"], gt["z"]]).astype(float),
        velocity_ned=np.column_stack([gt["vx"], gt["vy"], gt["vz"]]).astype(float),
        yaw=np.asarray(gt["heading"], dtype=float) if "heading" in gt else None,
        source="vehicle_local_position_groundtruth",
        frame_note="simulator local NED; its origin may differ from the EKF origin",
    )


def _events(topics, ulog) -> list[Event]:
    events = []
    prim = topics.get(("estimator_selector_status", 0))
    if prim is not None and "primary_instance" in prim:
        p = np.asarray(prim["primary_instance"], dtype=int)
        t = np.asarray(prim["timestamp"], dtype=np.int64)
        for i in np.flatnonzero(p[1:] != p[:-1]) + 1:
            events.append(Event(int(t[i]), "primary_change",
                                f"primary EKF instance {p[i - 1]} -> {p[i]}", int(p[i])))
    for (name, inst), d in topics.items():
        if name != "estimator_event_flags":
            continue
        t = np.asarray(d["timestamp"], dtype=np.int64)
        for field, vals in d.items():
            if not (field.startswith("reset_") or field.startswith("starting_")):
                continue
            for i in np.flatnonzero(np.asarray(vals, dtype=bool)):
                events.append(Event(int(t[i]), "reset" if field.startswith("reset_") else "aiding",
                                    field, inst))
    for m in getattr(ulog, "logged_messages", [])[:2000]:
        events.append(Event(int(m.timestamp), "message", str(m.message)))
    events.sort(key=lambda e: e.time_us)
    return events
