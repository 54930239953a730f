"""Which vehicle a log belongs to, what airframe it is, and when it started (UTC).

Vehicle id rules, in order (``flights.vehicle_id_source`` says which one gave the id):

* ``sys_uuid``: PX4's ``sys_uuid`` info field (the flight controller's unique MCU id);
* ``BRD_SERIAL_NUM``: ArduPilot's board serial number parameter, when set (non-zero);
* ``board_id``: ArduPilot's boot message with the board name and its 96-bit MCU id
  (``CubeOrange 00300026 3037510A 33383631``);
* ``folder``: the name of the folder holding the log (fleets are often filed by vehicle);
  ``--vehicle-from folder`` makes this the only rule.
"""

from __future__ import annotations

import datetime as dt
import os
import re

#: ArduPilot prints the board type and the MCU's unique id (three 32-bit words) at boot
BOARD_ID = re.compile(r"^(\S+) ([0-9A-Fa-f]{8}) ([0-9A-Fa-f]{8}) ([0-9A-Fa-f]{8})$")
VEHICLE_RULES = ("auto", "folder")


def folder_id(path: str) -> str:
    return os.path.basename(os.path.dirname(os.path.abspath(path))) or "/"


def vehicle_identity(log, path: str, rule: str = "auto") -> tuple[str, str]:
    """(vehicle id, the rule that gave it) for a :class:`parsers.FlightLog` (None: unreadable log)."""
    if rule == "auto" and log is not None:
        uuid = (log.metadata or {}).get("sys_uuid", "").strip()
        if log.autopilot == "PX4" and uuid:
            return uuid, "sys_uuid"
        serial = (log.parameters or {}).get("BRD_SERIAL_NUM")
        if log.autopilot == "ArduPilot" and serial:
            return f"{serial:.0f}", "BRD_SERIAL_NUM"
        for e in log.events:
            if e.kind == "message" and BOARD_ID.match(e.text.strip()):
                return e.text.strip(), "board_id"
    return folder_id(path), "folder"


def vehicle_kind(log) -> str | None:
    """copter / plane / rover ... (ArduPilot) or the MAV_TYPE name (PX4), without the board."""
    if log is None:
        return None
    if log.autopilot == "ArduPilot" and log.metadata.get("vehicle_type"):
        return log.metadata["vehicle_type"]
    # the PX4 parser's vehicle is "<MAV_TYPE name> <ver_hw>"
    return (log.vehicle or "").removesuffix(log.metadata.get("ver_hw", "")).strip() or "unknown"


def airframe(log) -> str | None:
    """The group a log's baselines are taken over: vehicle type plus the airframe parameters."""
    if log is None:
        return None
    p = log.parameters or {}
    kind = vehicle_kind(log)
    if log.autopilot == "PX4":
        if p.get("SYS_AUTOSTART"):
            return f"{kind} (SYS_AUTOSTART {p['SYS_AUTOSTART']:.0f})"
        return kind
    if "FRAME_CLASS" in p:
        return f"{kind} (FRAME_CLASS {p['FRAME_CLASS']:.0f}, FRAME_TYPE {p.get('FRAME_TYPE', 0):.0f})"
    if "Q_FRAME_CLASS" in p and p.get("Q_ENABLE"):
        return f"{kind} (Q_FRAME_CLASS {p['Q_FRAME_CLASS']:.0f})"
    return kind


def start_utc(log) -> dt.datetime | None:
    """UTC of the log's first time stamp (GPS clock, from the parser's ``metadata['utc_start']``)."""
    text = (log.metadata or {}).get("utc_start") if log is not None else None
    if not text:
        return None
    return dt.datetime.strptime(text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=dt.timezone.utc)
