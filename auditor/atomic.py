"""Atomic output files: a run killed mid-write never leaves a half-written file under the final name.

Every file the auditor writes for a user (``--json``, ``--rrd``, ``--html``, the fleet's Parquet
tables and pages) goes through :func:`atomic_write` or :func:`atomic_path`: the data is written to
a temporary name in the same folder, flushed to disk, then renamed over the final name (``rename``
is atomic within one file system). The file gets the permissions ``open()`` would give it (the
existing file's mode, else 0666 less the umask), not the temporary file's private 0600.
"""

from __future__ import annotations

import os
import secrets
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (pyarrow, rerun);
    renamed to ``path`` when the block ends without an exception, removed otherwise. The folder
    must exist (``open()`` would not create it either: a mistyped ``--json /typo/x.json`` is an
    error, not a new folder)."""
    final = Path(path)
    # named here and created inside the ``try`` (not by mkstemp): a Ctrl-C that lands just after the
    # file is created (in the open call) still finds its name to remove
    tmp = final.with_name(f".{final.name}.{secrets.token_hex(8)}.part")
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
            os.fchmod(fh.fileno(), _mode_for(final))
        os.replace(tmp, final)
    except BaseException:
        with _ignore_missing():
            os.unlink(tmp)
        raise


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """``open(path, mode)`` that appears under ``path`` only once complete."""
    if "b" in mode:
        encoding = None
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as fh:
        yield fh


def _mode_for(final: Path) -> int:
    """The permission bits ``open(final, "w")`` would leave: the existing file's, else 0666 & ~umask."""
    try:
        return stat.S_IMODE(final.stat().st_mode)
    except FileNotFoundError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process umask, read without changing it where Linux shows it (os.umask can only set it)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def _ignore_missing():
    try:
        yield
    except FileNotFoundError:
        pass
