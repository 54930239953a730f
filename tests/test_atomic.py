"""auditor.atomic: the file appears only once complete, with the permissions a plain open() gives."""

import os
import stat

import pytest

from auditor.atomic import atomic_path, atomic_write


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_new_file_gets_the_umask_mode_of_open(tmp_path, umask_022):
    with open(tmp_path / "plain.json", "w") as fh:  # the reference: what the user gets without atomic_write
        fh.write("{}")
    with atomic_write(tmp_path / "report.json") as fh:
        fh.write("{}")
    assert _mode(tmp_path / "report.json") == _mode(tmp_path / "plain.json") == 0o644


def test_replaced_file_keeps_its_mode(tmp_path, umask_022):
    out = tmp_path / "report.html"
    out.write_text("old")
    os.chmod(out, 0o600)
    with atomic_write(out) as fh:
        fh.write("new")
    assert out.read_text() == "new"
    assert _mode(out) == 0o600


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "out.rrd") as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_missing_folder_is_an_error_like_open_and_creates_nothing(tmp_path):
    with pytest.raises(FileNotFoundError):
        open(tmp_path / "typo" / "plain.json", "w")     # the reference: what open() does
    with pytest.raises(FileNotFoundError):
        with atomic_write(tmp_path / "typo" / "report.json") as fh:
            fh.write("{}")
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_just_after_the_temporary_file_is_created_leaves_nothing(tmp_path, monkeypatch):
    """SIGINT delivered during the open() that creates the temporary file raises KeyboardInterrupt
    as that call returns, the file made: it is removed all the same (a fleet run stopped by Ctrl-C)."""
    real_open = os.open

    def open_then_interrupted(*args, **kwargs):
        real_open(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "open", open_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(tmp_path / "result.json") as fh:
            fh.write("{}")
    assert list(tmp_path.iterdir()) == []
