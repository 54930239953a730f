"""Low-level DataFlash (.bin) access: pymavlink's Cython indexer, numpy decoding, FMT/FMTU scaling.

One pass over the file in chunks.  Each chunk (prefixed with the FMT records seen so far, so
the indexer knows every record length) goes through pymavlink's Cython offset indexer
``pymavlink.dfindexer.build_offsets`` - the same index ``DFReader_binary`` builds - and the
records of the wanted types are copied out with one numpy row gather per type and viewed through
a structured dtype built from the log's own FMT record.

Why not ``DFReader_binary`` itself: it turns every message into a Python object (~150 k msg/s,
~20-45 s for 100 MB), and even its index costs more than the file: it mmaps the whole log and
keeps ~40 bytes of Python list per record (2.2 M records for 100 MB), so peak RSS is ~2.4x the
file.  Chunking keeps the resident file data to one chunk.  pymavlink's DFReader remains the
reference the tests compare every decoded field against.

Scaling rule (ArduPilot ``AP_Logger/LogStructure.h``: "this multiplier information applies to
the raw value present in the log"):

* letter ``c C e E`` -> ``raw / 100``, ``L`` -> ``raw / 1e7`` (what pymavlink does, computed the
  same way so values are bit-identical);
* otherwise, if FMTU gives a multiplier character that is not ``-``/``?`` and not 1, the value is
  ``raw * mult`` (computed as ``raw / (1/mult)`` like pymavlink's letter scaling).  pymavlink never
  applies these: an ``H``-typed XKF4.SV with multiplier ``B`` comes back from pymavlink as the raw
  integer 29 for 0.29;
* never both; ``TimeUS`` and other 64-bit integers, strings and arrays stay raw.
"""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass, field

import numpy as np

from ..model import LogError

FMT_ID, FMT_LEN = 0x80, 89
FMT_DTYPE = np.dtype([("h", "S3"), ("Type", "u1"), ("Length", "u1"), ("Name", "S4"),
                      ("Format", "S16"), ("Columns", "S64")])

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
#: Always decoded: the metadata the decoder itself needs.
META_TYPES = ("FMTU", "UNIT", "MULT")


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
        if len(set(names)) != len(names) or len(self.columns) != len(self.letters):
            raise ValueError(f"{self.name}: FMT columns do not match its format '{self.letters}'")
        return np.dtype({"names": names, "formats": fmts})

    def subset(self, columns: list[str] | None) -> np.dtype:
        """Packed dtype of ``columns`` (the whole record for None)."""
        full = self.dtype
        if columns is None:
            return full
        return np.dtype([(c, full.fields[c][0]) for c in columns if c in full.names])


class MissingColumn(KeyError):
    """A column the reader needs is not in the type's FMT record (a damaged or foreign FMT)."""

    def __str__(self):
        return f"the {self.args[0]} records have no column {self.args[1]!r} in their FMT record"


@dataclass
class Table:
    """Decoded columns of one message type (scaled), plus what was done to them."""

    name: str
    columns: dict[str, np.ndarray]
    fmt: Format
    offsets: np.ndarray                  # byte offset of each record in the file
    fmtu_scaled: dict[str, float] = field(default_factory=dict)  # column -> FMTU mult applied

    def __len__(self) -> int:
        return int(self.offsets.shape[0])

    def __contains__(self, col: str) -> bool:
        return col in self.columns

    def __getitem__(self, col: str) -> np.ndarray:
        try:
            return self.columns[col]
        except KeyError:
            raise MissingColumn(self.name, col) from None

    def get(self, col: str, default=None):
        return self.columns.get(col, default)

    def select(self, mask: np.ndarray) -> "Table":
        # indices once: a boolean mask is re-scanned for every column (2.5x slower on XKF1)
        idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
        return Table(self.name, {k: v[idx] for k, v in self.columns.items()}, self.fmt,
                     self.offsets[idx], self.fmtu_scaled)


def _load_indexer():
    try:
        from pymavlink.dfindexer import build_offsets
    except ImportError:
        build_offsets = None
    return build_offsets


def _parse_fmt(rec: np.ndarray) -> Format | None:
    """A Format from one raw FMT record (None when the record is not a usable definition)."""
    def s(b):
        return bytes(b).split(b"\0")[0].decode("ascii", "replace")
    letters, cols = s(rec["Format"]), s(rec["Columns"])
    columns = cols.split(",") if cols else []
    f = Format(type_id=int(rec["Type"]), name=s(rec["Name"]), length=int(rec["Length"]),
               letters=letters, columns=columns)
    try:
        if any(ch not in LETTER_DTYPE for ch in letters) or f.dtype.itemsize != f.length:
            return None
    except ValueError:
        return None
    return f


class DataFlash:
    """A DataFlash log indexed and decoded in one chunked pass.

    ``types``: {message name: list of columns, or None for all}; ``None`` decodes every type
    (tests).  ``near``: {type A: type B}: decode only the records of A that lie within two
    records (in file order) of a record of B; every record of A is still counted.  Afterwards
    :meth:`decode` returns a :class:`Table` for any decoded type.
    """

    def __init__(self, path: str, types: dict[str, list[str] | None] | None = None,
                 chunk_bytes: int = 4 << 20, near: dict[str, str] | None = None):
        self.path = path
        self.size = os.path.getsize(path)
        self.near = dict(near or {})
        self.wanted = None if types is None else dict(types)
        if self.wanted is not None:
            for t in META_TYPES:
                self.wanted.setdefault(t, None)
        self.formats: dict[str, Format] = {}
        self.by_id: dict[int, Format] = {}
        self.counts: dict[str, int] = {}
        self.cut: dict[str, int] = {}          # records cut by the end of the file
        self.unframed: dict[str, int] = {}     # false syncs inside garbage, dropped
        self.fmt_conflicts: list[str] = []
        self.first_gap: int | None = None      # file offset of the first byte in no complete record
        self.time_back: dict[str, tuple[int, int]] = {}   # type -> (records dropped, first offset)
        self.sha256: str | None = None
        self.notes: list[str] = []
        self.start_us: int | None = None
        self.end_us: int | None = None
        self._parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._prefix_ids: set[int] = set()     # type ids whose FMT record is in the chunk prefix
        self._cache: dict[str, Table | None] = {}
        build_offsets = _load_indexer()
        if build_offsets is None:
            raise LogError(path, "pymavlink's dfindexer extension is missing (reinstall pymavlink)")
        try:
            self._index(build_offsets, chunk_bytes)
        except LogError:
            raise
        except (ValueError, IndexError, TypeError) as exc:
            raise LogError(path, f"not a readable DataFlash log ({exc})") from exc
        self._apply_fmtu()

    # -- the pass ----------------------------------------------------------------------------
    def _index(self, build_offsets, chunk_bytes: int) -> None:
        import hashlib
        import threading

        prefix = b""           # every FMT record seen so far, so each chunk is self-describing
        pos = 0
        sha = hashlib.sha256()
        # the file is read once: its SHA-256 is computed here, in a thread (hashlib releases the
        # GIL), over each chunk's new bytes while the indexer works on the chunk
        with open(self.path, "rb") as fh, silenced_output():
            # the Cython indexer prints a "bad header" line per garbage byte with C stdio: fds 1
            # and 2 go to /dev/null (kept, they cost ~100 bytes of memory per garbage byte); the
            # garbage is accounted for by coverage() and first_gap instead
            # one reused buffer: [FMT prefix | chunk]; fresh buffers per chunk cost page faults
            room = 256 * FMT_LEN
            chunk_bytes = max(1024, min(chunk_bytes, self.size))
            # two buffers, alternated: the hasher reads one while the next chunk fills the other
            stores = [bytearray(room + chunk_bytes) for _ in range(2 if self.size > chunk_bytes
                                                                   else 1)]
            busy: list = [None] * len(stores)   # the hashing thread of each buffer's last chunk
            k = 0
            while pos < self.size:
                npre = len(prefix)
                k = (k + 1) % len(stores)
                store, view = stores[k], memoryview(stores[k])
                if busy[k] is not None:
                    busy[k].join()  # the hasher may still read this buffer's previous chunk
                fh.seek(pos)
                n = fh.readinto(view[npre:npre + chunk_bytes])
                if not n:
                    break
                view[:npre] = prefix
                chunk = view[npre:npre + n]
                at_eof = pos + n >= self.size
                buf = view[:npre + n]
                offs = index_records(build_offsets, store, npre + n, npre)
                arr = np.frombuffer(store, dtype=np.uint8, count=npre + n)
                new_fmts = self._read_fmts(offs[FMT_ID], arr, npre)
                # the chunk's last record may be cut by the chunk end: stop before it and
                # start the next chunk there (at the end of the file a cut record is dropped)
                last = max((lst[-1] for lst in offs if lst and lst[-1] >= npre), default=None)
                limit = len(buf) if (at_eof or last is None or last == npre) else last
                if self.first_gap is None:
                    self.first_gap = self._first_gap(offs, npre, limit, pos)
                for tid, lst in enumerate(offs):
                    if not lst:
                        continue
                    f = self.by_id.get(tid)
                    if f is None:
                        continue
                    if f.name in self.near and self._want(f.name):
                        self._take(f, lst, None, arr, npre, pos, limit)   # counts every record
                        sub = self._near(lst, offs, self.near[f.name])
                        self._take(f, sub, sub, arr, npre, pos, limit, count=False)
                        continue
                    o = np.asarray(lst, dtype=np.int64) if self._want(f.name) else None
                    self._take(f, lst, o, arr, npre, pos, limit)
                del offs, arr
                if len(prefix) + len(new_fmts) > room:
                    raise LogError(self.path, "more than 256 FMT definitions (not a DataFlash log)")
                prefix += new_fmts
                advance = n if at_eof or limit <= npre else limit - npre
                # one chunk at a time: each thread starts after the previous one has finished
                prev = busy[1 - k] if len(busy) == 2 else busy[k]
                busy[k] = threading.Thread(target=_hash_after, args=(prev, sha, chunk[:advance]))
                busy[k].start()
                pos += advance
                if at_eof:
                    break
            for th in busy:
                if th is not None:
                    th.join()
            del chunk, buf, view
        self.sha256 = sha.hexdigest() if pos >= self.size else None

    def _read_fmts(self, lst, arr: np.ndarray, npre: int) -> bytes:
        """Parse the chunk's new FMT records; return their raw bytes for the next prefix."""
        new = [o for o in lst if o >= npre and o + FMT_LEN <= len(arr)]
        if not new:
            return b""
        o = np.asarray(new, dtype=np.int64)
        raw = np.lib.stride_tricks.sliding_window_view(arr, FMT_LEN)[o]
        recs = raw.view(FMT_DTYPE).reshape(-1)
        # the prefix holds one FMT per type id (a second recording in the file repeats them all)
        first = np.zeros(len(recs), dtype=bool)
        for i, tid in enumerate(recs["Type"].tolist()):
            if tid not in self._prefix_ids:
                self._prefix_ids.add(tid)
                first[i] = True
        raw = raw[first]
        for rec in recs:
            f = _parse_fmt(rec)
            if f is None:
                continue
            old = self.by_id.get(f.type_id)
            if old is not None and (old.letters, old.length) != (f.letters, f.length):
                self.fmt_conflicts.append(f"{old.name} redefined as {f.name} '{f.letters}'")
                continue  # keep the first definition: records already decoded use it
            if old is None:
                same_name = self.formats.get(f.name)
                if same_name is not None:
                    # a second type id under a known name (damage, or a spliced log): its records
                    # would be decoded with the other type's layout
                    self.fmt_conflicts.append(f"{f.name} defined for type {same_name.type_id} and again "
                                              f"for type {f.type_id}")
                    continue
                self.by_id[f.type_id] = f
                self.formats[f.name] = f
        return raw.tobytes()

    def _first_gap(self, offs, npre: int, limit: int, pos: int) -> int | None:
        """File offset of the first byte of ``buf[npre:limit]`` outside every record the indexer
        found (None when the records cover it).  The byte count decides first (a few bisects per
        type); the records are sorted only for a chunk that has a gap."""
        lengths = {t: f.length for t, f in self.by_id.items()}
        lengths.setdefault(FMT_ID, FMT_LEN)
        covered = sum((_bisect(lst, limit) - _bisect(lst, npre)) * lengths[t]
                      for t, lst in enumerate(offs) if lst and t in lengths)
        if covered >= limit - npre:
            return None
        parts = [(np.asarray(lst, np.int64), lengths[t]) for t, lst in enumerate(offs) if lst and t in lengths]
        if not parts:
            return pos
        starts = np.concatenate([p for p, _ in parts])
        ends = np.concatenate([p + n for p, n in parts])
        keep = (starts >= npre) & (starts < limit)
        order = np.argsort(starts[keep], kind="stable")
        starts, ends = starts[keep][order], ends[keep][order]
        reach = np.maximum.accumulate(np.concatenate([[npre], ends]))   # covered up to, before each
        gap = np.flatnonzero(starts > reach[:-1])
        at = int(reach[gap[0]]) if len(gap) else int(reach[-1])
        return at - npre + pos if at < limit else None

    def _want(self, name: str) -> bool:
        return self.wanted is None or name in self.wanted

    def _near(self, lst: list[int], offs, anchor_name: str) -> np.ndarray:
        """The offsets in ``lst`` within two records of an ``anchor_name`` record (file order).

        SITL's SIM2 (truth velocity, ~400 Hz) is used only at the bracketing samples of SIM
        (~10 Hz): decoding just those keeps a 40th of the log's largest message type.
        """
        a = self.formats.get(anchor_name)
        anchors = offs[a.type_id] if a is not None and a.type_id < len(offs) else []
        o = np.asarray(lst, dtype=np.int64)
        if not len(anchors) or not len(o):
            return o[:0]
        i = np.searchsorted(o, np.asarray(anchors, dtype=np.int64))
        near = np.clip((i[:, None] + np.arange(-2, 2)[None, :]).ravel(), 0, len(o) - 1)
        near.sort()
        return o[near[np.r_[True, near[1:] != near[:-1]]]]

    def _take(self, f: Format, lst, o, arr, npre: int, pos: int, limit: int,
              count: bool = True) -> None:
        """Count one type's records in this chunk and copy out the wanted ones (``o``)."""
        lo = np.searchsorted(o, npre) if o is not None else _bisect(lst, npre)
        # records starting at/after the limit belong to the next chunk
        hi = np.searchsorted(o, limit) if o is not None else _bisect(lst, limit)
        if hi <= lo:
            return
        first, lastr = lst[lo], lst[hi - 1]
        ends_cut = lastr + f.length > len(arr)
        if ends_cut:
            hi -= 1
            if count:
                self.cut[f.name] = self.cut.get(f.name, 0) + 1
        if hi > lo:  # a cut record contributes nothing, not even its time stamp
            self._times(f, arr, first, lst[hi - 1])
        if o is None:
            self.counts[f.name] = self.counts.get(f.name, 0) + (hi - lo)
            return
        o = o[lo:hi]
        end = o + f.length
        framed = np.ones(len(o), dtype=bool)
        inner = end + 2 <= len(arr)
        e = end[inner]
        framed[inner] = (arr[e] == 0xA3) & (arr[e + 1] == 0x95)
        if (~framed).any():
            # a record header inside garbage is followed by garbage; but so is the last good
            # record before a garbage block: keep an unframed record if a record ends where it
            # starts (its predecessor is a real record)
            bad = np.flatnonzero(~framed)
            # (a chunk starts where the previous chunk's last record starts: also a real record)
            ok = np.isin(o[bad], self._chunk_ends(arr)) | (o[bad] == npre)
            framed[bad[ok]] = True
            if count:
                self.unframed[f.name] = self.unframed.get(f.name, 0) + int((~ok).sum())
            o = o[framed]
        if count:
            self.counts[f.name] = self.counts.get(f.name, 0) + len(o)
        if not len(o):
            return
        cols = self.wanted.get(f.name) if self.wanted is not None else None
        dt = f.subset(cols)
        win = np.lib.stride_tricks.sliding_window_view(arr, f.length)
        rows = win[o]                          # one row gather: (n, length) bytes
        if cols is not None:
            # keep only the wanted fields' bytes: one strided copy per field (a 2-D fancy index
            # over the bytes is ~10x slower on the 400 Hz types)
            full = rows.view(f.dtype).reshape(-1)
            sub = np.empty(len(o), dtype=dt)
            for c in dt.names:
                sub[c] = full[c]
            rows = sub.view(np.uint8).reshape(len(o), dt.itemsize)
        file_ofs = o - npre + pos
        if self.size < 2**31:
            file_ofs = file_ofs.astype(np.int32)  # half the memory for the bulk types
        self._parts.setdefault(f.name, []).append((rows, file_ofs))

    def _chunk_ends(self, arr) -> np.ndarray:
        # rebuilt lazily per chunk only when an unframed record shows up (garbage logs)
        offs = index_records(_load_indexer(), arr.tobytes(), len(arr), 0)
        parts = [np.asarray(lst, np.int64) + self.by_id[t].length
                 for t, lst in enumerate(offs) if lst and t in self.by_id]
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    def _times(self, f: Format, arr, first: int, last: int | None) -> None:
        """Track the log's first/last TimeUS from each type's first/last record per chunk."""
        if not f.letters.startswith("Q") or not f.columns or f.columns[0] != "TimeUS":
            return
        raw = arr.data   # int.from_bytes on a memoryview slice: a few times faster than a view
        for o in (first, last):
            if o is None or o + 11 > len(arr):
                continue
            t = int.from_bytes(raw[o + 3:o + 11], "little")
            if t == 0 or t > 10**15:  # zeros and garbage are not times
                continue
            self.start_us = t if self.start_us is None else min(self.start_us, t)
            self.end_us = t if self.end_us is None else max(self.end_us, t)

    def _apply_fmtu(self) -> None:
        """FMTU unit/multiplier characters per type, and the MULT table."""
        self.mult_lookup = dict(DEFAULT_MULTS)
        mult = self.decode("MULT", scale=False)
        if mult is not None and "Id" in mult:
            for i, m in zip(mult["Id"], mult["Mult"]):
                # MULT stores a float in a double: round to 7 digits as pymavlink does
                self.mult_lookup[chr(int(i) & 0xFF)] = float("%.7g" % float(m))
        t = self.decode("FMTU", scale=False)
        self._cache.clear()
        if t is None or "FmtType" not in t:
            return
        for ftype, units, mults in zip(t["FmtType"], t["UnitIds"], t["MultIds"]):
            f = self.by_id.get(int(ftype))
            if f is None:
                continue
            f.units = bytes(units).split(b"\0")[0].decode("ascii", "replace")
            f.mults = bytes(mults).split(b"\0")[0].decode("ascii", "replace")
            if "#" in f.units and f.units.index("#") < len(f.columns):
                f.instance_field = f.columns[f.units.index("#")]

    # -- access ------------------------------------------------------------------------------
    def count(self, name: str) -> int:
        return int(self.counts.get(name, 0))

    def has(self, name: str) -> bool:
        return self.count(name) > 0

    def offsets(self, name: str) -> np.ndarray:
        """File offsets of the decoded (complete, well-framed) records of ``name``."""
        parts = self._parts.get(name)
        if not parts:
            return np.zeros(0, np.int64)
        return np.concatenate([p[1] for p in parts])

    def decode(self, name: str, scale: bool = True, release: bool = False) -> Table | None:
        """All records of ``name`` as a :class:`Table`; ``None`` when the log has none.

        ``release``: free each chunk's raw records as they are copied (see :meth:`take`).
        """
        key = f"{name}:{scale}"
        if key in self._cache:
            return self._cache[key]
        f = self.formats.get(name)
        parts = self._parts.get(name)
        table = None
        if f is not None and parts:
            cols = self.wanted.get(name) if self.wanted is not None else None
            dt = f.subset(cols)
            total = sum(len(p[1]) for p in parts)
            raw = np.empty(total, dtype=dt)
            ofs = np.empty(total, dtype=np.int64)
            flat = raw.view(np.uint8).reshape(total, dt.itemsize)
            k = 0
            for j in range(len(parts)):
                rows, o = parts[j]
                flat[k:k + len(o)] = rows
                ofs[k:k + len(o)] = o
                k += len(o)
                if release:
                    parts[j] = None  # peak memory: the output plus one chunk
                del rows, o
            if release:
                self._parts.pop(name, None)
            if scale:
                columns, scaled = _scale_columns(raw, f, self.mult_lookup)
            else:
                columns, scaled = {c: raw[c] for c in raw.dtype.names if c != "_hdr"}, {}
            table = self._time_ordered(Table(name, columns, f, ofs, scaled))
        self._cache[key] = table
        return table

    def _time_ordered(self, table: Table) -> Table:
        """The records whose TimeUS never goes back, per instance (core ``C``, sensor ``I`` or the
        FMTU instance column): a block written twice, or a second recording after a reboot, is
        dropped and counted (``time_back``).  Equal times stay (PARM rows share one)."""
        t = table.get("TimeUS")
        if t is None or len(t) < 2 or bool(np.all(t[1:] >= t[:-1])):
            return table
        from ..timebase import increasing
        inst = next((c for c in (table.fmt.instance_field, "C", "I") if c and c in table), None)
        keep = np.ones(len(t), dtype=bool)
        groups = [np.arange(len(t))] if inst is None else \
            [np.flatnonzero(table[inst] == v) for v in np.unique(table[inst])]
        for rows in groups:
            keep[rows] = increasing(t[rows].astype(np.int64), strict=False)
        if keep.all():
            return table
        self.time_back[table.name] = (int((~keep).sum()), int(table.offsets[~keep][0]))
        return table.select(keep)

    def take(self, name: str) -> Table | None:
        """:meth:`decode`, then release the raw records (peak memory: each type once)."""
        table = self.decode(name, release=True)
        self._parts.pop(name, None)
        self._cache.pop(f"{name}:True", None)
        self._cache.pop(f"{name}:False", None)
        return table

    def coverage(self) -> tuple[int, int]:
        """(bytes in complete records, bytes left over: garbage, unknown types, a cut tail)."""
        covered = sum(self.count(n) * f.length for n, f in self.formats.items())
        return covered, self.size - covered

    def close(self) -> None:
        self._parts.clear()
        self._cache.clear()


GARBAGE_BLOCK = 4096     # bytes; a block with no header pair is skipped whole
MAX_RECORD = 256         # a record is at most 255 bytes (FMT Length is one byte)


def index_records(build_offsets, raw: bytes | bytearray, n: int, start: int) -> list[list[int]]:
    """pymavlink's ``build_offsets`` over ``raw[:n]`` (record offsets per type), without feeding
    it long stretches of garbage from ``start`` on.

    The indexer steps through garbage one byte at a time and prints a line per byte (~0.6 µs
    each: 5 s for 8 MB of garbage behind a valid head).  No record can start in a block of
    ``GARBAGE_BLOCK`` bytes without the header pair ``A3 95``, nor contain a byte more than 255
    bytes after the last header pair, so such stretches are cut out before indexing and the
    offsets mapped back.  A clean log has a header pair in every block: one ``bytes.find`` per
    block, and the buffer goes to the indexer unchanged.
    """
    def idx(b):
        return build_offsets(b, FMT_ID, FMT_LEN, 3, 4, 0xA3, 0x95)

    skips = []            # [(a, b)]: bytes a..b-1 can hold no record
    pos = start
    while pos < n:
        end = min(pos + GARBAGE_BLOCK, n)
        if raw.find(b"\xa3\x95", pos, min(end + 1, n)) >= 0:
            pos = end
            continue
        run_end = end     # extend the header-free run block by block
        while run_end < n and raw.find(b"\xa3\x95", run_end, min(run_end + GARBAGE_BLOCK + 1, n)) < 0:
            run_end = min(run_end + GARBAGE_BLOCK, n)
        last = raw.rfind(b"\xa3\x95", start, pos + 1)
        a = max(pos, last + MAX_RECORD) if last >= 0 else pos
        if a < run_end and raw[a - 1] == 0xA3:
            a += 1        # no header pair may form across the cut
        if run_end - a >= GARBAGE_BLOCK:
            skips.append((a, run_end))
        pos = run_end
    if not skips:
        return idx(memoryview(raw)[:n])
    # keep [0, a0) + [b0, a1) + ... and map the compacted offsets back to ``buf``
    keep_from = [0] + [b for _, b in skips]
    keep_to = [a for a, _ in skips] + [n]
    compact = b"".join(raw[x:y] for x, y in zip(keep_from, keep_to))
    shift_at = np.cumsum([0] + [y - x for x, y in zip(keep_from, keep_to)])[:-1]   # compacted starts
    shift = np.asarray(keep_from, np.int64) - shift_at
    out = []
    for lst in idx(compact):
        if not lst:
            out.append(lst)
            continue
        o = np.asarray(lst, np.int64)
        out.append((o + shift[np.searchsorted(shift_at, o, side="right") - 1]).tolist())
    return out


def _hash_after(previous, sha, data) -> None:
    """Feed ``data`` to ``sha`` once the thread hashing the previous chunk is done (in order)."""
    if previous is not None:
        previous.join()
    sha.update(data)   # hashlib releases the GIL: this runs beside the indexer


def _bisect(lst, x) -> int:
    import bisect
    return bisect.bisect_left(lst, x)


def _scale_columns(raw: np.ndarray, f: Format, mult_lookup: dict[str, float]):
    """Scaled float64 columns (integer columns that need no scale keep their integer type)."""
    cols: dict[str, np.ndarray] = {}
    scaled: dict[str, float] = {}
    for i, (col, letter) in enumerate(zip(f.columns, f.letters)):
        name = col if col else f"_f{i}"
        if name not in raw.dtype.names:
            continue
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


@contextlib.contextmanager
def silenced_output():
    """fds 1 and 2 (and sys.stdout/stderr) to /dev/null for the block.

    pymavlink prints diagnostics both from Python and from its Cython indexer (C stdio), which
    would otherwise corrupt ``ekf-audit check --json -`` output.
    """
    import sys

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    with open(os.devnull, "wb") as null:
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(null.fileno(), fd)
                except OSError:
                    pass
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                yield
        finally:
            _flush_c_stdio()
            for fd, dup in saved:
                os.dup2(dup, fd)
                os.close(dup)


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):
        import ctypes
        ctypes.CDLL(None).fflush(None)


def text(b) -> str:
    """A DataFlash char array as str (NUL-terminated, undecodable bytes replaced)."""
    if isinstance(b, (bytes, np.bytes_)):
        b = bytes(b).split(b"\0")[0]
        try:
            return b.decode("utf-8")
        except UnicodeDecodeError:
            return b.decode("latin-1")
    return str(b)


__all__ = ["DataFlash", "MissingColumn", "Table", "Format", "text", "silenced_output", "LETTER_SCALE"]
