"""PX4 ULog: the fast topic reader (:mod:`.reader`, pyulog as its fallback) and the conversion of the
EKF2 topics of every logging generation into the normalised model (:mod:`.build`)."""

from __future__ import annotations

#: The first 7 bytes of every ULog file (magic + version byte 1 + the fixed 0x12 0x35).
MAGIC = b"ULog\x01\x12\x35"


def read_ulog(path: str):
    """Read a PX4 ULog into a :class:`parsers.FlightLog` (see :mod:`parsers.ulog.build`)."""
    from .build import read_ulog as read
    return read(path)
