"""Low-level DataFlash (.bin) access: pymavlink's index, numpy decoding, FMT/FMTU scaling.

pymavlink's :class:`DFReader_binary` is used for what it is good at: the Cython offset index
(``offsets[type]``), FMT/FMTU/UNIT/MULT bookkeeping and the rare text messages.  The bulk
messages (XKF*, NKF*, IMU, SIM...) are decoded here with one numpy gather per type and a
structured dtype built from the log's own FMT record, because pymavlink turns every message into
a Python object (~150 k msg/s, 20 s for 100 MB) while the gather runs at hundreds of MB/s.

Scaling rule (ArduPilot ``AP_Logger/LogStructure.h``: "this multiplier information applies to
the raw value present in the log"):

* letter ``c C e E`` -> ``raw / 100``, ``L`` -> ``raw / 1e7`` (what pymavlink does, computed the
  same way so values are bit-identical);
* otherwise, if FMTU gives a multiplier character that is not ``-``/``?`` and not 1, the value is
  ``raw * mult`` (computed as ``raw / (1/mult)`` like pymavlink's letter scaling).  pymavlink never
  applies these: an ``H``-typed XKF4.SV with multiplier ``B`` comes back from pymavlink as the raw
  integer 29 for 0.29;
* never both; ``TimeUS`` and other integer time stamps stay raw integers.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field

import numpy as np

from .model import LogError

HEAD = b"\xa3\x95"

#: numpy type for each DataFlash format letter (little-endian, packed).
LETTER_DTYPE = {
    "a": ("<i2", (32,)), "b": "i1", "B": "u1", "g": "<f2", "h": "<i2", "H": "<u2",
    "i": "<i4", "I": "<u4", "f": "<f4", "d": "<f8", "n": "S4", "N": "S16", "Z": "S64",
    "c": "<i2", "C": "<u2", "e": "<i4", "E": "<u4", "L": "<i4", "M": "i1", "q": "<i8", "Q": "<u8",
}
#: Scale implied by the format letter (pymavlink's FORMAT_TO_STRUCT).
LETTER_SCALE = {"c": 0.01, "C": 0.01, "e": 0.01, "E": 0.01, "L": 1e-7}
#: FMTU multiplier characters (AP_Logger/LogStructure.h), used when the log has no MULT records.
DEFAULT_MULTS = {"-": 0.0, "?": 1.0, "0": 1.0, "1": 1.0, "2": 100.0, "A": 1e-1, "B": 1e-2,
                 "C": 1e-3, "D": 1e-4, "E": 1e-5, "F": 1e-6, "G": 1e-7, "I": 1e-9,
                 "!": 3.6, "/": 3600.0}
_RAW_LETTERS = set("qQnNZa")  # never scaled by FMTU (time stamps, strings, arrays)


@dataclass
class Format:
    """One message type as the log defines it (FMT + FMTU)."""

    type_id: int
    name: str
    length: int
    letters: str
    columns: list[str]
    units: str = ""           # FMTU unit characters, one per column ("" when absent)
    mults: str = ""           # FMTU multiplier characters, one per column
    instance_field: str | None = None

    @property
    def dtype(self) -> np.dtype:
        names = ["_hdr"] + [c if c else f"_f{i}" for i, c in enumerate(self.columns)]
        fmts = ["S3"] + [LETTER_DTYPE[ch] for ch in self.letters]
        return np.dtype({"names": names, "formats": fmts})


@dataclass
class Table:
    """Decoded columns of one message type (scaled), plus what was done to them."""

    name: str
    columns: dict[str, np.ndarray]
    raw: np.ndarray                      # the structured (unscaled) records
    fmt: Format
    fmtu_scaled: dict[str, float] = field(default_factory=dict)  # column -> FMTU mult applied

    def __len__(self) -> int:
        return int(self.raw.shape[0])

    def __contains__(self, col: str) -> bool:
        return col in self.columns

    def __getitem__(self, col: str) -> np.ndarray:
        return self.columns[col]

    def get(self, col: str, default=None):
        return self.columns.get(col, default)

    def select(self, mask: np.ndarray) -> "Table":
        return Table(self.name, {k: v[mask] for k, v in self.columns.items()}, self.raw[mask],
                     self.fmt, self.fmtu_scaled)


def _fmt_from_pymavlink(f, mult_lookup: dict[str, float]) -> Format:
    return Format(type_id=f.type, name=f.name, length=f.len, letters=f.format,
                  columns=list(f.columns), instance_field=f.instance_field)


class DataFlash:
    """An opened DataFlash log: pymavlink's index plus numpy decoding of any message type."""

    def __init__(self, path: str):
        from pymavlink import DFReader

        self.path = path
        self.notes: list[str] = []
        # pymavlink prints diagnostics from Python *and* from its Cython indexer (C stdio), so
        # capture at the file-descriptor level to keep ``--json -`` output clean.
        captured: list[str] = []
        try:
            with capture_output(captured):
                self._r = _IndexReader(path)
        except LogError:
            raise
        except Exception as exc:  # pymavlink raises bare Exceptions for bad FMT records
            raise LogError(path, f"not a readable DataFlash log ({exc})") from exc
        self.pymavlink_messages = [ln for ln in captured if ln.strip()]
        r = self._r
        self.size = int(r.data_len)
        self.buf = np.frombuffer(r.data_map, dtype=np.uint8) if self.size else np.zeros(0, np.uint8)
        self.mult_lookup = dict(DEFAULT_MULTS)
        self.mult_lookup.update(getattr(r, "mult_lookup", {}) or {})
        self.formats: dict[str, Format] = {}
        for tid, f in r.formats.items():
            self.formats[f.name] = _fmt_from_pymavlink(f, self.mult_lookup)
        self._cache: dict[str, Table | None] = {}
        self._ofs_cache: dict[str, np.ndarray] = {}
        self.cut: dict[str, int] = {}
        self.unframed: dict[str, int] = {}
        self._ends: np.ndarray | None = None
        self._read_fmtu()

    # -- format metadata -------------------------------------------------------------------
    def _read_fmtu(self) -> None:
        """FMTU unit/multiplier characters per type (pymavlink keeps only derived unit strings)."""
        t = self.decode("FMTU", scale=False)
        if t is None:
            return
        by_id = {f.type_id: f for f in self.formats.values()}
        for ftype, units, mults in zip(t["FmtType"], t["UnitIds"], t["MultIds"]):
            f = by_id.get(int(ftype))
            if f is None:
                continue
            f.units = units.split(b"\0")[0].decode("ascii", "replace")
            f.mults = mults.split(b"\0")[0].decode("ascii", "replace")
            if "#" in f.units and f.units.index("#") < len(f.columns):
                f.instance_field = f.columns[f.units.index("#")]

    def count(self, name: str) -> int:
        f = self.formats.get(name)
        if f is None:
            return 0
        return int(self._r.counts[f.type_id])

    def has(self, name: str) -> bool:
        return self.count(name) > 0

    def offsets(self, name: str) -> np.ndarray:
        """Byte offsets of the complete, well-framed records of ``name``.

        Dropped: a record cut by the end of the file, and a record not followed by another
        record header (0xA3 0x95) - a false sync on header bytes inside garbage.
        """
        if name in self._ofs_cache:
            return self._ofs_cache[name]
        f = self.formats[name]
        n = self._r.counts[f.type_id]
        ofs = np.asarray(self._r.offsets[f.type_id][:n], dtype=np.int64)
        complete = ofs + f.length <= self.size
        self.cut[name] = int((~complete).sum())
        ofs = ofs[complete]
        end = ofs + f.length
        inner = end + 2 <= self.size
        framed = np.ones(len(ofs), dtype=bool)
        e = end[inner]
        framed[inner] = (self.buf[e] == 0xA3) & (self.buf[e + 1] == 0x95)
        framed[end == self.size] = True
        if (~framed).any():
            # the last good record before a garbage block is not followed by a header either:
            # keep an unframed record if some record ends exactly where it starts
            bad = np.flatnonzero(~framed)
            ok = np.isin(ofs[bad], self._record_ends())
            framed[bad[ok]] = True
            self.unframed[name] = int((~ok).sum())
        self._ofs_cache[name] = ofs[framed]
        return self._ofs_cache[name]

    def _record_ends(self) -> np.ndarray:
        """End offsets of every indexed record (built only when a framing check needs it)."""
        if self._ends is None:
            parts = []
            for tid, f in self._r.formats.items():
                n = self._r.counts[tid] if tid < len(self._r.counts) else 0
                if n:
                    parts.append(np.asarray(self._r.offsets[tid][:n], dtype=np.int64) + f.len)
            self._ends = np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
        return self._ends

    # -- decoding --------------------------------------------------------------------------
    def decode(self, name: str, scale: bool = True) -> Table | None:
        """All records of ``name`` as a :class:`Table`; ``None`` when the log has none."""
        key = f"{name}:{scale}"
        if key in self._cache:
            return self._cache[key]
        f = self.formats.get(name)
        table = None
        if f is not None and self.count(name):
            ofs = self.offsets(name)
            dt = f.dtype
            if dt.itemsize != f.length:
                self.notes.append(f"{name}: FMT length {f.length} does not match its format "
                                  f"'{f.letters}' ({dt.itemsize} bytes); not decoded")
            elif len(ofs):
                # one gather of whole records, then a zero-copy structured view
                idx = ofs[:, None] + np.arange(f.length, dtype=np.int64)[None, :]
                raw = self.buf[idx].view(dt).reshape(-1)
                cols, scaled = _scale_columns(raw, f, self.mult_lookup) if scale else (
                    {c: raw[c] for c in raw.dtype.names if c != "_hdr"}, {})
                table = Table(name, cols, raw, f, scaled)
        self._cache[key] = table
        return table

    def recv_all(self, types: list[str]) -> list:
        """pymavlink message objects of the (rare) text types, in log order."""
        present = [t for t in types if self.has(t)]
        if not present:
            return []
        r = self._r
        out = []
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            r.rewind()
            while True:
                m = r.recv_match(type=present, strict=True)
                if m is None:
                    break
                out.append(m)
            r.rewind()
        return out

    def close(self) -> None:
        self.buf = None
        self._cache.clear()
        with contextlib.suppress(Exception):
            self._r.close()


def _scale_columns(raw: np.ndarray, f: Format, mult_lookup: dict[str, float]):
    """Scaled float64 columns (integer columns that need no scale keep their integer type)."""
    cols: dict[str, np.ndarray] = {}
    scaled: dict[str, float] = {}
    for i, (col, letter) in enumerate(zip(f.columns, f.letters)):
        name = col if col else f"_f{i}"
        v = raw[name]
        if letter in LETTER_SCALE:
            # pymavlink divides by 1/mult "for floating point accuracy"; do the same, bit for bit
            cols[name] = v.astype(np.float64) / (1.0 / LETTER_SCALE[letter])
            continue
        m_ch = f.mults[i] if i < len(f.mults) else "-"
        mult = mult_lookup.get(m_ch, 0.0)
        if letter in _RAW_LETTERS or m_ch in "-?" or mult in (0.0, 1.0):
            cols[name] = v
            continue
        # FMTU multiplier (pymavlink ignores these for values)
        if 0.0 < mult < 1.0:
            cols[name] = v.astype(np.float64) / (1.0 / mult)
        else:
            cols[name] = v.astype(np.float64) * mult
        scaled[name] = mult
    return cols, scaled


class _IndexReader:
    """pymavlink's DFReader_binary without its clock search.

    ``DFReader_binary.__init__`` ends with ``init_clock()``, which iterates messages in Python
    until it finds a GPS week and, on a log without GPS time, walks the whole file.  The auditor
    only uses ``TimeUS`` (the log's own clock), so the clock is fixed to a microsecond clock.
    """

    def __new__(cls, path: str):
        from pymavlink import DFReader

        class Reader(DFReader.DFReader_binary):
            def init_clock(self):
                self._rewind(keep_messages=True)
                self.init_clock_usec()

        return Reader(path, zero_time_base=True)


@contextlib.contextmanager
def capture_output(lines: list[str]):
    """Redirect fds 1 and 2 (and sys.stdout/stderr) to a temp file; append its lines."""
    import os
    import sys
    import tempfile

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:
                    pass
            with contextlib.redirect_stdout(io.StringIO()) as o, \
                    contextlib.redirect_stderr(io.StringIO()) as e:
                try:
                    yield
                finally:
                    lines.extend((o.getvalue() + e.getvalue()).splitlines())
        finally:
            with contextlib.suppress(Exception):
                import ctypes
                ctypes.CDLL(None).fflush(None)  # flush C stdio buffers into the temp file
            for fd, dup in saved:
                os.dup2(dup, fd)
                os.close(dup)
            tmp.seek(0)
            lines.extend(tmp.read().decode("utf-8", "replace").splitlines())


def text(b) -> str:
    """A DataFlash char array as str (NUL-terminated, undecodable bytes replaced)."""
    if isinstance(b, (bytes, np.bytes_)):
        b = bytes(b).split(b"\0")[0]
        try:
            return b.decode("utf-8")
        except UnicodeDecodeError:
            return b.decode("latin-1")
    return str(b)


def record_coverage(df: DataFlash) -> tuple[int, int]:
    """(bytes covered by indexed records, bytes left over) - left-over bytes are garbage/cuts."""
    covered = sum(df.count(f.name) * f.length for f in df.formats.values())
    return covered, df.size - covered


__all__ = ["DataFlash", "Table", "Format", "text", "record_coverage"]
