"""ArduPilot DataFlash (.bin) logs, EKF3 (XKF*) and EKF2 (NKF*), into the normalised model.

Public entry point: :func:`read_dataflash` (called by :func:`parsers.open_log`).

Reading (:mod:`parsers.dataflash.records`): one chunked pass with pymavlink's Cython offset indexer;
every wanted type (EKF, IMU, SIM, PARM, MSG, EV, ...) is decoded with numpy from the log's own
FMT/FMTU/MULT records.  pymavlink's ``DFReader`` is not used at run time (it builds Python
objects per message and keeps its index as Python lists, ~2.4x the file in RAM); the tests
check every decoded field against it.  EKF streams are rebuilt in :mod:`parsers.dataflash.ekf`
(NIS formulas, de-duplication and rejection rules are documented there).

Choices documented here because checks depend on them:

* ``instance`` is the EKF core index ``C`` (EKF2 logs before ~2019 have no ``C``: NKF1-5 are
  core 0 and NKF6-9 core 1).
* ``in_air``: STAT.isFlying when logged (Plane, old Copter); else the EV events NOT_LANDED (28)
  .. LAND_COMPLETE (18)/DISARMED (11); for Rover/Boat the armed intervals (ARMED 10 ..
  DISARMED 11); else, as a fallback, motion of the primary core (XKF1 horizontal speed > 1 m/s
  or |VD| > 0.5 m/s, gaps < 3 s merged, runs < 2 s dropped).  ``in_air_source`` says which.
* ``primary``: XKF4.PI over time (the same on every core's rows); changes become
  ``primary_change`` events, ERR subsystem 24 and "primary changed" MSG texts ``lane_switch``.
* ``parameters``: every PARM as float, last value wins; a gate/noise/delay parameter that
  changed during the log is named in ``warnings``.
* ``states``: XKF1 position/velocity/yaw for every core, XKQ attitude, XKY0 yaw of the
  Gaussian-sum yaw estimator (the compass-free heading; XKY1, its per-model velocity
  innovations without variances, and XKV2, the bias/magnetic-field/wind variances, are counted
  but not decoded: nothing reads them); XKV1 variances (P diagonal at the
  delayed fusion horizon, ~2 Hz) exist only for the primary core and are held onto XKF1 times.
* ``truth``: SIM (lat, lng, AMSL alt, yaw) converted to NED about the EKF origin (ORGN type 0),
  with SIM2 velocity interpolated onto SIM times.
"""

from __future__ import annotations

import re

import numpy as np

from .ekf import (EkfParams, VelocityFusionInputs, apply_velocity_fusion_noise, core_streams, gnss_vel_axes,
                  height_sensor, nav_acceleration)
from .records import DataFlash, MissingColumn, Table, text
from ..intervals import time_intervals
from ..model import (
    GPS_EPOCH_UNIX_S, GPS_UTC_LEAP_S, Event, FlightLog, LogError, Motion, ReceiverAccuracy, SensorHeight,
    StateHistory, Truth, hold_onto, utc_iso,
)

LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 deg of latitude (AP_Common)

EV_NAMES = {10: "ARMED", 11: "DISARMED", 15: "AUTO_ARMED", 17: "LAND_COMPLETE_MAYBE",
            18: "LAND_COMPLETE", 19: "LOST_GPS", 25: "SET_HOME", 28: "NOT_LANDED",
            57: "MOTORS_INTERLOCK_ENABLED", 60: "EKF_ALT_RESET", 61: "LAND_CANCELLED_BY_PILOT",
            62: "EKF_YAW_RESET", 67: "GPS_PRIMARY_CHANGED", 163: "SURFACED", 164: "NOT_SURFACED"}
ERR_EKF_PRIMARY = 24

#: Per-core message names: the role ("1", "3", "4", "5", "S", "V1", "Q", "Y0") -> message name.
ROLES = ("1", "3", "4", "5", "S", "V1", "Q", "Y0")

#: What the parser decodes ({type: columns or None for all}); everything else is only indexed.
WANTED: dict[str, list[str] | None] = {
    **{f"{fam}{i}": None for fam in ("XKF", "NKF") for i in (1, 3, 4, 5, 6, 8, 9)},
    # the output predictor rows: only what _states reads (a third of XKF1's bytes at 500 MB)
    **{name: ["TimeUS", "C", "PN", "PE", "PD", "VN", "VE", "VD", "Yaw"] for name in ("XKF1", "NKF1", "NKF6")},
    # accelerometer bias estimates: the IMU reference is corrected with them (_acceleration_ned)
    "XKF2": ["TimeUS", "C", "AX", "AY", "AZ"], "NKF2": ["TimeUS", "C", "AZbias"],
    "XKFS": None, "XKV1": None, "NKFS": None, "XKQ": None, "NKQ": None,
    "XKY0": ["TimeUS", "C", "YC", "YCS"], "NKY0": ["TimeUS", "C", "YC", "YCS"],
    "IMU": ["TimeUS", "I", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"], "RATE": ["TimeUS", "R", "P", "Y"],
    "ATT": ["TimeUS", "Roll", "Pitch", "Yaw"],
    "SIM": ["TimeUS", "Lat", "Lng", "Alt", "Yaw"], "SIM2": ["TimeUS", "VN", "VE", "VD"],
    "ORGN": None, "STAT": ["TimeUS", "isFlying"], "GPS": ["TimeUS", "I", "Status", "Alt", "GMS", "GWk", "NSats"],
    "GPA": ["TimeUS", "I", "HAcc", "SAcc", "VAcc"], "BARO": ["TimeUS", "I", "Alt"], "RFND": None,
    "PARM": None, "MSG": None, "EV": None, "ERR": None, "MODE": None, "VER": None,
}
#: Types decoded only around another type's records: SIM2 is read at SIM's bracketing samples.
NEAR = {"SIM2": "SIM"}


#: fewer XKF4 rows than this without XKF3 are more likely damaged bytes than an XKF4-only log
XKF4_ONLY_MIN_ROWS = 10

def read_dataflash(path: str) -> FlightLog:
    """Read an ArduPilot DataFlash log into a :class:`FlightLog`.

    Raises :class:`LogError` for a file pymavlink cannot index or that has no FMT records.
    A truncated tail, garbage between records and missing EKF messages become ``warnings``.
    """
    from .. import file_sha256

    df = DataFlash(path, WANTED, near=NEAR)
    try:
        log = _build(df, path, df.sha256 or file_sha256(path))
        log.warnings += _time_back_warning(df)
        return log
    finally:
        df.close()


def _build(df: DataFlash, path: str, sha: str) -> FlightLog:
    warnings: list[str] = []
    if set(df.formats) <= {"FMT"}:
        raise LogError(path, "DataFlash header but no FMT records "
                             "(not a log, or cut in its header)")
    warnings += _integrity_warnings(df)

    params, param_changes = _part(warnings, "parameters", ({}, {}), _parameters, df.decode("PARM"))
    firmware, vehicle = _part(warnings, "firmware", ("ArduPilot (version not logged)", "unknown"),
                              _firmware, df, params)
    events = _part(warnings, "events", [], _events, df)
    start_us, end_us = int(df.start_us or 0), int(df.end_us or 0)

    family, estimator, est_notes = _pick_family(df, params)
    warnings += est_notes
    metadata = {"vehicle_type": vehicle,
                "AHRS_EKF_TYPE": f"{params.get('AHRS_EKF_TYPE', float('nan')):g}"}
    utc = _utc_start(df, start_us)
    if utc:
        metadata["utc_start"] = utc
    log = FlightLog(path=path, format="dataflash", autopilot="ArduPilot", firmware=firmware,
                    vehicle=vehicle, start_us=start_us, end_us=end_us, sha256=sha, streams=[],
                    in_air=[], in_air_source="", parameters=params, primary=[], events=events,
                    warnings=warnings, estimator=estimator, metadata=metadata)
    if family is None:
        warnings.append("no EKF3 (XKF*) or EKF2 (NKF*) messages in the log: nothing to audit "
                        "(EK*_LOG_LEVEL / LOG_BITMASK may have disabled them)")
        log.in_air, log.in_air_source = _part(warnings, "in-air time", ([], "unknown: damaged records"),
                                              _in_air, df, end_us, vehicle, None)
        return log

    prefix = "EK3_" if family == "XKF" else "EK2_"
    for name, vals in param_changes.items():
        if name.startswith(prefix) and ("GATE" in name or "NSE" in name or "DELAY" in name):
            warnings.append(f"{name} changed during the log ({', '.join(f'{v:g}' for v in vals)});"
                            " the last value is used for every sample")
    cores = _part(warnings, "EKF cores", {}, _split_cores, df, family)
    metadata["ekf_cores"] = ",".join(str(c) for c in sorted(cores))
    ep = EkfParams(params, prefix, vehicle)
    hgt, hgt_note = height_sensor(params, prefix)
    vel_axes, vel_note = gnss_vel_axes(params, prefix)
    glitch = params.get(prefix + "GLITCH_RAD", 25.0)
    clip = glitch <= 0
    if prefix == "EK3_" and any(params.get(f"EK3_SRC{i}_POSZ", 1) != params.get("EK3_SRC1_POSZ", 1)
                                for i in (2, 3)):
        warnings.append("EK3_SRC2/3_POSZ differ from SRC1: height rows after a source-set switch "
                        "are still labelled with the SRC1 sensor")
    if hgt is None:
        warnings.append(f"height innovations not exported: {hgt_note}")

    log.heights = _heights(df)          # before _gps_fixes, which releases the GPS records
    satellites = _part(warnings, "GPS satellites", None, _gps_satellites, df)
    fixes = _gps_fixes(df)
    for core, t in sorted(cores.items()):
        x3, x4 = t.get("3"), t.get("4")
        if x3 is None or x4 is None or not len(x3) or not len(x4):
            # EK3_LOG_LEVEL 1: the test ratios alone (a handful of rows is more likely damaged bytes)
            if x4 is not None and len(x4) >= XKF4_ONLY_MIN_ROWS:
                from .ratios import xkf4_only_streams
                found = xkf4_only_streams(core, x4, t.get("S"), t["names"]["4"], ep, hgt, hgt_note, vel_axes,
                                          vel_note, _rate_note(x4["TimeUS"], family), fixes)
                log.streams += found
                warnings.append(f"core {core}: no {family}3 rows: the {family}4 test ratios alone are audited")
                continue
            warnings.append(f"core {core}: no {family}3/{family}4 rows; no innovation streams")
            continue
        log.streams += _part(warnings, f"core {core} innovations", [], _core, core, t, x3, x4, family, ep,
                             hgt, hgt_note, clip, vel_axes, vel_note, fixes, events)
        # peak memory: the innovation tables are done with; _primary reads only XKF4 TimeUS and PI,
        # the lane selection XKF3 TimeUS and ErSc
        for role in ("5", "S"):
            t.pop(role, None)
        t["3"] = Table(x3.name, {c: x3[c] for c in ("TimeUS", "ErSc") if c in x3}, x3.fmt, x3.offsets)
        t["4"] = Table(x4.name, {c: x4[c] for c in ("TimeUS", "PI") if c in x4}, x4.fmt, x4.offsets)
        del x3, x4
    if not log.streams:
        warnings.append("EKF messages present but every sample is empty (sensors not fused)")
    _gnss_fusion_notes(fixes, log.streams)

    log.primary = _part(warnings, "primary core", [(0, 0)], _primary, df, family, cores, events)
    from .selection import dataflash_selection
    log.selection = _part(warnings, "lane selection", None, dataflash_selection, cores, family)
    log.states = _part(warnings, "states", {}, _states, cores, family)
    cores.clear()     # peak memory: the per-core tables are copied into the model by now
    log.motion = _part(warnings, "motion", None, _motion, df, log)
    log.receiver = _part(warnings, "receiver accuracy", None, _receiver, df)
    _part(warnings, "GNSS velocity fusion noise", None, _velocity_fusion_noise, log, satellites, ep)
    log.truth = _part(warnings, "truth", None, _truth, df, log, warnings)
    log.in_air, log.in_air_source = _part(warnings, "in-air time", ([], "unknown: damaged records"),
                                          _in_air, df, end_us, vehicle, log.motion)
    for s in log.streams:
        if s.sensor == "heading" and log.in_air:
            # the firmware blocks yaw fusion on a failed test only in flight
            s.rejected &= log.in_air_mask(s.time_us)
            s.fused = ~s.rejected
    log.events.sort(key=lambda e: e.time_us)
    warnings += _rebuild_limits(log, family)
    return log


def _core(core, t, x3, x4, family, ep, hgt, hgt_note, clip, vel_axes, vel_note, fixes, events):
    """The innovation streams of one EKF core (and its reset events, appended to ``events``)."""
    x3, x4, xs = _align_core(x3, x4, t.get("S"))
    rate = _rate_note(x4["TimeUS"], family)
    mag_scaled = bool(x3.fmtu_scaled.get("IMX"))
    streams = core_streams(core, x3, x4, t.get("5"), xs, t["names"], ep, hgt, hgt_note,
                           clip, vel_axes, vel_note, mag_scaled, rate, fixes)
    events += _reset_events(core, x4)
    return streams


def _part(warnings: list[str], what: str, default, fn, *args):
    """``fn(*args)``, or ``default`` with a warning when a damaged FMT record left out a column it
    reads: a damaged format costs only the part of the flight that needs it."""
    try:
        return fn(*args)
    except MissingColumn as exc:
        warnings.append(f"{what} not read: {exc} (a damaged format record)")
        return default


# -- integrity -------------------------------------------------------------------------------

def _integrity_warnings(df: DataFlash) -> list[str]:
    """Truncated last record, garbage between records, false syncs, FMT conflicts."""
    out = []
    cut = [n for n, k in df.cut.items() if k]
    if cut:
        out.append(f"log is truncated: the last {cut[0]} record is cut at byte {df.size}; "
                   "parsed up to the cut")
    false_sync = sum(df.unframed.values())
    if false_sync:
        out.append(f"{false_sync} record header(s) inside garbage were not followed by a record "
                   "and were dropped")
    covered, left = df.coverage()
    if left > 0 and not (cut and left < 256):
        first = f", the first at byte {df.first_gap}" if df.first_gap is not None else ""
        out.append(f"{left} bytes ({100.0 * left / max(df.size, 1):.2g} % of the file) are not "
                   "part of any complete record (garbage between messages, unknown message "
                   f"types or a cut tail){first}; skipped")
    for c in df.fmt_conflicts[:3]:
        out.append(f"FMT conflict: {c}; the first definition is used")
    return out


def _time_back_warning(df: DataFlash) -> list[str]:
    """Records dropped because their TimeUS went back (known once every type was decoded)."""
    if not df.time_back:
        return []
    first = min(o for _, o in df.time_back.values())
    kinds = ", ".join(f"{k} {n}" for k, (n, _) in sorted(df.time_back.items(), key=lambda kv: kv[1][1])[:5])
    return [f"{sum(n for n, _ in df.time_back.values())} records whose TimeUS goes back (a block "
            f"written twice, a clock reset or a second recording) were skipped, the first at byte "
            f"{first} ({kinds})"]


# -- text messages -----------------------------------------------------------------------------

def _parameters(parm: Table | None) -> tuple[dict[str, float], dict[str, list[float]]]:
    """All PARM values as floats (last value wins) and the parameters that changed."""
    params: dict[str, float] = {}
    history: dict[str, list[float]] = {}
    if parm is None:
        return params, history
    for name, value in zip(parm["Name"], parm["Value"].astype(np.float64)):
        name, value = text(name), float(value)
        if name in params and params[name] != value:
            history.setdefault(name, [params[name]]).append(value)
        params[name] = value
    return params, history


def _rows(df: DataFlash, name: str, *cols: str):
    """(TimeUS, col...) rows of a small text-ish message type, strings decoded."""
    t = df.decode(name)
    if t is None or any(c not in t for c in cols) or "TimeUS" not in t:
        return []
    # Python lists first: iterating numpy scalars costs more than the decoding itself
    arrays = [[text(v) for v in a] if a.dtype.kind == "S" else a.tolist()
              for a in [t["TimeUS"]] + [t[c] for c in cols]]
    return list(zip(*arrays))


def _firmware(df: DataFlash, params) -> tuple[str, str]:
    """(firmware string, vehicle) from VER.FWS or the first 'Ardu*'/'APM:*' MSG."""
    fw = next((r[1] for r in _rows(df, "VER", "FWS") if r[1]), "")
    if not fw:
        fw = next((r[1] for r in _rows(df, "MSG", "Message")
                   if re.match(r"(Ardu\w+|APM:\w+|ArduPilot)\b", r[1])), "")
    low = fw.lower()
    vehicle = next((v for k, v in (("copter", "copter"), ("plane", "plane"), ("rover", "rover"),
                                   ("sub", "sub"), ("heli", "copter"), ("blimp", "blimp"),
                                   ("tracker", "antenna_tracker")) if k in low), "")
    if not vehicle:
        vehicle = "plane" if "ARSPD_TYPE" in params or "TECS_CLMB_MAX" in params else "unknown"
    if vehicle == "rover" and params.get("FRAME_CLASS") == 2:
        vehicle = "boat"
    return fw or "ArduPilot (version not logged)", vehicle


def _events(df: DataFlash) -> list[Event]:
    out = []
    for t, msg in _rows(df, "MSG", "Message"):
        kind = "lane_switch" if ("primary changed" in msg or "lane switch" in msg.lower()) \
            else "reset" if "reset" in msg.lower() else "message"
        out.append(Event(int(t), kind, msg))
    for t, i in _rows(df, "EV", "Id"):
        i = int(i)
        out.append(Event(int(t), "reset" if i in (60, 62) else "event",
                         f"EV {i} {EV_NAMES.get(i, '')}".strip()))
    for t, sub, code in _rows(df, "ERR", "Subsys", "ECode"):
        sub, code = int(sub), int(code)
        if sub == ERR_EKF_PRIMARY:
            out.append(Event(int(t), "lane_switch", f"ERR EKF_PRIMARY: core {code}", instance=code))
        else:
            out.append(Event(int(t), "error", f"ERR subsystem {sub} code {code}"))
    mode = df.decode("MODE")
    if mode is not None and "Mode" in mode:
        rsn = mode.get("Rsn", np.full(len(mode), -1))
        for t, m, r in zip(mode["TimeUS"], mode["Mode"], rsn):
            out.append(Event(int(t), "mode", f"mode {int(m)} (reason {int(r)})"))
    out.sort(key=lambda e: e.time_us)
    return out


# -- EKF tables --------------------------------------------------------------------------------

def _pick_family(df: DataFlash, params) -> tuple[str | None, str, list[str]]:
    """Which EKF's messages to audit, from AHRS_EKF_TYPE and what the log contains."""
    has3 = df.has("XKF4") or df.has("XKF3")
    has2 = df.has("NKF4") or df.has("NKF3")
    ahrs = params.get("AHRS_EKF_TYPE")
    notes = []
    if ahrs == 3 and has3:
        fam = "XKF"
    elif ahrs == 2 and has2:
        fam = "NKF"
    elif has3 or has2:
        fam = "XKF" if has3 else "NKF"
        notes.append(f"AHRS_EKF_TYPE={ahrs if ahrs is not None else 'absent'}: the flight used "
                     f"{'SITL truth (10)' if ahrs == 10 else 'another AHRS'}; auditing the "
                     f"{'EKF3' if fam == 'XKF' else 'EKF2'} that was logged alongside")
    else:
        return None, "", notes
    if has3 and has2:
        notes.append(f"both EKF2 and EKF3 were logged; only the "
                     f"{'EKF3' if fam == 'XKF' else 'EKF2'} (active, AHRS_EKF_TYPE) is audited")
    return fam, "EKF3" if fam == "XKF" else "EKF2", notes


def _distinct(a: np.ndarray) -> np.ndarray:
    """Sorted distinct values of a 1-D array: ``np.unique`` without its first-call import of
    ``numpy.ma`` (16 ms of the CLI's start-up in numpy 2.x)."""
    a = np.sort(np.asarray(a))
    return a[np.r_[True, a[1:] != a[:-1]]] if len(a) else a


def _split_cores(df: DataFlash, fam: str) -> dict[int, dict]:
    """{core: {role: Table, "names": {role: message name}}}, split by the core field ``C``.

    Logs without ``C`` (EKF2 before ~2019) use one message name per core: fam1..5 are core 0,
    fam6..9 core 1 (fam6 = fam1, fam8 = fam3, fam9 = fam4; core 1 has no fam5).
    """
    names = {"1": fam + "1", "3": fam + "3", "4": fam + "4", "5": fam + "5", "S": fam + "S",
             "V1": fam[0] + "KV1", "Q": fam[0] + "KQ", "Y0": fam[0] + "KY0"}
    cores: dict[int, dict] = {}
    probe = df.decode(names["4"]) or df.decode(names["3"])
    if probe is not None and "C" in probe:
        for role in ROLES:
            t = df.take(names[role])
            if t is None or "C" not in t:
                continue
            c_col = t["C"]
            for c in _distinct(c_col):
                d = cores.setdefault(int(c), {"names": names})
                d[role] = t.select(c_col == c)
        return cores
    legacy = {0: {r: names[r] for r in ("1", "3", "4", "5")},
              1: {"1": fam + "6", "3": fam + "8", "4": fam + "9"}}
    for c, roles in legacy.items():
        for role, name in roles.items():
            t = df.take(name)
            if t is not None and len(t):
                cores.setdefault(c, {"names": dict(names, **roles)})[role] = t
    return cores


def _heights(df: DataFlash) -> list[SensorHeight]:
    """Raw height sensors of instance 0: GPS ``Alt`` (3-D fixes; GPA ``VAcc`` held on), BARO
    ``Alt`` (relative to the baro's ground calibration), RFND ``Dist`` (downward, orientation
    25, status 4 = good, where logged)."""
    out = []
    gps = df.decode("GPS")              # kept for _gps_fixes
    if gps is not None and "Alt" in gps and len(gps):
        sel = gps["Status"] >= 3 if "Status" in gps else np.ones(len(gps), bool)
        if "I" in gps:
            sel &= gps["I"] == 0
        t = gps["TimeUS"][sel].astype(np.int64)
        var = np.full(len(t), np.nan)
        gpa = df.decode("GPA")  # kept: _receiver takes it later
        if gpa is not None and "VAcc" in gpa and len(gpa):
            ga = gpa["I"] == 0 if "I" in gpa else np.ones(len(gpa), bool)
            tg = gpa["TimeUS"][ga].astype(np.int64)
            order = np.argsort(tg, kind="stable")
            var = hold_onto(tg[order], np.asarray(gpa["VAcc"][ga], float)[order] ** 2, t, 300_000)
        out.append(SensorHeight("gnss_hgt", t, np.asarray(gps["Alt"][sel], float), var, "GPS.Alt"))
    baro = df.take("BARO")
    if baro is not None and "Alt" in baro and len(baro):
        sel = baro["I"] == 0 if "I" in baro else np.ones(len(baro), bool)
        out.append(SensorHeight("baro_hgt", baro["TimeUS"][sel].astype(np.int64), np.asarray(baro["Alt"][sel], float),
                                np.full(int(sel.sum()), np.nan), "BARO.Alt"))
    rf = df.take("RFND")
    if rf is not None and "Dist" in rf and len(rf):
        sel = np.ones(len(rf), bool)
        for col, want in (("Instance", 0), ("Orient", 25), ("Stat", 4)):
            if col in rf:
                sel &= rf[col] == want
        if sel.any():
            out.append(SensorHeight("rng_hgt", rf["TimeUS"][sel].astype(np.int64), np.asarray(rf["Dist"][sel], float),
                                    np.full(int(sel.sum()), np.nan), "RFND.Dist"))
    return out


def _velocity_fusion_noise(log: FlightLog, satellites, ep: EkfParams) -> None:
    """Every pooled GNSS velocity stream moved to its fused variance (``ekf.apply_velocity_fusion_noise``)
    from the receiver's speed accuracy (``log.receiver``), its satellites (``satellites``: times and
    GPS.NSats, or None) and ``accNavMag`` from the IMU's NED acceleration (``log.motion``), else from
    the core's velocity."""
    rx, mo = log.receiver, log.motion
    nsats = None
    if rx is not None and satellites is not None:
        nsats = hold_onto(satellites[0], satellites[1], rx.time_us, 1_000_000)
        nsats = np.where(np.isfinite(nsats), nsats, 6.0)
    imu = None
    if mo is not None and mo.acceleration_ned is not None and np.isfinite(mo.acceleration_ned).any():
        ok = np.isfinite(mo.acceleration_ned).all(axis=1)
        imu = mo.time_us[ok], np.sqrt((mo.acceleration_ned[ok] ** 2).sum(axis=1))
    for s in log.streams:
        if s.sensor != "gnss_vel" or s.nis_kind != "pooled":
            continue
        inputs, src = None, ""
        if rx is not None and imu is not None:
            inputs = VelocityFusionInputs(rx.time_us, rx.speed_m_s, nsats, *imu)
            src = "the IMU's NED acceleration"
        elif rx is not None and s.instance in log.states:
            st = log.states[s.instance]
            inputs = VelocityFusionInputs(rx.time_us, rx.speed_m_s, nsats, st.time_us,
                                          nav_acceleration(st.time_us, st.velocity_ned))
            src = "the core's XKF1 velocity (no IMU logged; its resets included)"
        apply_velocity_fusion_noise(s, ep, inputs, acc_source=src)


def _gps_satellites(df: DataFlash):
    """(times, GPS.NSats) of GPS instance 0, or None where not logged (read before ``_gps_fixes``
    releases the GPS records)."""
    gps = df.decode("GPS")  # kept for _gps_fixes
    if gps is None or "NSats" not in gps or not len(gps):
        return None
    sel = gps["I"] == 0 if "I" in gps else np.ones(len(gps), bool)
    return gps["TimeUS"][sel].astype(np.int64), np.asarray(gps["NSats"][sel], float)


def _gps_fixes(df: DataFlash) -> np.ndarray | None:
    """Arrival times of the 3-D fixes of GPS instance 0 (None when GPS is not logged)."""
    gps = df.take("GPS")
    if gps is None or "Status" not in gps:
        return None
    sel = gps["Status"] >= 3
    if "I" in gps:
        sel &= gps["I"] == 0
    return _distinct(gps["TimeUS"][sel].astype(np.int64))


def _utc_start(df: DataFlash, start_us: int) -> str | None:
    """UTC of the log's first time stamp, from the first 3-D fix's GPS week and time of week."""
    gps = df.decode("GPS")   # not take(): _gps_fixes reads it again
    if gps is None or not all(c in gps for c in ("GMS", "GWk", "Status")):
        return None
    ok = np.flatnonzero((gps["Status"] >= 3) & (gps["GWk"] > 0))
    if not len(ok):
        return None
    i = ok[0]
    gps_s = float(gps["GWk"][i]) * 604800.0 + float(gps["GMS"][i]) * 1e-3
    return utc_iso(GPS_EPOCH_UNIX_S + gps_s - GPS_UTC_LEAP_S - (int(gps["TimeUS"][i]) - start_us) * 1e-6)


def _gnss_fusion_notes(fixes: np.ndarray | None, streams) -> None:
    """Say how the de-duplicated GNSS rows compare with the fixes that arrived meanwhile."""
    if fixes is None:
        return
    for s in streams:
        if not s.sensor.startswith("gnss") or s.n < 2:
            continue
        n_fix = int(np.searchsorted(fixes, s.time_us[-1], "right") -
                    np.searchsorted(fixes, s.time_us[0]))
        s.provenance.notes.append(
            f"{n_fix} 3-D GPS fixes (instance 0) arrived over this stream's span; {s.n} rows kept "
            "(value changes, plus fixes whose fusion repeated the quantised values)")


def _hold_index(t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """Index of the last ``t_from`` sample at or before each ``t_to`` (-1 if none)."""
    return np.searchsorted(t_from, t_to, side="right") - 1


def _align_core(x3: Table, x4: Table, xs: Table | None):
    """XKF3 rows paired with the XKF4 (and XKFS) row of the same time stamp.

    The firmware writes XKF4 and XKF3 in the same Log_Write call with the same TimeUS; when a
    pair is broken (a cut log, a dropped record) the XKF4 row at or before is used.
    """
    t3, t4 = x3["TimeUS"].astype(np.int64), x4["TimeUS"].astype(np.int64)
    if len(t3) == len(t4) and np.array_equal(t3, t4):
        pass
    else:
        i = _hold_index(t4, t3)
        ok = i >= 0
        x3, i = x3.select(ok), i[ok]
        x4 = x4.select(i)
    if xs is not None and len(xs):
        j = _hold_index(xs["TimeUS"].astype(np.int64), x3["TimeUS"].astype(np.int64))
        xs = xs.select(np.clip(j, 0, len(xs) - 1)) if (j >= 0).all() else None
    return x3, x4, xs


def _rate_note(t: np.ndarray, fam: str) -> str:
    if len(t) < 2:
        return "single logged sample"
    d = np.sort(np.diff(t.astype(np.int64)))
    dt = 0.5 * (d[(len(d) - 1) // 2] + d[len(d) // 2])  # the median (np.median imports numpy.ma)
    hz = 1e6 / dt if dt > 0 else float("nan")
    return (f"{fam}3/{fam}4 snapshots logged at {hz:.0f} Hz; each row's time is the log time the "
            "new values first appeared (the fusion happened up to one log period earlier)")


def _reset_events(core: int, x4: Table) -> list[Event]:
    out = []
    if "OFN" not in x4:
        return out
    ofs = np.column_stack([x4["OFN"], x4["OFE"]]).astype(np.float64)
    jump = np.flatnonzero(np.any(ofs[1:] != ofs[:-1], axis=1)) + 1
    for i in jump[:200]:
        out.append(Event(int(x4["TimeUS"][i]), "reset",
                         f"core {core} NE position reset ({ofs[i, 0]:.2f}, {ofs[i, 1]:.2f}) m",
                         instance=core))
    return out


def _primary(df: DataFlash, fam: str, cores, events: list[Event]) -> list[tuple[int, int]]:
    """Step function of the primary core from XKF4.PI, plus primary_change events."""
    from .selection import primary_rows
    rows = primary_rows(cores)
    if rows is None:
        return [(0, min(cores) if cores else 0)]
    tt, pi = rows
    if not len(tt):
        return [(0, 0)]
    ch = np.flatnonzero(pi[1:] != pi[:-1]) + 1
    out = [(int(tt[0]), int(pi[0]))] + [(int(tt[i]), int(pi[i])) for i in ch]
    for t, c in out[1:]:
        events.append(Event(t, "primary_change", f"EKF primary core -> {c} ({fam}4.PI)",
                            instance=c))
    return out


def _states(cores, fam: str) -> dict[int, StateHistory]:
    out = {}
    for core, t in cores.items():
        x1 = t.get("1")
        if x1 is None or not len(x1) or "PN" not in x1:
            continue
        tt = x1["TimeUS"].astype(np.int64)
        pos = np.column_stack([x1["PN"], x1["PE"], x1["PD"]]).astype(np.float64)
        vel = np.column_stack([x1["VN"], x1["VE"], x1["VD"]]).astype(np.float64)
        yaw = np.radians(x1["Yaw"].astype(np.float64)) if "Yaw" in x1 else None
        pvar = np.full((len(tt), 3), np.nan)
        vvar = np.full((len(tt), 3), np.nan)
        v1 = t.get("V1")
        note = (f"diagonal only; {fam[0]}KV1 is logged for the primary core only (~2 Hz, at the "
                "delayed fusion horizon) and held onto the XKF1 times for up to 1 s")
        if v1 is not None and len(v1) and "V09" in v1:
            tv = v1["TimeUS"].astype(np.int64)
            vvar = hold_onto(tv, np.column_stack([v1[f"V0{k}"] for k in (4, 5, 6)]), tt, 1_000_000)
            pvar = hold_onto(tv, np.column_stack([v1[f"V0{k}"] for k in (7, 8, 9)]), tt, 1_000_000)
        elif fam == "NKF":
            note = "EKF2 logs no covariance; variances are NaN"
        else:
            note = "this core has no XKV1 rows (logged for the primary core only); variances NaN"
        attitude = gsf_yaw = gsf_var = None
        q = t.get("Q")
        if q is not None and len(q) and "Q1" in q:
            attitude = hold_onto(q["TimeUS"].astype(np.int64),
                                 np.column_stack([q[f"Q{k}"] for k in (1, 2, 3, 4)]), tt)
        y0 = t.get("Y0")
        if y0 is not None and len(y0) and "YC" in y0:
            # YC/YCS: the GSF's composite yaw and its 1-sigma (deg); 0/0 before it has converged
            ty = y0["TimeUS"].astype(np.int64)
            yc, ycs = (np.radians(y0[c].astype(np.float64)) for c in ("YC", "YCS"))
            gsf_yaw = hold_onto(ty, yc, tt, 1_000_000, valid=ycs > 0)
            gsf_var = hold_onto(ty, ycs ** 2, tt, 1_000_000, valid=ycs > 0)
        out[core] = StateHistory(instance=core, time_us=tt, position_ned=pos, velocity_ned=vel,
                                 position_var=pvar, velocity_var=vvar, yaw=yaw,
                                 source=f"{t['names']['1']} (output predictor), {fam[0]}KV1",
                                 covariance_note=note, attitude=attitude, gsf_yaw=gsf_yaw,
                                 gsf_yaw_var=gsf_var)
    return out


def _motion(df: DataFlash, log: FlightLog) -> Motion | None:
    """Primary-core XKF1 velocity/yaw, IMU (instance 0) or RATE body rates."""
    if not log.states:
        return None
    parts = []
    for core, s in log.states.items():
        sel = log.primary_at(s.time_us) == core
        if sel.any():
            parts.append((s.time_us[sel], s.velocity_ned[sel],
                          s.yaw[sel] if s.yaw is not None else np.full(int(sel.sum()), np.nan)))
    if not parts:
        s = log.states[min(log.states)]
        parts = [(s.time_us, s.velocity_ned, s.yaw)]
    t = np.concatenate([p[0] for p in parts])
    order = np.argsort(t, kind="stable")
    vel = np.concatenate([p[1] for p in parts])[order]
    yaw = np.concatenate([p[2] for p in parts])[order]
    rate, rate_t, src = None, None, "XKF1 of the primary core (velocity NED, yaw)"
    imu = df.take("IMU")
    if imu is not None and "GyrX" in imu:
        if "I" in imu:
            imu = imu.select(imu["I"] == np.min(imu["I"]))
        rate_t = imu["TimeUS"].astype(np.int64)
        rate = np.column_stack([imu["GyrX"], imu["GyrY"], imu["GyrZ"]]).astype(np.float64)
        src += "; IMU[0] gyro (rad/s)"
    else:
        rt = df.decode("RATE")
        if rt is not None and "R" in rt:
            rate_t = rt["TimeUS"].astype(np.int64)
            rate = np.radians(np.column_stack([rt["R"], rt["P"], rt["Y"]]).astype(np.float64))
            src += "; RATE R/P/Y (deg/s -> rad/s)"
    bias, bias_src = _accel_bias(df, "NKF" if log.estimator == "EKF2" else "XKF")
    acc = _acceleration_ned(df, imu, t[order], bias)
    if acc is not None:
        src += (f"; IMU[0] accel{bias_src} rotated to NED with ATT, plus gravity, averaged between "
                "XKF1 rows")
    return Motion(time_us=t[order], velocity_ned=vel, angular_rate=rate,
                  angular_rate_time_us=rate_t, acceleration_ned=acc, yaw=yaw, source=src)


GRAVITY = 9.80665
ACC_BLOCK = 1 << 16   # IMU rows per block of the acceleration rotation


def _accel_bias(df: DataFlash, fam: str):
    """((times, (n, 3) body-frame accelerometer bias in m/s^2) of EKF core 0, the core on IMU 0, and
    a note) from XKF2.AX..AZ (EKF2 NKF2: the z bias alone), or (None, "") where not logged."""
    x2 = df.take(fam + "2")
    if x2 is None or not len(x2):
        return None, ""
    sel = x2["C"] == 0 if "C" in x2 else np.ones(len(x2), bool)
    t = x2["TimeUS"][sel].astype(np.int64)
    if fam == "XKF" and all(c in x2 for c in ("AX", "AY", "AZ")):
        b = np.column_stack([x2[c][sel] for c in ("AX", "AY", "AZ")]).astype(np.float64)
        note = " less core 0's bias estimate (XKF2.AX..AZ)"
    elif fam == "NKF" and "AZbias" in x2:
        z = np.asarray(x2["AZbias"][sel], np.float64)
        if not x2.fmtu_scaled.get("AZbias"):
            z = z / 100.0   # logged as 100 x m/s^2 (int8) without FMTU multipliers
        b = np.column_stack([np.zeros(len(t)), np.zeros(len(t)), z])
        note = " less core 0's z bias estimate (NKF2.AZbias)"
    else:
        return None, ""
    order = np.argsort(t, kind="stable")
    return (t[order], b[order]), note


def _acceleration_ned(df: DataFlash, imu, t_out: np.ndarray, bias=None) -> np.ndarray | None:
    """Kinematic NED acceleration from the IMU, on the ``t_out`` time base (or None).

    ``a_ned = R(roll, pitch, yaw) (f_body - b) + (0, 0, g)`` with R the body-to-NED rotation of ATT
    (ZYX Euler) and ``b`` the filter's accelerometer bias estimate (``bias``: (times, (n, 3)), held
    onto the IMU samples; none where not given). A body-frame bias left in turns with the heading and
    integrates to a velocity error that moves with the turns like an antenna offset (simulated
    180 s DataFlash flights, 0.05 m/s^2 turn-on bias: 0.3-0.6 m, 5 of 30 healthy flights flagged by
    EKF502). Besides the bias it contains no EKF corrections, which makes it the unbiased reference
    for delay estimation. The IMU (25-400 Hz) is integrated to velocity and differenced between output
    times, so the average over each interval is taken instead of aliasing vibration.
    """
    att = df.take("ATT")
    if imu is None or att is None or "AccX" not in imu or "Roll" not in att or len(t_out) < 3:
        return None
    ti = imu["TimeUS"].astype(np.int64)
    if len(ti) < 10:
        return None
    ta = att["TimeUS"].astype(np.int64)
    att_roll, att_pitch = att["Roll"].astype(float), att["Pitch"].astype(float)
    att_yaw = np.unwrap(np.radians(att["Yaw"].astype(float)))
    acc = [imu[c] for c in ("AccX", "AccY", "AccZ")]
    a = np.empty((len(ti), 3))
    # in blocks of IMU rows: the same element-wise arithmetic, without a dozen full-length
    # temporaries at the IMU rate (the peak memory of a 500 MB log)
    for lo in range(0, len(ti), ACC_BLOCK):
        blk = slice(lo, lo + ACC_BLOCK)
        roll = np.radians(np.interp(ti[blk], ta, att_roll))
        pitch = np.radians(np.interp(ti[blk], ta, att_pitch))
        yaw = np.interp(ti[blk], ta, att_yaw)
        f = np.column_stack([x[blk] for x in acc]).astype(np.float64)
        if bias is not None:
            f -= np.nan_to_num(hold_onto(bias[0], bias[1], ti[blk]))
        cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
        a[blk, 0] = cy * cp * f[:, 0] + (cy * sp * sr - sy * cr) * f[:, 1] + (cy * sp * cr + sy * sr) * f[:, 2]
        a[blk, 1] = sy * cp * f[:, 0] + (sy * sp * sr + cy * cr) * f[:, 1] + (sy * sp * cr - cy * sr) * f[:, 2]
        a[blk, 2] = -sp * f[:, 0] + cp * sr * f[:, 1] + cp * cr * f[:, 2] + GRAVITY
    dt = np.diff(ti) * 1e-6
    inc = a[1:] + a[:-1]
    del a
    inc *= 0.5
    inc *= dt[:, None]
    vel = np.empty((len(ti), 3))
    vel[0] = 0.0
    np.cumsum(inc, axis=0, out=vel[1:])
    del inc
    v_out = np.column_stack([np.interp(t_out, ti, vel[:, j]) for j in range(3)])
    with np.errstate(divide="ignore", invalid="ignore"):
        # a repeated time stamp (a damaged log; dropped later by parsers.timebase) gives NaN here
        acc = np.gradient(v_out, t_out * 1e-6, axis=0)
    acc[(t_out < ti[0]) | (t_out > ti[-1])] = np.nan
    return acc


def _receiver(df: DataFlash) -> ReceiverAccuracy | None:
    """GPA of the first receiver (GPA.I, where logged, numbers them)."""
    gpa = df.take("GPA")
    if gpa is None or not len(gpa) or "HAcc" not in gpa or "SAcc" not in gpa:
        return None
    first = np.asarray(gpa["I"]) == 0 if "I" in gpa else np.ones(len(gpa), bool)
    return ReceiverAccuracy(time_us=np.asarray(gpa["TimeUS"], dtype=np.int64)[first],
                            horizontal_m=np.asarray(gpa["HAcc"], dtype=float)[first],
                            speed_m_s=np.asarray(gpa["SAcc"], dtype=float)[first], source="GPA.HAcc, SAcc")


def _origin(df: DataFlash) -> tuple[float, float, float] | None:
    """EKF origin (lat, lng in deg, alt AMSL m) from the first ORGN Type 0 record."""
    o = df.decode("ORGN")
    if o is None or "Type" not in o:
        return None
    sel = np.flatnonzero(o["Type"] == 0)
    if not len(sel):
        return None
    i = sel[0]
    return float(o["Lat"][i]), float(o["Lng"][i]), float(o["Alt"][i])


def geodetic_to_ned(lat, lng, alt, origin) -> np.ndarray:
    """ArduPilot's flat-earth Location::get_distance_NE about ``origin``; D = -(alt - alt0)."""
    lat0, lng0, alt0 = origin
    dlat = (np.asarray(lat) - lat0) * 1e7
    dlng = (np.asarray(lng) - lng0) * 1e7
    dlng = (dlng + 1.8e9) % 3.6e9 - 1.8e9  # wrap across the antimeridian
    scale = np.cos(np.radians((np.asarray(lat) + lat0) / 2.0))
    n = dlat * LOCATION_SCALING_FACTOR
    e = dlng * LOCATION_SCALING_FACTOR * np.maximum(scale, 0.01)
    return np.column_stack([n, e, -(np.asarray(alt) - alt0)])


def _truth(df: DataFlash, log: FlightLog, warnings: list[str]) -> Truth | None:
    sim = df.take("SIM")
    if sim is None or "Lat" not in sim:
        return None
    origin = _origin(df)
    if origin is None:
        warnings.append("SIM truth present but no ORGN (EKF origin) record: truth not aligned")
        return None
    o = df.decode("ORGN")
    o0 = o.select(o["Type"] == 0)
    if any(len(o0[c]) and np.any(o0[c] != o0[c][0]) for c in ("Lat", "Lng", "Alt")):
        warnings.append("the EKF origin (ORGN type 0) changed during the log; truth uses the first")
    t = sim["TimeUS"].astype(np.int64)
    pos = geodetic_to_ned(sim["Lat"], sim["Lng"], sim["Alt"].astype(np.float64), origin)
    vel = np.full_like(pos, np.nan)
    s2 = df.take("SIM2")
    src = "SIM (Lat, Lng, Alt AMSL, Yaw)"
    if s2 is not None and "VN" in s2 and len(s2) > 1:
        # SIM2 runs at the scheduler rate (~400 Hz): interpolate from the bracketing samples only
        t2 = s2["TimeUS"].astype(np.int64)
        i = np.searchsorted(t2, t)
        near = _distinct(np.clip(np.concatenate([i - 1, i]), 0, len(t2) - 1))
        for k, c in enumerate(("VN", "VE", "VD")):
            vel[:, k] = np.interp(t.astype(np.float64), t2[near].astype(np.float64),
                                  s2[c][near].astype(np.float64), left=np.nan, right=np.nan)
        src += "; SIM2 VN/VE/VD interpolated onto SIM times"
    yaw = np.radians(sim["Yaw"].astype(np.float64)) if "Yaw" in sim else None
    return Truth(time_us=t, position_ned=pos, velocity_ned=vel, yaw=yaw, source=src,
                 frame_note=f"local NED about the EKF origin ORGN type 0 ({origin[0]:.7f}, "
                            f"{origin[1]:.7f}, {origin[2]:.2f} m AMSL), flat-earth as ArduPilot's "
                            "Location::get_distance_NE; SIM is the simulated vehicle's position")


def _event_intervals(ev, starts, ends, end: int) -> list[tuple[int, int]]:
    """[(t_start, t_end)] from EV ids: open at a ``starts`` id, close at an ``ends`` id."""
    state, is_open = [], False
    for _, i in ev:
        if i in starts:
            is_open = True
        elif i in ends:
            is_open = False
        state.append(is_open)
    # still in the air when the log ends: the interval closes at ``end``
    return time_intervals([t for t, _ in ev], state, end=end)


def _in_air(df: DataFlash, end: int, vehicle: str, motion: Motion | None):
    """In-air intervals and how they were found (see the module docstring for the order)."""
    stat = df.decode("STAT")
    if stat is not None and "isFlying" in stat and len(stat):
        t = stat["TimeUS"].astype(np.int64)
        # runs that overlap (time going backwards) are merged, reversed ones dropped
        return (time_intervals(t, stat["isFlying"] > 0, max_gap=-1, min_duration=0),
                "STAT.isFlying (vehicle's own flying state)")
    ev = [(int(t), int(i)) for t, i in _rows(df, "EV", "Id")]
    if vehicle in ("rover", "boat"):
        iv = _event_intervals(ev, (10, 15), (11,), end)
        if iv:
            return iv, "rover/boat never flies: in_air = armed intervals (EV 10/15 .. 11)"
        if motion is None:
            return [], "rover/boat, never armed in this log"
    elif any(i == 28 for _, i in ev):
        return (_event_intervals(ev, (28,), (18, 11), end),
                "EV NOT_LANDED (28) .. LAND_COMPLETE (18) / DISARMED (11)")
    if motion is not None and len(motion.time_us) > 1:
        v = motion.velocity_ned
        hs = np.hypot(v[:, 0], v[:, 1])
        # moving: horizontal speed > 1 m/s or climb/sink > 0.5 m/s
        moving = (hs > 1.0) | (np.abs(v[:, 2]) > 0.5)
        # gap strictly under 3 s (integer µs)
        iv = time_intervals(motion.time_us, moving, max_gap=3_000_000 - 1, min_duration=2_000_000)
        if vehicle in ("rover", "boat"):
            return iv, "rover/boat, no arming events: in_air = moving (XKF1 speed > 1 m/s) fallback"
        return iv, ("fallback from motion: primary-core XKF1 horizontal speed > 1 m/s or "
                    "|VD| > 0.5 m/s, gaps < 3 s merged, runs < 2 s dropped (no STAT, no EV 28)")
    return [], "unknown: no STAT, no landing events and no XKF1 motion"


def _rebuild_limits(log: FlightLog, fam: str) -> list[str]:
    """What could not be rebuilt, stated once per log so the report can say why."""
    out = ["innovation variances are not logged by ArduPilot; S is rebuilt from the logged "
           "sqrt(test ratio) and the gate (exact for one-axis sensors, pooled for GNSS, "
           "worst-axis for the 3-axis magnetometer)"]
    out.append("the firmware truncates the logged sqrt(test ratio) to 0.01 steps: small NIS "
               "values (logged ratio < 0.1) are biased low, and a logged 0 leaves S undefined")
    if fam == "NKF":
        out.append("EKF2 logs no covariance (no NKV): NEES against truth cannot use P")
    if any(s.sensor == "gnss_vel" and s.dim == 3 for s in log.streams):
        out.append("GNSS velocity: per-axis NIS is not recoverable (SV pools N, E, D whose "
                   "variances differ); only the pooled NIS is exact")
    return out


__all__ = ["read_dataflash", "geodetic_to_ned"]
