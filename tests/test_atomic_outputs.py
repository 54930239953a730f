"""Output files appear whole or not at all: ``--rrd`` (write_rrd) through auditor.atomic."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rerun")

from auditor import evaluate  # noqa: E402
from auditor.timeline import TimelineError, viewer, write_rrd  # noqa: E402
from parsers import open_log  # noqa: E402

LOG = Path(__file__).resolve().parents[1] / "sample_logs" / "sim_healthy.bin"


@pytest.fixture(scope="module")
def flight():
    log = open_log(LOG)
    return log, evaluate(log)


def test_rrd_is_renamed_into_place_when_complete(tmp_path, flight):
    out = tmp_path / "flight.rrd"
    assert write_rrd(*flight, out) == out
    assert [p.name for p in tmp_path.iterdir()] == ["flight.rrd"]     # no temporary left behind
    assert out.read_bytes()[:4] == b"RRF2"                              # a rerun file, whole


def test_rrd_interrupted_mid_write_leaves_nothing(tmp_path, flight, monkeypatch):
    """The writer dies after part of the recording went to disk: neither a half file under the
    final name nor a temporary stays."""
    out = tmp_path / "flight.rrd"
    out.write_bytes(b"the previous recording")
    real_build = viewer.build_recording

    def dying(*args, **kwargs):
        rec = real_build(*args, **kwargs)

        def flush(**_):
            raise KeyboardInterrupt        # as if the run were killed while writing
        rec.flush = flush
        return rec
    monkeypatch.setattr(viewer, "build_recording", dying)
    with pytest.raises(KeyboardInterrupt):
        write_rrd(*flight, out)
    assert [p.name for p in tmp_path.iterdir()] == ["flight.rrd"]
    assert out.read_bytes() == b"the previous recording"


def test_rrd_into_a_missing_folder_is_an_error(tmp_path, flight):
    with pytest.raises(TimelineError, match="does not exist"):
        write_rrd(*flight, tmp_path / "nowhere" / "x.rrd")
