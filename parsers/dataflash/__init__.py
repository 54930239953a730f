"""ArduPilot DataFlash (.bin): the chunked record index and numpy decoding (:mod:`.records`), the
EKF3/EKF2 innovation rebuild (:mod:`.ekf`) and the conversion into the normalised model
(:mod:`.build`)."""

from __future__ import annotations

#: Every DataFlash record starts with these two bytes (HEAD_BYTE1, HEAD_BYTE2 of AP_Logger).
MAGIC = b"\xa3\x95"


def read_dataflash(path: str):
    """Read an ArduPilot DataFlash log into a :class:`parsers.FlightLog` (see :mod:`.build`)."""
    from .build import read_dataflash as read
    return read(path)
