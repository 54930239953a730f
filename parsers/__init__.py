"""Log parsers: one entry point, :func:`open_log`, returning the normalised :class:`FlightLog`."""

from __future__ import annotations

import hashlib
import os

from .dataflash import MAGIC as DATAFLASH_MAGIC
from .model import (  # noqa: F401  (re-exported vocabulary)
    SENSORS, Event, FlightLog, InnovationStream, LogError, Motion, Provenance, StateHistory, Truth,
)
from .ulog import MAGIC as ULOG_MAGIC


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
    try:
        with open(path, "rb") as fh:
            head = fh.read(600)
    except OSError as exc:
        raise LogError(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from exc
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
    from .dataflash import read_dataflash
    from .tlog import read_tlog
    from .ulog import read_ulog

    read = {"ulog": read_ulog, "dataflash": read_dataflash, "tlog": read_tlog}[fmt]
    from .timebase import enforce_increasing

    try:
        return enforce_increasing(read(path))
    except LogError:
        raise
    except MemoryError:
        raise LogError(path, "out of memory while reading the log")
    except Exception as exc:  # a parser bug: still one line, no traceback, and named as a bug
        raise LogError(path, f"internal error in the {fmt} parser ({type(exc).__name__}: {exc}); "
                             "please report it with this log") from exc
