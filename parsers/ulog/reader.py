"""A lean, fast PX4 ULog reader: only the topics you ask for, as numpy arrays, pyulog-compatible.

``read_ulog_topics(path, topic_names)`` returns a :class:`LeanULog` that mimics the part of
``pyulog.ULog(path, message_name_filter_list=topic_names)`` that the auditor uses (``data_list`` with
``name``/``multi_id``/``msg_id``/``field_data``/``timestamp_idx``/``data``, ``initial_parameters``,
``changed_parameters``, ``msg_info_dict``, ``msg_info_multiple_dict``, ``logged_messages``,
``logged_messages_tagged``, ``dropouts``, ``start_timestamp``, ``last_timestamp``, ``file_corruption``,
``get_dataset``, ``get_default_parameters``).  Field names, field order, dtypes (``bool``/``char`` →
``int8`` as pyulog does), the trailing-``_padding`` rule and the row sets are pyulog's exactly; the test
suite checks this against pyulog on every real log.

File-level properties follow pyulog's *full* parse ``ULog(path)``, whatever the topic filter:
``last_timestamp`` (and so the timestamps of ``changed_parameters`` and ``dropouts``) is the largest
timestamp of any valid data message, and ``file_corruption`` is set by a bad message of any topic.  (pyulog's
filtered parse only looks at the filtered topics for these, so its ``last_timestamp`` can be earlier and a
wrong-size message of an unwanted topic goes unnoticed.)

How it is fast (figures from benchmarks/bench_ulog.py on the shared 2-core VM; CPU time, in-process)
-----------------------------------------------------------------------------------------------------
pyulog reads every message with two ``file.read`` calls and dispatches in Python: ~25-50 MB/s full,
~35-80 MB/s filtered.  Even a bare pure-Python header walk (``size = b[p] | b[p+1] << 8; p += 3 + size``,
no decoding) measured ~0.5 µs/message, ≈ 110 MB/s with PX4's ~60-byte messages: too slow for "the whole
audit 2x faster than pyulog's full parse" once imports and the audit itself are added.  So the walk is
vectorised where the file is regular:

* A data message is ``uint16 size, 'D', uint16 msg_id, payload``, and for a subscribed msg_id the size is
  fixed (``itemsize + 2``).  Per chunk of the file we find, with numpy, every byte position whose type byte
  is ``'D'`` and whose ``(size, msg_id)`` pair matches a known subscription — a "candidate".  Subscriptions
  (``'A'`` messages) can appear anywhere in the data section; when the walk meets one, the candidates of
  the rest of the chunk are re-chosen from the already scanned ``'D'`` positions (a cheap table lookup).
* Candidates are not trusted by themselves (a payload can contain such a byte pattern).  Instead we follow
  the real message chain: ``next = pos + 3 + size``.  Where candidate *i*'s next equals candidate *i+1*
  the chain is verified in one vectorised comparison, so a whole run of consecutive data messages is
  accepted at once; a Python step is taken only at run breaks (another message type, an unknown or
  wrong-size message, a false candidate inside a payload, corruption) — ~200 runs and ~450 Python steps
  for 1.76 M messages in the 100 MB benchmark log.  Every position the chain visits is exactly a position
  pyulog's sequential walk visits, so the row sets are identical by construction; false candidates are
  never reached.
* Rows of the wanted topics are gathered with one numpy fancy index per (chunk, topic) on a stride-1 view
  of the chunk typed as the topic's structured dtype (a contiguous, decoded copy of just those rows),
  appended to a growing bytearray per topic.  Timestamps of all valid data messages are gathered the same
  way (for ``last_timestamp``).
* The file is read in 1 MiB chunks into one reused buffer, so peak memory is the selected topics' data
  plus a few MB, far below the file size.
Result: ~0.3 s CPU for the 100 MB log (~300 MB/s), 4-8x pyulog's full parse.  Considered and rejected
without building them: pointer doubling over a per-byte ``next`` array (8 bytes x file size of memory and
log2(N) passes), and mmap of the whole file (touched file pages count towards RSS, so peak RSS would reach
the file size).  No C extension, numba or compiler: pure Python + numpy.

Non-data messages and everything irregular go through a step-by-step port of pyulog 1.3.0's
``_read_file_data`` (same corruption rules: unknown msg_id or wrong size → row skipped and
``file_corruption``; garbage header → advance one byte and search for the sync magic, and with no sync
magic left step through the garbage byte by byte, as pyulog does, but vectorised; truncated last message
→ dropped; a topic without an 8-byte ``timestamp`` → its first row ends the read).  What it cannot
reproduce faithfully it refuses with :class:`ULogReaderUnsupported` so the caller can fall back to pyulog:
appended data (FLAG_BITS incompat bit 0 with offsets: pyulog 1.3.0 drops every data message after the
first offset, see ``read_data``).  Where pyulog has no sensible answer the reader does its own, and
says so in ``damaged_records``: a subscription repeated unchanged (a block written twice) is ignored; a
msg_id subscribed again for another topic (a second recording after a reboot, or damage) ends the read
there.  An unknown incompat flag, a bad magic or a file
shorter than the header raise :class:`ULogReaderError` (pyulog refuses those too).
"""

from __future__ import annotations

import os
import struct
from typing import Iterable

import numpy as np

from . import MAGIC as HEADER_BYTES

__all__ = ["read_ulog_topics", "LeanULog", "ULogReaderError", "ULogReaderUnsupported"]

SYNC_BYTES = b"\x2F\x73\x13\x20\x25\x0C\xBB\x12"

# type name -> (struct code, size, numpy dtype), exactly as pyulog's ULog._UNPACK_TYPES
_UNPACK_TYPES = {
    "int8_t": ("b", 1, np.int8),
    "uint8_t": ("B", 1, np.uint8),
    "int16_t": ("h", 2, np.int16),
    "uint16_t": ("H", 2, np.uint16),
    "int32_t": ("i", 4, np.int32),
    "uint32_t": ("I", 4, np.uint32),
    "int64_t": ("q", 8, np.int64),
    "uint64_t": ("Q", 8, np.uint64),
    "float": ("f", 4, np.float32),
    "double": ("d", 8, np.float64),
    "bool": ("?", 1, np.int8),
    "char": ("c", 1, np.int8),
}

_T_FORMAT, _T_DATA, _T_INFO, _T_INFO_MULT = ord("F"), ord("D"), ord("I"), ord("M")
_T_PARAM, _T_PARAM_DEF, _T_ADD, _T_SYNC = ord("P"), ord("Q"), ord("A"), ord("S")
_T_DROPOUT, _T_LOG, _T_LOG_TAGGED, _T_FLAGS = ord("O"), ord("L"), ord("C"), ord("B")

_KNOWN_TYPES = np.zeros(256, bool)   # the types pyulog's data-section loop dispatches on
_KNOWN_TYPES[[_T_DATA, _T_INFO, _T_INFO_MULT, _T_PARAM, _T_PARAM_DEF, _T_ADD, _T_SYNC, _T_DROPOUT,
              _T_LOG, _T_LOG_TAGGED]] = True

_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_HDR = struct.Struct("<HB")

CHUNK_SIZE = 1 << 20          # bytes per chunk of the data section (at least 128 KiB > 65535 + 3)
_NO_SUB = np.iinfo(np.int64).max


def _unaligned(arr: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """A read-only view of the uint8 buffer ``arr`` with one ``dtype`` element starting at every byte
    offset (stride 1, so elements overlap and may be unaligned); index it with message offsets."""
    n = len(arr) - dtype.itemsize + 1
    return np.ndarray(shape=(max(n, 0),), dtype=dtype, buffer=arr, strides=(1,))


class ULogReaderError(Exception):
    """The file is not a ULog this reader can open (bad magic, too short, unknown incompat flag)."""


class ULogReaderUnsupported(ULogReaderError):
    """A valid but unusual ULog feature this reader does not reproduce; fall back to pyulog."""


def _parse_string(b) -> str:
    return str(bytes(b), "utf-8", "ignore")


# --------------------------------------------------------------------------- small pyulog-like records

class FieldData:
    __slots__ = ("field_name", "type_str")

    def __init__(self, field_name: str, type_str: str):
        self.field_name = field_name
        self.type_str = type_str

    def __eq__(self, other):
        return (getattr(other, "field_name", None) == self.field_name
                and getattr(other, "type_str", None) == self.type_str)

    def __repr__(self):
        return f"FieldData({self.field_name!r}, {self.type_str!r})"


class MessageLogging:
    __slots__ = ("log_level", "timestamp", "message")

    def __init__(self, log_level: int, timestamp: int, message: str):
        self.log_level, self.timestamp, self.message = log_level, timestamp, message

    def log_level_str(self) -> str:
        return {ord("0"): "EMERGENCY", ord("1"): "ALERT", ord("2"): "CRITICAL", ord("3"): "ERROR",
                ord("4"): "WARNING", ord("5"): "NOTICE", ord("6"): "INFO",
                ord("7"): "DEBUG"}.get(self.log_level, "UNKNOWN")


class MessageLoggingTagged(MessageLogging):
    __slots__ = ("tag",)

    def __init__(self, log_level: int, tag: int, timestamp: int, message: str):
        super().__init__(log_level, timestamp, message)
        self.tag = tag


class MessageDropout:
    __slots__ = ("duration", "timestamp")

    def __init__(self, duration: int, timestamp: int):
        self.duration, self.timestamp = duration, timestamp


class MessageFormat:
    """A FORMAT message: ``name`` and ``fields`` as a list of (type, array_size, name), like pyulog."""

    def __init__(self, data: bytes):
        format_arr = _parse_string(data).split(":")
        self.name = format_arr[0]
        self.fields = []
        for t in format_arr[1].split(";"):
            if len(t) > 0:
                self.fields.append(self._extract_type(t))

    @staticmethod
    def _extract_type(field_str):
        field_str_split = field_str.split(" ")
        type_str = field_str_split[0]
        name_str = field_str_split[1]
        a_pos = type_str.find("[")
        if a_pos == -1:
            return type_str, 0, name_str
        b_pos = type_str.find("]")
        array_size = int(type_str[a_pos + 1:b_pos])
        if array_size < 0 or array_size > 0xFFFF:
            raise ValueError("invalid array size: %d" % array_size)
        return type_str[:a_pos], array_size, name_str


class Data:
    """One topic instance: ``name``, ``multi_id``, ``msg_id``, ``field_data``, ``timestamp_idx`` and
    ``data`` (field name → numpy array, views into one structured array as in pyulog)."""

    def __init__(self, sub: "_Subscription", rows: np.ndarray):
        self.multi_id = sub.multi_id
        self.msg_id = sub.msg_id
        self.name = sub.name
        self.field_data = sub.field_data
        self.timestamp_idx = sub.timestamp_idx
        self.data = {name: rows[name] for name in rows.dtype.names}

    def list_value_changes(self, field_name):
        t = self.data["timestamp"]
        x = self.data[field_name]
        keep = t != 0
        t, x = t[keep], x[keep]
        if len(t) == 0:
            return []
        ret = [(t[0], x[0])]
        idx = np.where(x[:-1] != x[1:])[0] + 1
        ret.extend(zip(t[idx], x[idx]))
        return ret

    def __repr__(self):
        n = len(next(iter(self.data.values()))) if self.data else 0
        return f"<Data {self.name} multi_id={self.multi_id} rows={n}>"


class _Subscription:
    def __init__(self, multi_id: int, msg_id: int, name: str, layout, pos: int):
        self.multi_id, self.msg_id, self.name, self.pos = multi_id, msg_id, name, pos
        self.field_data, self.timestamp_idx, self.dtype, self.timestamp_offset = layout
        self.itemsize = self.dtype.itemsize
        self.buffer = bytearray()     # the selected rows, appended chunk by chunk


def _flatten(formats: dict, name: str):
    """pyulog's _MessageAddLogged._parse_format: flattened fields (nested types as 'a.b', arrays as
    'x[0]', arrays of nested as 'x[0].y'), trailing _padding fields removed.  KeyError if a type is
    missing."""
    fields: list[FieldData] = []
    ts_idx = [-1]

    def nested(prefix, type_name):
        for type_name_fmt, array_size, field_name in formats[type_name].fields:
            if type_name_fmt in _UNPACK_TYPES:
                if array_size > 0:
                    for i in range(array_size):
                        fields.append(FieldData(prefix + field_name + "[" + str(i) + "]", type_name_fmt))
                else:
                    fields.append(FieldData(prefix + field_name, type_name_fmt))
                if prefix + field_name == "timestamp":
                    ts_idx[0] = len(fields) - 1
            elif array_size > 0:
                for i in range(array_size):
                    nested(prefix + field_name + "[" + str(i) + "].", type_name_fmt)
            else:
                nested(prefix + field_name + ".", type_name_fmt)

    nested("", name)
    while fields and fields[-1].field_name.startswith("_padding"):
        fields.pop()
    ts_off = 0
    for f in fields:
        if f.field_name == "timestamp":
            break
        ts_off += _UNPACK_TYPES[f.type_str][1]
    dtype = np.dtype([(f.field_name, _UNPACK_TYPES[f.type_str][2]) for f in fields]).newbyteorder("<")
    return fields, ts_idx[0], dtype, ts_off


# --------------------------------------------------------------------------- the result object

class LeanULog:
    """The pyulog ``ULog`` subset the auditor uses.  Built by :func:`read_ulog_topics`."""

    def __init__(self):
        self.file_version = 0
        self.start_timestamp = 0
        self.last_timestamp = 0
        self.msg_info_dict: dict = {}
        self.msg_info_dict_types: dict = {}
        self.msg_info_multiple_dict: dict = {}
        self.msg_info_multiple_dict_types: dict = {}
        self.initial_parameters: dict = {}
        self._default_parameters: dict = {}
        self.changed_parameters: list = []
        self.message_formats: dict = {}
        self.logged_messages: list = []
        self.logged_messages_tagged: dict = {}
        self.dropouts: list = []
        self.data_list: list[Data] = []
        self.file_corruption = False
        self.compat_flags = [0] * 8
        self.incompat_flags = [0] * 8
        self.appended_offsets: list = []
        self.sync_count = 0
        self.missing_message_ids: set = set()   # msg_ids of data messages without a subscription
        self.damaged_records: list = []         # (byte offset, message type, problem), first 100
        self.n_damaged = 0
        self.stats: dict = {}                   # walk statistics (runs, python steps, rows)

    def damaged(self, offset: int, typ, problem: str, count: int = 1) -> None:
        """Count ``count`` records that could not be decoded (skipped); keep the first 100 details."""
        self.n_damaged += count
        if len(self.damaged_records) < 100:
            kind = chr(typ) if isinstance(typ, int) and 32 <= typ < 127 else typ
            self.damaged_records.append((int(offset), kind, problem))

    @property
    def has_data_appended(self):
        return self.incompat_flags[0] & 0x1

    @property
    def has_default_parameters(self):
        return self.compat_flags[0] & 0x1

    def get_default_parameters(self, default_type):
        return self._default_parameters.get(default_type, {})

    def get_dataset(self, name, multi_instance=0):
        return [d for d in self.data_list if d.name == name and d.multi_id == multi_instance][0]

    def get_version_info(self, key_name="ver_sw_release"):
        if key_name in self.msg_info_dict:
            val = self.msg_info_dict[key_name]
            return ((val >> 24) & 0xff, (val >> 16) & 0xff, (val >> 8) & 0xff, val & 0xff)
        return None


# --------------------------------------------------------------------------- parsing helpers

def _info(data: bytes, is_multiple: bool = False):
    """pyulog's _MessageInfo; returns (type, key, value[, is_continued])."""
    cont = 0
    if is_multiple:
        cont, = struct.unpack("<B", data[0:1])
        data = data[1:]
    key_len, = struct.unpack("<B", data[0:1])
    type_key = _parse_string(data[1:1 + key_len]).split(" ")
    typ, key = type_key[0], type_key[1]
    raw = data[1 + key_len:]
    if typ.startswith("char["):
        value = _parse_string(raw)
    elif typ in _UNPACK_TYPES:
        value, = struct.unpack("<" + _UNPACK_TYPES[typ][0], raw)
    else:
        value = bytes(raw)
    return typ, key, value, cont


class _Reader:
    def __init__(self, path: str, topic_names, chunk_size: int):
        self.path = path
        self.want = None if topic_names is None else set(topic_names)
        self.chunk_size = max(int(chunk_size), 1 << 17)
        self.u = LeanULog()
        self.subs: dict[int, _Subscription] = {}
        # per msg_id lookup tables (index = msg_id)
        self.exp_size = np.full(65536, -1, np.int32)      # candidate test: header size of a known sub
        self.sub_size = np.full(65536, -1, np.int32)      # true subscription: itemsize + 2
        self.sub_pos = np.full(65536, _NO_SUB, np.int64)  # file offset of the 'A' message
        self.ts_off = np.zeros(65536, np.int32)
        self.wanted_id = np.zeros(65536, bool)
        self.stopper = np.zeros(65536, bool)              # subscriptions without an 8-byte timestamp
        self.n_stoppers = 0
        self._layouts: dict = {}
        self.has_sync = True
        self._buf = self._mask = None
        self.running_max = 0
        self.n_runs = self.n_steps = self.n_candidates = 0

    # ---------------------------------------------------------------- header + definitions (file reads)
    def read_header_and_definitions(self, fh):
        u = self.u
        head = fh.read(16)
        if len(head) != 16:
            raise ULogReaderError(f"file of {len(head)} bytes is shorter than the 16-byte ULog header")
        if head[:7] != HEADER_BYTES:
            raise ULogReaderError("no ULog magic at byte 0")
        u.file_version = head[7]
        u.start_timestamp, = _U64.unpack(head[8:])
        u.last_timestamp = u.start_timestamp
        self.running_max = u.start_timestamp
        stepping = False      # inside a run of garbage headers (counted once)
        while True:
            start = fh.tell()
            hdr = fh.read(3)
            if len(hdr) < 3:
                if hdr:
                    u.file_corruption = True    # pyulog: struct.error on the short header
                    u.damaged(start, None, "file ends inside a message header")
                break
            try:
                size, typ = _HDR.unpack(hdr)
                data = fh.read(size)
                if self._info_or_default(typ, data):
                    pass
                elif typ == _T_FORMAT:
                    mf = MessageFormat(data)
                    u.message_formats[mf.name] = mf
                elif typ == _T_PARAM:
                    _, k, v, _ = _info(data)
                    u.initial_parameters[k] = v
                elif typ in (_T_ADD, _T_LOG, _T_LOG_TAGGED):
                    fh.seek(start)
                    break
                elif typ == _T_FLAGS:
                    compat = list(struct.unpack("<8B", data[0:8]))
                    incompat = list(struct.unpack("<8B", data[8:16]))
                    offs = list(struct.unpack("<3Q", data[16:40]))
                    while offs and offs[-1] == 0:
                        offs.pop()
                    u.compat_flags, u.incompat_flags, u.appended_offsets = compat, incompat, offs
                    if u.incompat_flags[0] & ~1 or any(u.incompat_flags[1:]):
                        raise ULogReaderError(f"unknown incompatible flag set in the flag bits message at byte "
                                              f"{start}: cannot parse the log")
                else:
                    if typ == 0 or size == 0 or size > 10000:
                        # garbage header: step one byte (pyulog's relative seek(-2 - size) goes
                        # back before the header after a short read at the end: an endless loop)
                        u.file_corruption = True
                        if not stepping:
                            u.damaged(start, typ, f"message of type {typ} and size {size}: garbage "
                                                  "header, searched byte by byte")
                        stepping = True
                        fh.seek(start + 1)
                        continue
            except ULogReaderError:
                raise
            except (IndexError, ValueError, KeyError, OverflowError, struct.error) as exc:
                u.file_corruption = True
                u.damaged(start, typ, f"{type(exc).__name__}: {exc}")
            stepping = False
        return fh.tell()

    def _info_or_default(self, typ, data) -> bool:
        """INFO, INFO_MULTIPLE and PARAMETER_DEFAULT, handled alike in both sections."""
        if typ == _T_INFO:
            t, k, v, _ = _info(data)
            self.u.msg_info_dict[k] = v
            self.u.msg_info_dict_types[k] = t
        elif typ == _T_INFO_MULT:
            self._info_multiple(data)
        elif typ == _T_PARAM_DEF:
            self._param_default(data)
        else:
            return False
        return True

    def _info_multiple(self, data):
        u = self.u
        t, k, v, cont = _info(data, True)
        if k in u.msg_info_multiple_dict:
            if cont:
                u.msg_info_multiple_dict[k][-1].append(v)
            else:
                u.msg_info_multiple_dict[k].append([v])
        else:
            u.msg_info_multiple_dict[k] = [[v]]
            u.msg_info_multiple_dict_types[k] = t

    def _param_default(self, data):
        default_types, = struct.unpack("<B", data[0:1])
        _, k, v, _ = _info(data[1:])
        while default_types:
            def_type = default_types & (~default_types + 1)
            default_types ^= def_type
            def_type -= 1
            self.u._default_parameters.setdefault(def_type, {})[k] = v

    def _layout(self, name):
        lay = self._layouts.get(name)
        if lay is None:
            lay = self._layouts[name] = _flatten(self.u.message_formats, name)
        return lay

    # ---------------------------------------------------------------- sync search (rare path)
    def _find_sync_to_eof(self, fh, start: int):
        """Offset just after the first SYNC_BYTES at or after ``start`` (pyulog _find_sync()), or None."""
        pos = start
        fh.seek(pos)
        tail = b""
        base = pos
        while True:
            blk = fh.read(1 << 20)
            if not blk:
                return None
            buf = tail + blk
            i = buf.find(SYNC_BYTES)
            if i >= 0:
                return base + i + len(SYNC_BYTES)
            keep = len(SYNC_BYTES) - 1
            tail = buf[-keep:]
            base = base + len(buf) - len(tail)

    # ---------------------------------------------------------------- the data section
    def read_data(self, fh, data_start: int, file_size: int):
        u = self.u
        if u.has_data_appended and u.appended_offsets:
            # pyulog 1.3.0 reads up to each offset, then empties its subscription table, so every data
            # message after the first offset is dropped as "no subscription" (and flagged as corruption).
            # We neither copy that nor silently differ from it: the caller falls back to pyulog.
            raise ULogReaderUnsupported(
                f"ULog with appended data (offsets {u.appended_offsets}): use pyulog")
        self._walk(fh, data_start, file_size)

    def _walk(self, fh, pos: int, limit: int):
        """Walk messages from ``pos``; a message is accepted only if it ends at or before ``limit``."""
        if self._buf is None:
            # one buffer (and one mask) for every chunk: no fresh 8 MB allocations, which glibc would
            # keep in the heap after they are freed (RSS)
            self._buf = memoryview(bytearray(self.chunk_size))
            self._mask = np.empty(self.chunk_size, bool)
        while pos + 3 <= limit:
            ce = min(pos + self.chunk_size, limit)
            fh.seek(pos)
            got = 0
            while got < ce - pos:
                k = fh.readinto(self._buf[got:ce - pos])
                if not k:
                    break
                got += k
            ce = pos + got
            res = self._walk_chunk(fh, self._buf[:got], pos, ce, limit)
            if res is None:
                return
            if res <= pos:
                raise ULogReaderError("internal error: walk did not advance")  # never expected
            pos = res

    def _scan_data_headers(self, arr: np.ndarray, n: int):
        """Every offset of the chunk whose type byte is 'D' and whose message would end inside the
        chunk, with the header's size and msg_id (most are payload bytes, not headers)."""
        if n < 5:
            e = np.zeros(0, np.int64)
            return e, e, e
        mask = np.equal(arr[2:n - 2], _T_DATA, out=self._mask[:n - 4])
        h = np.flatnonzero(mask)
        size = arr[h].astype(np.int64)
        size |= arr[h + 1].astype(np.int64) << 8
        mid = arr[h + 3].astype(np.int64)
        mid |= arr[h + 4].astype(np.int64) << 8
        inside = h + 3 + size <= n
        return h[inside], size[inside], mid[inside]

    def _skip_garbage(self, arr: np.ndarray, q: int, n: int) -> int:
        """First offset >= q whose header pyulog would not just step over by one byte (an unknown type
        with type 0, size 0 or size > 10000 that fits in the chunk), when no sync magic is left."""
        step = 4096
        start = q
        while q + 3 <= n:
            e = min(n - 2, q + step)
            t = arr[q + 2:e + 2]
            size = arr[q:e].astype(np.int64) | (arr[q + 1:e + 1].astype(np.int64) << 8)
            garbage = (~_KNOWN_TYPES[t] & ((t == 0) | (size == 0) | (size > 10000))
                       & (np.arange(q + 3, e + 3) + size <= n))
            bad = np.flatnonzero(~garbage)
            if len(bad):
                q += int(bad[0])
                break
            q = e
            step *= 2
        self.n_steps += q - start
        return q

    def _walk_chunk(self, fh, buf: memoryview, base: int, ce: int, limit: int):
        """Walk the chunk ``buf`` = file[base:ce].  Returns the absolute offset to continue from (start
        of a message that does not fit in this chunk), or None to stop reading this section."""
        u = self.u
        n = len(buf)
        arr = np.frombuffer(buf, np.uint8)
        h, hsize, hmid = self._scan_data_headers(arr, n)
        ok = self.exp_size[hmid] == hsize            # candidates: (size, msg_id) of a subscription
        cand, cmid = h[ok], hmid[ok]
        cnext = cand + 3 + hsize[ok]
        cand_l = None
        run_ends = None
        dirty = False
        runs_j: list[int] = []
        runs_k: list[int] = []
        slow_d: list[int] = []
        events: list = []      # (rel pos, kind, payload) for P changes / dropouts needing last_timestamp
        p = 0
        stop = False
        at_limit = ce >= limit
        while True:
            if p + 3 > n:
                if at_limit:
                    stop = True
                break
            size = buf[p] | (buf[p + 1] << 8)
            typ = buf[p + 2]
            if p + 3 + size > n:
                if at_limit:
                    stop = True       # truncated (EOF) or crosses the read_until offset
                break
            if typ == _T_DATA:
                if dirty:
                    # new subscriptions since the candidates were chosen: choose again from p on
                    i0 = int(np.searchsorted(h, p))
                    keep = int(np.searchsorted(cand, p))
                    ok = self.exp_size[hmid[i0:]] == hsize[i0:]
                    c2 = h[i0:][ok]
                    cnext = np.concatenate([cnext[:keep], c2 + 3 + hsize[i0:][ok]])
                    cmid = np.concatenate([cmid[:keep], hmid[i0:][ok]])
                    cand = np.concatenate([cand[:keep], c2])
                    cand_l = None
                    dirty = False
                if cand_l is None:
                    links = cnext[:-1] != cand[1:]
                    brk = np.flatnonzero(links)
                    run_ends = np.append(brk, len(cand) - 1)
                    cand_l = True
                j = int(np.searchsorted(cand, p))
                if j < len(cand) and cand[j] == p:
                    k = int(run_ends[np.searchsorted(run_ends, j)])
                    if self.n_stoppers:
                        hit = np.flatnonzero(self.stopper[cmid[j:k + 1]])
                        if len(hit):
                            # pyulog keeps this row, then fails to unpack its timestamp (struct.error)
                            # and stops reading the file
                            runs_j.append(j)
                            runs_k.append(j + int(hit[0]))
                            stop = True
                            break
                    runs_j.append(j)
                    runs_k.append(k)
                    self.n_runs += 1
                    p = int(cnext[k])
                    continue
                # a data message that is not a candidate: wrong size / unknown id / size < 2
                self.n_steps += 1
                if size < 2:
                    stop = True       # pyulog: struct.error on the msg_id -> stops reading the file
                    break
                slow_d.append(p)
                p += 3 + size
                continue
            # ---- any other message type: pyulog's logic, step by step
            self.n_steps += 1
            data = buf[p + 3:p + 3 + size]
            nextp = p + 3 + size
            try:
                if self._info_or_default(typ, data):
                    pass
                elif typ == _T_PARAM:
                    _, k_, v, _ = _info(data)
                    events.append((p, "P", (k_, v)))
                elif typ == _T_ADD:
                    multi_id, = struct.unpack("<B", data[0:1])
                    msg_id, = _U16.unpack(data[1:3])
                    name = _parse_string(data[3:])
                    lay = self._layout(name)        # KeyError -> corruption, like pyulog
                    old = self.subs.get(msg_id)
                    if old is not None and (old.name, old.multi_id) == (name, multi_id):
                        # the same subscription again (a block written twice): nothing changes
                        p = nextp
                        continue
                    if old is not None:
                        # msg_id re-used for another topic: a second recording (a reboot) or
                        # damage; its data cannot be told from the first one's, so reading ends
                        u.damaged(base + p, typ, f"msg_id {msg_id} subscribed again as {name!r} (it was "
                                                 f"{old.name!r}): a second recording? the rest of the file "
                                                 "is not read")
                        stop = True
                        break
                    sub = _Subscription(multi_id, msg_id, name, lay, base + p)
                    if sub.timestamp_offset + 8 > sub.itemsize:
                        # no 8 bytes of 'timestamp' in the message: its first row ends pyulog's read
                        self.stopper[msg_id] = True
                        self.n_stoppers += 1
                    self.subs[msg_id] = sub
                    self.sub_size[msg_id] = sub.itemsize + 2
                    self.sub_pos[msg_id] = base + p
                    self.ts_off[msg_id] = sub.timestamp_offset
                    if self.want is None or name in self.want:
                        self.wanted_id[msg_id] = True
                    if self.exp_size[msg_id] != sub.itemsize + 2:
                        self.exp_size[msg_id] = sub.itemsize + 2
                        dirty = True
                elif typ == _T_LOG:
                    lvl, = struct.unpack("<B", data[0:1])
                    ts, = _U64.unpack(data[1:9])
                    u.logged_messages.append(MessageLogging(lvl, ts, _parse_string(data[9:])))
                elif typ == _T_LOG_TAGGED:
                    lvl, = struct.unpack("<B", data[0:1])
                    tag, = _U16.unpack(data[1:3])
                    ts, = _U64.unpack(data[3:11])
                    u.logged_messages_tagged.setdefault(tag, []).append(
                        MessageLoggingTagged(lvl, tag, ts, _parse_string(data[11:])))
                elif typ == _T_DROPOUT:
                    dur, = _U16.unpack(data)
                    events.append((p, "O", dur))
                elif typ == _T_SYNC:
                    u.sync_count += 1
                else:
                    if bytes(buf[p:p + len(HEADER_BYTES)]) == HEADER_BYTES:
                        # another ULog file starts here (two recordings in one file, a reboot)
                        u.damaged(base + p, None, "a second ULog recording starts here; the rest of "
                                                  "the file is not read")
                        stop = True
                        break
                    if typ == 0 or size == 0 or size > 10000:
                        # garbage header: advance a single byte, then look for the sync magic
                        u.file_corruption = True
                        nextp = p + 1
                        if self.has_sync:
                            s = self._find_sync_to_eof(fh, base + nextp)
                            if s is None:
                                self.has_sync = False
                            else:
                                nextp = s - base
                        if not self.has_sync:
                            # pyulog now advances one byte per garbage header (~1 µs each in Python);
                            # skip the whole garbage stretch at once
                            nextp = self._skip_garbage(arr, nextp, n)
                    elif self.has_sync:
                        # unknown type, plausible size: look for the sync magic inside the payload
                        i = bytes(data).find(SYNC_BYTES)
                        if i >= 0:
                            u.file_corruption = True
                            nextp = p + 3 + i + len(SYNC_BYTES)
            except ULogReaderError:
                raise
            except struct.error as exc:
                u.damaged(base + p, typ, f"struct.error: {exc}; the rest of the file is not read")
                stop = True           # pyulog: struct.error ends the data section
                break
            except (IndexError, KeyError, ValueError, OverflowError) as exc:
                u.file_corruption = True
                u.damaged(base + p, typ, f"{type(exc).__name__}: {exc}")
            p = nextp
            if p >= n:
                # may have jumped beyond this chunk (sync search)
                break

        self._finish_chunk(arr, base, cand, cnext, cmid, runs_j, runs_k, slow_d, events)
        if stop:
            return None
        return base + p

    def _finish_chunk(self, arr, base, cand, cnext, cmid, runs_j, runs_k, slow_d, events):
        u = self.u
        # the data messages the chain visited (relative offsets, file order), with size and msg_id
        if runs_j:
            mark = np.zeros(len(cand) + 1, np.int32)
            np.add.at(mark, np.asarray(runs_j), 1)
            np.add.at(mark, np.asarray(runs_k) + 1, -1)
            sel = np.cumsum(mark[:-1]) > 0
            pos, mids = cand[sel], cmid[sel]
            sizes = cnext[sel] - pos - 3
        else:
            pos = mids = sizes = np.zeros(0, np.int64)
        if slow_d:
            sp = np.asarray(slow_d, np.int64)
            ssize = arr[sp].astype(np.int64) | (arr[sp + 1].astype(np.int64) << 8)
            smid = arr[sp + 3].astype(np.int64) | (arr[sp + 4].astype(np.int64) << 8)
            order = np.argsort(np.concatenate([pos, sp]), kind="stable")
            pos = np.concatenate([pos, sp])[order]
            mids = np.concatenate([mids, smid])[order]
            sizes = np.concatenate([sizes, ssize])[order]
        self.n_candidates += len(pos)
        if len(pos) == 0 and not events:
            return
        has_sub = self.sub_pos[mids] < pos + base
        valid = has_sub & (self.sub_size[mids] == sizes)
        if not valid.all():
            u.file_corruption = True
            u.missing_message_ids.update(np.unique(mids[~has_sub]).tolist())
            bad = np.flatnonzero(~valid)
            i = int(bad[0])
            why = "no subscription" if not has_sub[i] else "a size that is not its topic's"
            u.damaged(base + int(pos[i]), _T_DATA, f"data message of msg_id {int(mids[i])} with {why}",
                      count=len(bad))
        vpos = pos[valid]
        vmid = mids[valid]
        # timestamps of all valid data messages -> last_timestamp (pyulog full-parse semantics)
        tpos, tmid = vpos, vmid
        if self.n_stoppers:
            has_ts = ~self.stopper[vmid]
            tpos, tmid = vpos[has_ts], vmid[has_ts]
        if len(tpos):
            toff = tpos + 5 + self.ts_off[tmid]
            ts = _unaligned(arr, np.dtype("<u8"))[toff]
            cm = np.maximum.accumulate(ts)
            if int(cm[-1]) > self.running_max:
                new_max = int(cm[-1])
            else:
                new_max = self.running_max
        else:
            cm = None
            new_max = self.running_max
        for p, kind, payload in events:
            lt = self.running_max
            if cm is not None:
                i = int(np.searchsorted(tpos, p))
                if i > 0 and int(cm[i - 1]) > lt:
                    lt = int(cm[i - 1])
            if kind == "P":
                u.changed_parameters.append((lt, payload[0], payload[1]))
            else:
                u.dropouts.append(MessageDropout(payload, lt))
        self.running_max = new_max
        # gather the rows of the wanted topics
        sel = self.wanted_id[vmid]
        if sel.any():
            wpos, wmid = vpos[sel], vmid[sel]
            for m in np.flatnonzero(np.bincount(wmid)).tolist():  # np.unique imports numpy.ma (16 ms)
                sub = self.subs[m]
                # one fancy index on a stride-1 view typed as the topic's structured dtype: a contiguous
                # copy of exactly the rows, already decoded
                rows = _unaligned(arr, sub.dtype)[wpos[wmid == m] + 5]
                sub.buffer += memoryview(rows.view(np.uint8))   # grows in place, like pyulog's

    def result(self) -> LeanULog:
        u = self.u
        u.last_timestamp = self.running_max
        for sub in self.subs.values():
            if sub.buffer:
                u.data_list.append(Data(sub, np.frombuffer(sub.buffer, sub.dtype)))
                sub.buffer = None
        u.data_list.sort(key=lambda d: (d.name, d.multi_id))
        u.stats = {"runs": self.n_runs, "python_steps": self.n_steps, "data_messages": self.n_candidates}
        return u


def read_ulog_topics(path, topic_names: Iterable[str] | None, *, chunk_size: int = CHUNK_SIZE) -> LeanULog:
    """Read the topics ``topic_names`` (``None``: all topics) of the ULog at ``path``.

    Drop-in for ``pyulog.ULog(path, message_name_filter_list=list(topic_names))`` for the attributes listed
    in the module docstring.  Raises :class:`ULogReaderError` for a file that is not a ULog (or an
    unknown incompat flag) and :class:`ULogReaderUnsupported` for a feature it does not reproduce;
    pyulog can be tried for both.  Never prints.
    """
    path = os.fspath(path)
    r = _Reader(path, None if topic_names is None else list(topic_names), chunk_size)
    with open(path, "rb") as fh:
        file_size = os.fstat(fh.fileno()).st_size
        data_start = r.read_header_and_definitions(fh)
        r.read_data(fh, data_start, file_size)
    return r.result()
