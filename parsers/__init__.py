"""Log parsers: one entry point, :func:`open_log`, returning the normalised :class:`FlightLog`."""

from __future__ import annotations

import hashlib
import os

from .model import (  # noqa: F401  (re-exported vocabulary)
    SENSORS, Event, FlightLog, InnovationStream, LogError, Motion, Provenance, StateHistory, Truth,
)

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"


def detect_format(path: str) -> str:
    """Return ``"ulog"``, ``"dataflash"`` or ``"tlog"`` from the file's content (never its extension).

    A MAVLink telemetry log has no magic of its own: it is records of an 8-byte big-endian receive
    time (microseconds since 1970) followed by a MAVLink v1 (0xFE) or v2 (0xFD) frame, as pymavlink's
    ``mavlogfile`` reads them; two such records in a row identify it (:func:`tlog.looks_like_tlog`).
    """
    if not os.path.exists(path):
        raise LogError(path, "no such file")
    if os.path.isdir(path):
        raise LogError(path, "is a directory, not a log file")
    with open(path, "rb") as fh:
        head = fh.read(600)
    if not head:
        raise LogError(path, "empty file")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    from .tlog import looks_like_tlog
    if looks_like_tlog(head):
        return "tlog"
    raise LogError(path, "not a PX4 ULog, ArduPilot DataFlash or MAVLink telemetry log (unrecognised bytes "
                         f"{head[:8].hex(' ')})")


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def open_log(path: str | os.PathLike) -> FlightLog:
    """Open a PX4 ULog, ArduPilot DataFlash or MAVLink telemetry log and return the normalised model.

    Raises :class:`LogError` (one line: file and problem) for anything that is not a readable log.
    """
    path = os.fspath(path)
    fmt = detect_format(path)
    try:
        if fmt == "ulog":
            from .ulog import read_ulog
            return read_ulog(path)
        if fmt == "tlog":
            from .tlog import read_tlog
            return read_tlog(path)
        from .dataflash import read_dataflash
        return read_dataflash(path)
    except LogError:
        raise
    except MemoryError:
        raise LogError(path, "out of memory while reading the log")
    except Exception as exc:  # a parser bug or an unforeseen corruption: still one line, no traceback
        raise LogError(path, f"unreadable {fmt} log ({type(exc).__name__}: {exc})") from exc
