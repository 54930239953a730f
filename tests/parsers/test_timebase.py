"""parsers.timebase: time that repeats, runs backwards or jumps, on hand-made series and on real
logs damaged the way loggers damage them (a block written twice, a clock reset)."""

from __future__ import annotations

import numpy as np
from conftest import real_log_path

from parsers import open_log
from parsers.model import LogError, printable
from parsers.timebase import increasing


def test_increasing_keeps_a_strictly_increasing_series():
    t = np.array([1, 2, 3, 10])
    assert increasing(t).all()


def test_repeated_times_and_a_duplicated_block_are_dropped():
    t = np.array([10, 20, 20, 30, 40, 20, 30, 40, 50, 60])
    #             keep keep drop keep keep drop drop drop keep keep
    assert increasing(t).tolist() == [1, 1, 0, 1, 1, 0, 0, 0, 1, 1]


def test_a_single_corrupt_time_stamp_costs_only_itself():
    t = np.array([10, 20, 9_000_000, 40, 50])
    assert increasing(t).tolist() == [1, 1, 0, 1, 1]
    assert increasing(np.array([9_000_000, 20, 30])).tolist() == [0, 1, 1]


def test_after_a_clock_reset_samples_wait_for_the_old_clock():
    t = np.array([100, 200, 300, 5, 15, 250, 310])
    assert increasing(t).tolist() == [1, 1, 1, 0, 0, 0, 1]


def _records(raw: bytes):
    """(offset, length) of the records of a DataFlash log, walked with its own FMT lengths."""
    lengths, pos, out = {0x80: 89}, 0, []
    while pos + 3 <= len(raw):
        n = lengths.get(raw[pos + 2]) if raw[pos:pos + 2] == b"\xa3\x95" else None
        if n is None:
            pos += 1
            continue
        if raw[pos + 2] == 0x80:
            lengths[raw[pos + 3]] = raw[pos + 4]
        out.append((pos, n))
        pos += n
    return out


def test_duplicated_block_in_a_dataflash_log(tmp_path):
    """A block of records written twice (time goes back by the block's span): every series stays
    strictly increasing, the warning says what was dropped, and the audit runs (it raised
    'ValueError: ... negative elements' in estimate_delay)."""
    from auditor import audit
    raw = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN").read_bytes()
    recs = _records(raw)
    a, b = recs[len(recs) // 2][0], recs[len(recs) // 2 + 20000][0]   # a whole-record block
    p = tmp_path / "dup.bin"
    p.write_bytes(raw[:b] + raw[a:b] + raw[b:])
    log = open_log(p)
    for s in log.streams:
        assert np.all(np.diff(s.time_us) > 0), s.key
    for st in log.states.values():
        assert np.all(np.diff(st.time_us) > 0)
    assert np.all(np.diff(log.motion.time_us) > 0)
    note = [w for w in log.warnings if "records whose TimeUS goes back" in w]
    assert note, log.warnings
    first = int(note[0].split("the first at byte ")[1].split()[0])
    assert b <= first < b + (b - a)                 # inside the copy
    ref = open_log(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    assert [s.n for s in log.streams] == [s.n for s in ref.streams]   # the copy added nothing
    audit(log).to_dict()


def test_second_recording_in_one_file(tmp_path):
    """Two logs in one file (a reboot): the second recording's clock restarts; it is reported and the
    first recording is audited as before."""
    from auditor import audit
    src = real_log_path("GCS_USV__00000001.BIN").read_bytes()
    p = tmp_path / "two.bin"
    p.write_bytes(src + src)
    log = open_log(p)
    ref = open_log(real_log_path("GCS_USV__00000001.BIN"))
    assert [s.n for s in log.streams] == [s.n for s in ref.streams]
    note = [w for w in log.warnings if "records whose TimeUS goes back" in w]
    assert note and "second recording" in note[0], log.warnings
    assert int(note[0].split("the first at byte ")[1].split()[0]) >= len(src)
    audit(log).to_dict()


def test_error_lines_are_printable():
    assert printable("bad\nname\x1b[31m") == "bad\\nname\\x1b[31m"
    assert printable(b"\xff\x00ok") == "\xff\\x00ok"
    e = LogError("/tmp/a\nb.ulg", "value b'\\x00\\x01' \r\n")
    assert "\n" not in str(e) and "\r" not in str(e) and str(e).isprintable()
