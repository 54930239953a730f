"""Atomic output files: a run killed mid-write never leaves a half-written file under the final name.

Every file the auditor writes for a user (``--json``, ``--rrd``, ``--html``, the fleet's Parquet
tables and pages) goes through :func:`atomic_write` or :func:`atomic_path`: the data is written to
a temporary name in the same folder, flushed to disk, then renamed over the final name (``rename``
is atomic within one file system).
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (pyarrow, rerun);
    renamed to ``path`` when the block ends without an exception, removed otherwise."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".part", dir=final.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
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


@contextmanager
def _ignore_missing():
    try:
        yield
    except FileNotFoundError:
        pass
