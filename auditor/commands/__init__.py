"""The CLI subcommands' shared pieces: exit codes, output streams, opening a log.

Every subcommand is ``run(args, out=None, err=None) -> ExitCode``: it writes its output to
``out`` and its diagnostics to ``err`` (``sys.stdout`` / ``sys.stderr`` when None), never with a
bare ``print()``, so a caller (a test, the web server) can capture both.
"""

from __future__ import annotations

import sys
from enum import IntEnum
from typing import TextIO

from parsers import LogError, open_log
from parsers.model import FlightLog


class ExitCode(IntEnum):
    """The exit status of every ``ekf-audit`` subcommand."""

    OK = 0              # the command ran (whatever the audit found)
    FINDINGS = 1        # ``check --fail-on`` level reached
    BAD_INPUT = 2       # an unreadable log, a bad option, an output that cannot be written
    INTERRUPTED = 130   # Ctrl-C


def streams(out: TextIO | None, err: TextIO | None) -> tuple[TextIO, TextIO]:
    """``(out, err)`` with the process's stdout/stderr for None (looked up now, not at import)."""
    return (out or sys.stdout), (err or sys.stderr)


def say(stream: TextIO, *parts: object) -> None:
    """One line to ``stream``."""
    stream.write(" ".join(str(p) for p in parts) + "\n")


def open_or_report(path, err: TextIO, prefix: str = "ekf-audit") -> tuple[FlightLog | None, str | None]:
    """``(log, None)``, or for a log that cannot be read ``(None, message)`` after writing
    ``"<prefix>: <message>"`` (one line naming the file and the problem) to ``err``."""
    try:
        return open_log(path), None
    except LogError as exc:
        say(err, f"{prefix}: {exc}")
        return None, str(exc)
