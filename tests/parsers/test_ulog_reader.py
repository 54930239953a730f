"""parsers.ulog.reader (the lean numpy ULog reader) must give pyulog's values exactly.

Real logs: tests/conftest.py's REAL_LOGS.  Data of the selected topics is
compared field by field with pyulog (names, order, dtypes, values incl. NaN, row counts, multi_ids);
file-level properties (parameters, info, logged messages, dropouts, start/last timestamp, corruption flag)
are compared with pyulog's full parse ``ULog(path)``, which is what the lean reader reproduces for them
whatever the topic filter.  Corrupted and truncated variants are compared with pyulog too.
"""

from __future__ import annotations

import contextlib
import functools
import io
import random
from pathlib import Path

import numpy as np
import pyulog
import pytest

from conftest import REAL_LOGS, ulog_messages
from parsers.ulog.reader import LeanULog, ULogReaderError, ULogReaderUnsupported, read_ulog_topics

ULOGS = sorted(REAL_LOGS.glob("*.ulg")) if REAL_LOGS.is_dir() else []
needs_logs = pytest.mark.skipif(
    not ULOGS, reason=f"no real .ulg logs in {REAL_LOGS} (set EKF_AUDITOR_REAL_LOGS to a folder of .ulg files)")

FIXED_TOPICS = ["ekf2_innovations", "vehicle_land_detected", "vehicle_local_position",
                "vehicle_angular_velocity", "vehicle_local_position_groundtruth",
                "estimator_selector_status"]


def _log_id(p: Path) -> str:
    return p.name


@functools.lru_cache(maxsize=None)
def _pyulog_full(path: str):
    with contextlib.redirect_stdout(io.StringIO()):   # pyulog prints warnings on corrupt files
        return pyulog.ULog(path)


def _topics_of(path: str) -> list[str]:
    """estimator_* topics present in the log's formats, plus the fixed list."""
    names = _pyulog_full(path).message_formats
    return sorted({n for n in names if n.startswith("estimator_")} | set(FIXED_TOPICS))


def _by_key(data_list, topics=None):
    return {(d.name, d.multi_id): d for d in data_list if topics is None or d.name in topics}


def assert_same_data(ref_list, lean_list, topics=None):
    ref, lean = _by_key(ref_list, topics), _by_key(lean_list, topics)
    assert sorted(lean) == sorted(ref), "topic instances (name, multi_id) differ"
    for key, r in ref.items():
        d = lean[key]
        assert d.msg_id == r.msg_id, key
        assert d.timestamp_idx == r.timestamp_idx, key
        assert [(f.field_name, f.type_str) for f in d.field_data] == \
               [(f.field_name, f.type_str) for f in r.field_data], key
        assert list(d.data) == list(r.data), f"{key}: field names/order differ"
        for name, ra in r.data.items():
            la = d.data[name]
            assert la.dtype == ra.dtype, f"{key}.{name}: dtype {la.dtype} != {ra.dtype}"
            assert len(la) == len(ra), f"{key}.{name}: {len(la)} rows != {len(ra)}"
            assert np.array_equal(la, ra, equal_nan=la.dtype.kind == "f"), f"{key}.{name}: values differ"


def assert_same_file_level(ref, lean: LeanULog):
    assert lean.start_timestamp == ref.start_timestamp
    assert lean.last_timestamp == ref.last_timestamp
    assert lean.file_corruption == ref.file_corruption
    assert lean.initial_parameters == ref.initial_parameters
    for k, v in ref.initial_parameters.items():
        assert type(lean.initial_parameters[k]) is type(v), k
    assert lean.changed_parameters == ref.changed_parameters
    assert lean.msg_info_dict == ref.msg_info_dict
    assert lean.msg_info_multiple_dict == ref.msg_info_multiple_dict
    assert lean.get_default_parameters(0) == ref.get_default_parameters(0)
    assert lean.get_default_parameters(1) == ref.get_default_parameters(1)
    assert [(m.timestamp, m.log_level, m.message) for m in lean.logged_messages] == \
           [(m.timestamp, m.log_level, m.message) for m in ref.logged_messages]
    assert {t: [(m.timestamp, m.log_level, m.message) for m in v]
            for t, v in lean.logged_messages_tagged.items()} == \
           {t: [(m.timestamp, m.log_level, m.message) for m in v]
            for t, v in ref.logged_messages_tagged.items()}
    assert [(d.timestamp, d.duration) for d in lean.dropouts] == \
           [(d.timestamp, d.duration) for d in ref.dropouts]


@needs_logs
@pytest.mark.parametrize("path", ULOGS, ids=_log_id)
def test_estimator_topics_match_pyulog(path):
    topics = _topics_of(str(path))
    lean = read_ulog_topics(path, topics)
    ref = _pyulog_full(str(path))
    assert {d.name for d in lean.data_list} <= set(topics)
    assert_same_data(ref.data_list, lean.data_list, set(topics))
    assert_same_file_level(ref, lean)
    assert any(d.name.startswith(("estimator_", "ekf2_")) for d in lean.data_list)


@needs_logs
@pytest.mark.parametrize("path", ULOGS, ids=_log_id)
def test_all_topics_match_pyulog_full_parse(path):
    lean = read_ulog_topics(path, None)
    assert_same_data(_pyulog_full(str(path)).data_list, lean.data_list)
    assert [(d.name, d.multi_id) for d in lean.data_list] == \
           [(d.name, d.multi_id) for d in _pyulog_full(str(path)).data_list]   # pyulog's order


@needs_logs
def test_filtered_pyulog_is_the_same_data():
    """The drop-in claim: same data as pyulog's *filtered* parse with the same list."""
    path = str(next((p for p in ULOGS if "ekf_failure" in p.name), ULOGS[0]))
    topics = _topics_of(path)
    with contextlib.redirect_stdout(io.StringIO()):
        ref = pyulog.ULog(path, message_name_filter_list=topics)
    lean = read_ulog_topics(path, topics)
    assert_same_data(ref.data_list, lean.data_list)
    assert lean.initial_parameters == ref.initial_parameters
    # pyulog's filtered parse only takes last_timestamp from the filtered topics; ours is the full parse's
    assert lean.last_timestamp >= ref.last_timestamp


@needs_logs
@pytest.mark.parametrize("path", [p for p in ULOGS if "corrupt" in p.name], ids=_log_id)
def test_corrupted_real_logs(path):
    """The two px4-ulog-rs fixtures: no crash, corruption flagged, exactly pyulog's rows.

    * corrupt_unregistered_msg_id: data messages with msg_id 32812, which no ADD_LOGGED_MSG announced;
      pyulog skips each by its header size and flags corruption, and so do we (``missing_message_ids``).
    * corrupt_actuator_armed_wrong_size: the walk loses message alignment part-way; pyulog then steps one
      byte at a time through garbage headers (there is no sync magic left to jump to) and picks up
      whatever parses as a message.  We reproduce that walk exactly (vectorised over garbage stretches, so
      ~20x faster than pyulog here); about half of the estimator rows are lost, identically in both.
    """
    lean = read_ulog_topics(path, _topics_of(str(path)))
    ref = _pyulog_full(str(path))
    assert lean.file_corruption and ref.file_corruption
    assert_same_data(ref.data_list, lean.data_list, set(_topics_of(str(path))))
    assert_same_file_level(ref, lean)
    if "unregistered" in path.name:
        assert 32812 in lean.missing_message_ids


@needs_logs
def test_small_chunks_give_identical_results():
    """Chunk boundaries (messages straddling them, runs cut by them) change nothing."""
    for path in ULOGS:
        a = read_ulog_topics(path, None)
        b = read_ulog_topics(path, None, chunk_size=1 << 17)
        assert_same_data(a.data_list, b.data_list)
        assert b.changed_parameters == a.changed_parameters
        assert b.last_timestamp == a.last_timestamp
        assert b.file_corruption == a.file_corruption


def _mutations(raw: bytes, seed: int, n: int):
    rng = random.Random(seed)
    for i in range(n):
        b = bytearray(raw)
        kind = ("truncate", "flip", "burst", "zeros", "truncate_definitions")[i % 5]
        if kind == "truncate":
            b = b[:rng.randrange(len(b) // 10, len(b))]
        elif kind == "truncate_definitions":
            b = b[:rng.randrange(16, 20000)]
        elif kind == "flip":
            for _ in range(rng.randrange(1, 20)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif kind == "burst":
            at, length = rng.randrange(len(b)), rng.randrange(1, 3000)
            b[at:at + length] = bytes(rng.randrange(256) for _ in range(length))
        else:
            at, length = rng.randrange(len(b)), rng.randrange(1, 3000)
            b[at:at + length] = bytes(length)
        yield kind, bytes(b)


@needs_logs
def test_mutated_logs_match_pyulog(tmp_path):
    """Truncations and random corruption: both readers agree on everything (or both refuse the file)."""
    src = next((p for p in ULOGS if "ekf_failure" in p.name), ULOGS[0])
    out = tmp_path / "mutated.ulg"
    for i, (kind, blob) in enumerate(_mutations(src.read_bytes(), seed=20261212, n=15)):
        out.write_bytes(blob)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                ref = pyulog.ULog(str(out))
        except Exception:
            with pytest.raises(ULogReaderError):
                read_ulog_topics(out, None)
            continue
        lean = read_ulog_topics(out, None)
        try:
            assert_same_data(ref.data_list, lean.data_list)
            assert_same_file_level(ref, lean)
        except AssertionError as exc:
            raise AssertionError(f"mutation #{i} ({kind}): {exc}") from exc


def _compare_with_pyulog(path):
    with contextlib.redirect_stdout(io.StringIO()):
        ref = pyulog.ULog(str(path))
    lean = read_ulog_topics(path, None)
    assert_same_data(ref.data_list, lean.data_list)
    assert_same_file_level(ref, lean)
    return ref, lean


@needs_logs
def test_fake_headers_inside_payloads(tmp_path):
    """Payload bytes that look exactly like a valid data-message header (right 'D', msg_id and size) are
    found as candidates by the vectorised scan but must never be taken as messages."""
    src = next((p for p in ULOGS if "ekf_failure" in p.name), ULOGS[0])
    raw = bytearray(src.read_bytes())
    msgs = ulog_messages(bytes(raw))
    data = [(p, s) for p, t, s in msgs if t == ord("D")]
    # a real (size, 'D', msg_id) header to copy, of a message smaller than the ones we plant it in
    small = min(data, key=lambda ps: ps[1])
    fake = bytes(raw[small[0]:small[0] + 5])
    planted = 0
    for p, s in data[::50]:
        if s >= small[1] + 3 + 8:
            raw[p + 5 + 3:p + 5 + 8] = fake       # inside the payload, after the timestamp's first bytes
            planted += 1
    assert planted > 100
    out = tmp_path / "fake_headers.ulg"
    out.write_bytes(bytes(raw))
    ref, lean = _compare_with_pyulog(out)
    assert not lean.file_corruption
    assert sum(len(d.data["timestamp"]) for d in lean.data_list) == len(data)


@needs_logs
def test_appended_data_is_refused_for_pyulog(tmp_path):
    """FLAG_BITS with the 'data appended' incompat bit and an offset: pyulog 1.3.0 empties its subscription
    table after the first offset, so it drops every later data message and flags corruption.  We do not
    copy that: the reader refuses the file with ULogReaderUnsupported and the caller uses pyulog."""
    src = next((p for p in ULOGS if "ekf_failure" in p.name), None)
    if src is None:
        pytest.skip("needs flight-review-rs__ekf_failure.ulg (it has a FLAG_BITS message)")
    raw = bytearray(src.read_bytes())
    assert raw[16 + 2] == ord("B")
    msgs = ulog_messages(bytes(raw))
    b = bytearray(raw)
    b[16 + 3 + 8] |= 1                                   # incompat_flags[0] bit 0: data appended
    b[16 + 3 + 16:16 + 3 + 24] = msgs[len(msgs) // 2][0].to_bytes(8, "little")
    out = tmp_path / "appended.ulg"
    out.write_bytes(bytes(b))
    with pytest.raises(ULogReaderUnsupported, match="appended"):
        read_ulog_topics(out, ["estimator_status"])
    # the bit alone, without offsets, is read normally (as pyulog does)
    b[16 + 3 + 16:16 + 3 + 24] = bytes(8)
    out.write_bytes(bytes(b))
    _compare_with_pyulog(out)


@needs_logs
def test_topic_without_timestamp_field(tmp_path):
    """A format whose 'timestamp' field is renamed: pyulog keeps the topic's first row, fails to unpack
    its timestamp and silently stops reading the file there.  We reproduce that, not crash or refuse."""
    src = next((p for p in ULOGS if "ekf_failure" in p.name), ULOGS[0])
    raw = src.read_bytes()
    for topic in (b"vehicle_status", b"estimator_status"):
        at = raw.find(b"F" + topic + b":uint64_t timestamp;")   # the FORMAT message's type byte + text
        if at < 0:
            pytest.skip(f"{src.name} has no FORMAT {topic.decode()!r} starting with a uint64 timestamp")
        cut = at + 1 + len(topic) + len(b":uint64_t timestam")
        out = tmp_path / "no_timestamp.ulg"
        out.write_bytes(raw[:cut] + b"X" + raw[cut + 1:])
        ref, lean = _compare_with_pyulog(out)
        d = {x.name: x for x in lean.data_list}
        assert len(d[topic.decode()].data["timestamX"]) == 1
        assert lean.last_timestamp < _pyulog_full(str(src)).last_timestamp


def test_not_a_ulog(tmp_path):
    p = tmp_path / "x.ulg"
    p.write_bytes(b"")
    with pytest.raises(ULogReaderError):
        read_ulog_topics(p, ["estimator_status"])
    p.write_bytes(b"\xa3\x95" + bytes(100))
    with pytest.raises(ULogReaderError):
        read_ulog_topics(p, ["estimator_status"])


@needs_logs
def test_api_surface():
    path = next((p for p in ULOGS if "ekf_failure" in p.name), ULOGS[0])
    u = read_ulog_topics(path, ["estimator_innovations", "vehicle_land_detected"])
    d = u.get_dataset("estimator_innovations", 0)
    assert next(iter(d.data)) == "timestamp"
    assert d.data["timestamp"].dtype == np.uint64
    assert u.start_timestamp <= int(d.data["timestamp"][0]) <= u.last_timestamp
    assert isinstance(u.file_corruption, bool)
    with pytest.raises(IndexError):
        u.get_dataset("estimator_innovations", 7)
