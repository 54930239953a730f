"""MAVLink telemetry logs (``.tlog``) -> :class:`FlightLog`: a degraded source in the same model.

A ground station's tlog is every MAVLink packet it received, each preceded by the receive time
(8 bytes, big-endian microseconds since 1970, the layout pymavlink's ``mavlogfile`` reads).  The
file is framed here and only the messages the model uses are decoded, by pymavlink's MAVLink 2
decoder (v1 and v2 frames, CRC checked): pymavlink decoding every message is 5x slower
(``benchmarks/bench_tlog.py``).  What it holds of the EKF is a once-a-second summary of the
*primary* instance:

* ArduPilot ``EKF_STATUS_REPORT``: the square roots of the EKF test ratios (``getVariances()``,
  the values XKF4 logs as SV, SP, SH, SM, SVT): velocity (pooled over the velocity axes),
  horizontal position (pooled over N, E), height, compass (max over the axes) and terrain
  (range finder) and airspeed.
* PX4 ``ESTIMATOR_STATUS``: ``estimator_status``'s ratios (max over axes; low-pass filtered from
  v1.16, see ``parsers/ulog/status.py``).

There is no innovation, no variance and no core index, so each ratio becomes a ratios-only stream
of instance 0 (the primary at that moment); verdicts are made where the rate and the statistic
allow and the notes say what a telemetry log cannot show.  Times are put on the autopilot's
boot clock (``time_boot_ms`` of its messages, or ESTIMATOR_STATUS ``time_usec``) so they line up
with the on-board log of the same flight.  In air: ``EXTENDED_SYS_STATE.landed_state`` where
sent, else ``HEARTBEAT.system_status == MAV_STATE_ACTIVE`` (armed: includes armed ground time).
Vehicle and autopilot from ``HEARTBEAT``, firmware from ``AUTOPILOT_VERSION`` or the version
text ArduPilot sends, parameters from ``PARAM_VALUE`` where the ground station fetched them.
"""

from __future__ import annotations

import os
import re
import struct

import numpy as np

from ..model import Event, FlightLog, InnovationStream, LogError, Provenance

TLOG_EPOCH_MIN_US = 946_684_800_000_000     # 2000-01-01: a receive time before it is not a tlog
TLOG_EPOCH_MAX_US = 4_102_444_800_000_000   # 2100-01-01
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = 3, 12, 8
MAV_TYPE_GCS = 6
MAV_STATE_ACTIVE = 4
LANDED_IN_AIR = (2, 3, 4)                   # MAV_LANDED_STATE in air, takeoff, landing
TYPES = ["HEARTBEAT", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE", "AUTOPILOT_VERSION",
         "PARAM_VALUE", "STATUSTEXT", "SYSTEM_TIME", "GPS_RAW_INT", "LOCAL_POSITION_NED"]
TELEMETRY_NOTE = ("telemetry log: once-a-second summaries of the primary EKF instance's test ratios, "
                  "no innovation, no variance, no per-axis values, no core index")

# EKF_STATUS_REPORT field -> (sensor, nis_kind, axes); height and velocity axes come from the parameters
AP_FIELDS = [("velocity_variance", "gnss_vel"), ("pos_horiz_variance", "gnss_pos"),
             ("pos_vert_variance", "_height"), ("compass_variance", "mag"),
             ("terrain_alt_variance", "hagl"), ("airspeed_variance", "airspeed")]
# PX4 gates where the ground station did not fetch the parameters (EKF2 defaults, params_*.yaml)
PX4_DEFAULT_GATES = {"EKF2_GPS_V_GATE": 5.0, "EKF2_GPS_P_GATE": 5.0, "EKF2_BARO_GATE": 5.0, "EKF2_MAG_GATE": 3.0,
                     "EKF2_HDG_GATE": 2.6, "EKF2_TAS_GATE": 5.0, "EKF2_RNG_GATE": 5.0}
# ESTIMATOR_STATUS field -> (sensor, axes in the max)
PX4_FIELDS = [("vel_ratio", "gnss_vel", 3), ("pos_horiz_ratio", "gnss_pos", 2), ("pos_vert_ratio", "baro_hgt", 1),
              ("mag_ratio", "mag", 3), ("hagl_ratio", "hagl", 1), ("tas_ratio", "airspeed", 1)]


def looks_like_tlog(head: bytes) -> bool:
    """True when ``head`` starts with two tlog records: an 8-byte receive time in a plausible range
    followed by a MAVLink v1 (0xFE) or v2 (0xFD) frame, the second record right after the first."""
    pos, seen = 0, 0
    first_t = None
    while seen < 2:
        if len(head) < pos + 8 + 3:
            return seen >= 1 and len(head) == pos   # a one-record file is still a tlog
        (t,) = struct.unpack(">Q", head[pos:pos + 8])
        if not TLOG_EPOCH_MIN_US <= t <= TLOG_EPOCH_MAX_US:
            return False
        if first_t is not None and abs(t - first_t) > 86_400_000_000:
            return False
        first_t = t
        magic, length = head[pos + 8], head[pos + 9]
        if magic == 0xFE:
            frame = 8 + length                       # stx len seq sys comp id payload crc(2)
        elif magic == 0xFD:
            signed = head[pos + 10] & 0x01 if len(head) > pos + 10 else 0
            frame = 12 + length + (13 if signed else 0)
        else:
            return False
        pos += 8 + frame
        seen += 1
    return True


def _mav_type_name(t: int) -> str:
    from ..ulog.build import MAV_TYPES
    return MAV_TYPES.get(int(t), f"MAV_TYPE {int(t)}")


# messages whose first payload field is time_boot_ms (uint32): read without decoding, for the clock
TIME_BOOT_FIRST = {30: "ATTITUDE", 32: "LOCAL_POSITION_NED", 33: "GLOBAL_POSITION_INT", 116: "SCALED_IMU2"}
MSG_SYSTEM_TIME = 2


def _frames(data: bytes):
    """(receive time us, msg id, sysid, start, end) of every tlog record, resynchronising on garbage.

    A record is an 8-byte big-endian receive time and one MAVLink frame: v1 ``FE len seq sys comp id
    payload crc2``, v2 ``FD len incompat compat seq sys comp id[3] payload crc2 [signature13]``.
    """
    pos, n, last_t = 0, len(data), None
    unpack_t = struct.Struct(">Q").unpack_from
    while pos + 8 + 8 <= n:
        magic, length = data[pos + 8], data[pos + 9]
        t = unpack_t(data, pos)[0]
        plausible = TLOG_EPOCH_MIN_US <= t <= TLOG_EPOCH_MAX_US and (
            last_t is None or abs(t - last_t) <= 86_400_000_000)
        if plausible and magic == 0xFE:
            end = pos + 8 + 8 + length
            msgid, sysid = data[pos + 13], data[pos + 11]
        elif plausible and magic == 0xFD and pos + 8 + 12 <= n:
            end = pos + 8 + 12 + length + (13 if data[pos + 10] & 0x01 else 0)
            msgid = data[pos + 15] | (data[pos + 16] << 8) | (data[pos + 17] << 16)
            sysid = data[pos + 13]
        else:
            # not a record here (a cut or corrupted stretch): find the next frame start whose
            # preceding 8 bytes are a plausible receive time (always past this position)
            nxt = pos + 9
            while True:
                a, b = data.find(b"\xfe", nxt), data.find(b"\xfd", nxt)
                cand = min(x for x in (a, b, n) if x >= 0)
                if cand >= n:
                    return
                if cand >= 8:
                    tc = unpack_t(data, cand - 8)[0]
                    if TLOG_EPOCH_MIN_US <= tc <= TLOG_EPOCH_MAX_US and (
                            last_t is None or abs(tc - last_t) <= 86_400_000_000):
                        pos = cand - 8
                        break
                nxt = cand + 1
            continue
        if end > n:
            return                      # a truncated last record
        last_t = t
        yield t, msgid, sysid, pos + 8, end
        pos = end


def _read_messages(path: str) -> dict[str, list]:
    """(receive time us, message) per type, for the types the model needs.

    The file is framed here and only the frames the model uses are decoded (pymavlink's
    MAVLink 2 decoder, CRC checked): decoding every message of a large tlog with pymavlink takes
    minutes.  ``time_boot_ms`` of the frequent messages is read straight from their payload.
    """
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    wanted = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in TYPES}
    decoder = mavlink.MAVLink(None)
    decoder.robust_parsing = True
    out: dict[str, list] = {t: [] for t in TYPES}
    out["_boot_ms"] = []
    with open(path, "rb") as fh:
        data = fh.read()
    u32 = struct.Struct("<I").unpack_from
    state_ids = {mavlink.MAVLINK_MSG_ID_PARAM_VALUE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
    seen: set = set()
    for t, msgid, sysid, a, b in _frames(data):
        if msgid in TIME_BOOT_FIRST:
            head = 6 if data[a] == 0xFE else 10
            payload = data[a + head:b - 2 - (13 if data[a] == 0xFD and data[a + 2] & 1 else 0)]
            if len(payload) >= 4:
                out["_boot_ms"].append((t, sysid, u32(payload, 0)[0]))
        if msgid not in wanted:
            continue
        if msgid in state_ids:
            # parameters and versions are state: a ground station re-fetching them sends the same bytes
            head, tail = (6, 2) if data[a] == 0xFE else (10, 2 + (13 if data[a + 2] & 1 else 0))
            key = (msgid, sysid, data[a + head:b - tail])      # the payload: not seq, CRC, signature
            if key in seen:
                continue
            seen.add(key)
        try:
            m = decoder.decode(bytearray(data[a:b]))
        except Exception:  # noqa: BLE001 - a bad CRC or unknown layout: the frame is skipped
            continue
        if m is None:
            continue
        m._timestamp = t * 1e-6
        out[wanted[msgid]].append((int(t), m))
    return out


def _autopilot_source(msgs) -> tuple[int, int, int, int] | None:
    """(system id, component id, MAV_AUTOPILOT, MAV_TYPE) of the vehicle (not a GCS): the most frequent."""
    counts: dict[tuple[int, int, int, int], int] = {}
    for _, m in msgs["HEARTBEAT"]:
        if m.autopilot == MAV_AUTOPILOT_INVALID or m.type == MAV_TYPE_GCS:
            continue
        k = (m.get_srcSystem(), m.get_srcComponent(), m.autopilot, m.type)
        counts[k] = counts.get(k, 0) + 1
    return max(counts, key=counts.get) if counts else None


def _boot_clock(msgs, sysid: int):
    """Receive time -> autopilot boot time (us): offsets from the vehicle's ``time_boot_ms`` messages,
    each time taking the latest offset before it (a reboot or a link delay change moves it)."""
    pairs = [(t, ms * 1000 - t) for t, sid, ms in msgs.get("_boot_ms", []) if sid == sysid and ms > 0]
    pairs += [(t, m.time_boot_ms * 1000 - t) for t, m in msgs["SYSTEM_TIME"]
              if m.get_srcSystem() == sysid and m.time_boot_ms > 0]
    pairs += [(t, int(m.time_usec) - t) for t, m in msgs["ESTIMATOR_STATUS"]
              if m.get_srcSystem() == sysid and m.time_usec > 0]   # PX4: boot time in us
    pairs.sort()
    if not pairs:
        return None, "receive time of the ground station (no time_boot_ms from the vehicle)"
    tr = np.array([p[0] for p in pairs], dtype=np.int64)
    off = np.array([p[1] for p in pairs], dtype=np.int64)
    # the link delay varies by packet: the least-delayed packet of the last 10 s gives the offset
    # (the largest boot - receive)
    import pandas as pd
    order = np.argsort(tr, kind="stable")
    tr, off = tr[order], off[order]
    smooth = pd.Series(off, index=pd.to_datetime(tr, unit="us")).rolling("10s").max().to_numpy().astype(np.int64)

    def to_boot(t):
        t = np.asarray(t, dtype=np.int64)
        i = np.clip(np.searchsorted(tr, t, side="right") - 1, 0, len(tr) - 1)
        return t + smooth[i]
    return to_boot, "autopilot boot time from time_boot_ms of the vehicle's messages (receive-time aligned)"


def _firmware(msgs, ap: int) -> str:
    for _, m in msgs["AUTOPILOT_VERSION"]:
        v = int(m.flight_sw_version)
        major, minor, patch, kind = (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF
        suffix = {255: "", 192: "-rc", 128: "-beta", 64: "-alpha", 0: "-dev"}.get(kind, "")
        return f"{'PX4' if ap == MAV_AUTOPILOT_PX4 else 'ArduPilot'} v{major}.{minor}.{patch}{suffix}"
    for _, m in msgs["STATUSTEXT"]:
        text = str(m.text).strip()
        if re.match(r"^(Ardu\w+|APM:\w+|PX4\w*)\s+V?\d+\.\d+", text):
            return text
    return "PX4 (version unknown)" if ap == MAV_AUTOPILOT_PX4 else "ArduPilot (version not in the telemetry)"


def _px4_version(firmware: str) -> tuple[int, int] | None:
    m = re.search(r"v(\d+)\.(\d+)", firmware)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _in_air(msgs, sysid, to_boot, start_us, end_us):
    from ..intervals import time_intervals
    ext = [(t, m.landed_state) for t, m in msgs["EXTENDED_SYS_STATE"] if m.get_srcSystem() == sysid]
    if ext and any(s != 0 for _, s in ext):
        t = to_boot(np.array([x[0] for x in ext]))
        flying = np.array([x[1] in LANDED_IN_AIR for x in ext])
        return time_intervals(t, flying, end=end_us), "EXTENDED_SYS_STATE.landed_state"
    hb = [(t, m.system_status) for t, m in msgs["HEARTBEAT"]
          if m.get_srcSystem() == sysid and m.type != MAV_TYPE_GCS and m.autopilot != MAV_AUTOPILOT_INVALID]
    if hb:
        t = to_boot(np.array([x[0] for x in hb]))
        active = np.array([x[1] == MAV_STATE_ACTIVE for x in hb])
        return (time_intervals(t, active, end=end_us),
                "HEARTBEAT.system_status ACTIVE (armed; no EXTENDED_SYS_STATE): armed ground time is included")
    return [], "unknown: no EXTENDED_SYS_STATE or vehicle HEARTBEAT in the telemetry"


def _ratio_stream(sensor, t_us, root, gate, gate_param, noise, delay, kind, dim, field, topic, notes,
                  axes, units, not_evaluable=None) -> InnovationStream | None:
    root = np.asarray(root, dtype=float)
    present = np.isfinite(root) & (root > 0)      # 0: not in use (or just reset)
    held = np.zeros(len(root), bool)
    held[1:] = root[1:] == root[:-1]
    keep = present & ~held
    if not keep.any():
        return None
    r = root[keep] ** 2
    n = int(keep.sum())
    tr = np.full((n, dim), np.nan)
    tr[:, 0] = r
    rejected = np.zeros(n, bool) if kind == "filtered" else r > 1.0
    if len(axes) != dim:
        axes = tuple(str(i) for i in range(dim))
    return InnovationStream(
        sensor=sensor, instance=0, time_us=np.asarray(t_us, dtype=np.int64)[keep],
        innovation=np.full((n, dim), np.nan), innovation_variance=np.full((n, dim), np.nan), test_ratio=tr,
        gate=gate, fused=~rejected, rejected=rejected, axes=tuple(axes), units=units,
        provenance=Provenance(topic=topic, fields=[field], notes=[TELEMETRY_NOTE] + notes,
                              dropped_duplicates=int((present & held).sum()), dropped_invalid=int((~present).sum())),
        nis_kind=kind, test_ratio_kind="per_axis" if dim == 1 or kind == "pooled" else "max_over_axes",
        gate_param=gate_param, noise_param=noise, delay_param=delay,
        rate_note="telemetry rate (about 1 Hz), not every fusion", not_evaluable=not_evaluable,
    )


def _velocity_inputs(mine, to_boot):
    """GPS_RAW_INT (vel_acc, satellites) and LOCAL_POSITION_NED velocity: what moves ArduPilot's GNSS
    velocity ratio from its test variance to its fused one (``dataflash.ekf.velocity_fusion_scale``)."""
    from ..dataflash.ekf import VelocityFusionInputs, nav_acceleration

    gps = [(t, m) for t, m in mine["GPS_RAW_INT"] if m.fix_type >= 3]
    if not gps:
        return None, "no GPS_RAW_INT 3-D fixes in the telemetry"
    fix_us = to_boot(np.array([t for t, _ in gps]))
    order = np.argsort(fix_us, kind="stable")
    sacc = np.array([getattr(m, "vel_acc", 0) or 0 for _, m in gps], float)[order] / 1000.0
    nsats = np.array([m.satellites_visible for _, m in gps], float)[order]
    lp = mine["LOCAL_POSITION_NED"]
    if len(lp) >= 2:
        acc_us = to_boot(np.array([t for t, _ in lp]))
        o2 = np.argsort(acc_us, kind="stable")
        acc = nav_acceleration(acc_us[o2], np.array([(m.vx, m.vy, m.vz) for _, m in lp], float)[o2])
        note = "LOCAL_POSITION_NED velocity at the telemetry rate"
    else:
        acc_us, o2, acc = np.zeros(0, np.int64), np.zeros(0, int), np.zeros(0)
        note = "nothing (no LOCAL_POSITION_NED: taken as 0)"
    return VelocityFusionInputs(fix_us[order], sacc, nsats, acc_us[o2], acc), note


def _ardupilot_streams(rows, to_boot, params, mine) -> list[InnovationStream]:
    from ..dataflash.ekf import EkfParams, apply_velocity_fusion_noise, gnss_vel_axes, height_sensor

    prefix = "EK2_" if int(params.get("AHRS_EKF_TYPE", 3)) == 2 else "EK3_"
    ep = EkfParams(params, prefix, "unknown")
    t = to_boot(np.array([r[0] for r in rows]))
    out = []
    vel_axes, vel_note = gnss_vel_axes(params, prefix)
    hgt, hgt_note = height_sensor(params, prefix)
    for field, sensor in AP_FIELDS:
        notes = [] if params else ["no parameters in the telemetry (not fetched): firmware default gates used"]
        if sensor == "_height":
            if hgt is None:
                continue
            sensor, notes = hgt, notes + [hgt_note]
        if sensor == "gnss_vel":
            kind, dim, axes, units, notes = "pooled", vel_axes, ("N", "E", "D"), "m/s", notes + [vel_note]
        elif sensor == "gnss_pos":
            kind, dim, axes, units = "pooled", 2, ("N", "E"), "m"
        elif sensor == "mag":
            kind, dim, axes, units = "worst_axis", 3, ("X", "Y", "Z"), "Gauss"
            notes = notes + ["compass ratio = sqrt of the largest axis ratio (EKF3 send_status_report)"]
        else:
            kind, dim, axes, units = "exact", 1, ("D",) if sensor == "hagl" else ("tas",), "m" if sensor == "hagl" \
                else "m/s"
        g, gname, gnotes = ep.gate(sensor)
        vals = [getattr(r[1], field, np.nan) for r in rows]
        delay, _ = ep.delay(sensor)
        s = _ratio_stream(sensor, t, vals, g, gname, ep.noise(sensor), delay, kind, dim,
                          f"EKF_STATUS_REPORT.{field}", "EKF_STATUS_REPORT", notes + gnotes, axes, units)
        if s is not None and sensor == "gnss_vel":
            inputs, in_note = _velocity_inputs(mine, to_boot)
            apply_velocity_fusion_noise(s, ep, inputs, sacc_source="GPS_RAW_INT.vel_acc", acc_source=in_note,
                                        missing=in_note)
        if s is not None:
            out.append(s)
    return out


def _px4_streams(rows, params, firmware) -> list[InnovationStream]:
    from ..ulog.status import FILTERED_REASON
    from ..ulog.build import SENSOR_INFO, _gate

    version = _px4_version(firmware)
    filtered = version is None or version >= (1, 16)
    reason = None
    if filtered:
        reason = (FILTERED_REASON.format(field="ESTIMATOR_STATUS ratio") if version is not None else
                  "the PX4 version is not in the telemetry (no AUTOPILOT_VERSION): its ESTIMATOR_STATUS ratios "
                  "may be low-pass filtered (v1.16+), which are no NIS, so no verdict is made")
    t = np.array([int(r[1].time_usec) for r in rows], dtype=np.int64)   # already the boot clock
    defaults = [k for k in PX4_DEFAULT_GATES if k not in params]
    params = {**PX4_DEFAULT_GATES, **params}
    out = []
    for field, sensor, dim in PX4_FIELDS:
        axes, units, _, _, noise, delay = SENSOR_INFO[sensor]
        gate, gate_param = _gate(sensor, params)
        kind = "filtered" if filtered else ("worst_axis" if dim > 1 else "exact")
        notes = [f"ESTIMATOR_STATUS.{field} = estimator_status's square-root ratio"
                 + (f", the maximum over {dim} axes" if dim > 1 else "")]
        if gate_param in defaults:
            notes.append(f"{gate_param} not in the telemetry: the EKF2 default {params[gate_param]:g} is used")
        s = _ratio_stream(sensor, t, [getattr(r[1], field, np.nan) for r in rows], gate, gate_param, noise, delay,
                          kind, dim, f"ESTIMATOR_STATUS.{field}", "ESTIMATOR_STATUS", notes, axes, units,
                          not_evaluable=reason)
        if s is not None:
            out.append(s)
    return out


def read_tlog(path: str) -> FlightLog:
    """Read a MAVLink telemetry log into the normalised model (see the module docstring)."""
    from .. import file_sha256

    msgs = _read_messages(path)
    src = _autopilot_source(msgs)
    if src is None:
        raise LogError(path, "MAVLink telemetry log without a vehicle HEARTBEAT (only ground-station traffic)")
    sysid, _, ap, mav_type = src
    to_boot, clock_note = _boot_clock(msgs, sysid)
    if to_boot is None:
        to_boot = lambda t: np.asarray(t, dtype=np.int64)  # noqa: E731
    mine = {k: [(t, m) for t, m in v if m.get_srcSystem() == sysid] for k, v in msgs.items() if k in TYPES}
    params: dict[str, float] = {}
    for _, m in mine["PARAM_VALUE"]:
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        params[name.strip("\x00")] = float(m.param_value)
    all_t = [t for v in mine.values() for t, _ in v] + [t for t, sid, _ in msgs["_boot_ms"] if sid == sysid]
    start_us, end_us = (int(to_boot(np.array([min(all_t)]))[0]), int(to_boot(np.array([max(all_t)]))[0])) \
        if all_t else (0, 0)
    firmware = _firmware(mine, ap)
    warnings = [TELEMETRY_NOTE + "; " + clock_note]
    if ap == MAV_AUTOPILOT_PX4:
        autopilot, estimator = "PX4", "EKF2"
        streams = _px4_streams(mine["ESTIMATOR_STATUS"], params, firmware) if mine["ESTIMATOR_STATUS"] else []
        if mine["ESTIMATOR_STATUS"] and not any(s.sensor == "gnss_vel" for s in streams) and not streams:
            warnings.append("ESTIMATOR_STATUS present but every ratio is 0 or NaN")
    else:
        autopilot = "ArduPilot"
        estimator = "EKF2" if int(params.get("AHRS_EKF_TYPE", 3)) == 2 else "EKF3"
        streams = _ardupilot_streams(mine["EKF_STATUS_REPORT"], to_boot, params, mine) \
            if mine["EKF_STATUS_REPORT"] else []
    if not streams:
        warnings.append("no EKF test ratios in the telemetry (EKF_STATUS_REPORT / ESTIMATOR_STATUS not streamed)")
    if not params:
        warnings.append("no PARAM_VALUE in the telemetry: gates are the firmware defaults")
    in_air, in_air_source = _in_air(mine, sysid, to_boot, start_us, end_us)
    events, primary = [], [(start_us, 0)]
    for t, m in mine["STATUSTEXT"]:
        text = str(m.text).strip()
        tb = int(to_boot(np.array([t]))[0])
        switch = re.search(r"(?:lane switch|primary changed:?)\s*(\d+)", text, re.IGNORECASE)
        if switch:
            core = int(switch.group(1))
            events.append(Event(tb, "lane_switch", text, instance=core))
            if core != primary[-1][1]:
                primary.append((tb, core))
        else:
            events.append(Event(tb, "message", text))
    return FlightLog(
        path=os.path.abspath(path), format="tlog", autopilot=autopilot, firmware=firmware,
        vehicle=_mav_type_name(mav_type), start_us=start_us, end_us=end_us, sha256=file_sha256(path),
        streams=streams, in_air=in_air, in_air_source=in_air_source, parameters=params, primary=primary,
        events=events, warnings=warnings, estimator=estimator,
        metadata={"mavlink_system": str(sysid), "time_base": clock_note},
    )
