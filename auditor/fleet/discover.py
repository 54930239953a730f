"""Which files to audit: paths are files, folders (searched recursively) and globs.

The format is decided by the file's first bytes (:func:`parsers.detect_format`), never its name.
A file in a folder whose name says it is a log (``.ulg``, ``.bin``, ``.log``) but whose content is
not one is still returned, so it is reported as a failed log instead of vanishing; other files
(``.json`` labels, READMEs) are skipped silently. A file named on the command line is always
returned: the user asked for it.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass

LOG_SUFFIXES = (".ulg", ".bin", ".log")


@dataclass(frozen=True)
class Candidate:
    path: str           # absolute
    size: int           # bytes
    format: str | None  # "ulog" / "dataflash", None when the content is not a log
    mtime_ns: int = 0   # modification time: with path and size, the resume shortcut (see .run)


def _format(path: str) -> str | None:
    from parsers import LogError, detect_format

    try:
        return detect_format(path)
    except (LogError, OSError):
        return None


def discover(paths: list[str]) -> tuple[list[Candidate], list[str]]:
    """(the logs, largest first so the tail of the run is short; one line per path that matched nothing)."""
    found: dict[str, Candidate] = {}
    unmatched: list[str] = []

    def add(path: str, explicit: bool) -> None:
        path = os.path.abspath(path)
        if path in found or not os.path.isfile(path):
            return
        fmt = _format(path)
        if fmt or explicit or path.lower().endswith(LOG_SUFFIXES):
            st = os.stat(path)
            found[path] = Candidate(path, st.st_size, fmt, st.st_mtime_ns)

    for arg in paths:
        if os.path.isdir(arg):
            before = len(found)
            for root, dirs, files in os.walk(arg):
                dirs[:] = sorted(d for d in dirs if not d.startswith("."))
                for name in sorted(files):
                    add(os.path.join(root, name), explicit=False)
            if len(found) == before:
                unmatched.append(f"{arg}: folder holds no log file")
        elif os.path.isfile(arg):
            add(arg, explicit=True)
        else:
            matches = sorted(glob.glob(arg, recursive=True))
            if not matches:
                unmatched.append(f"{arg}: no such file or folder, and no file matches it as a glob")
            for m in matches:
                if os.path.isdir(m):
                    sub, missing = discover([m])
                    unmatched += missing
                    for c in sub:
                        found.setdefault(c.path, c)
                else:
                    add(m, explicit=False)
    return sorted(found.values(), key=lambda c: (-c.size, c.path)), unmatched
