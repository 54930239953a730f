"""Progress of a fleet run: a rich bar on a terminal, plain periodic lines otherwise, nothing with --quiet."""

from __future__ import annotations

import sys
import time


class Progress:
    """``update(done, bytes, failed)`` as logs finish; ``close()`` at the end."""

    def __init__(self, total: int, total_bytes: int, *, quiet: bool = False, every_s: float = 10.0,
                 stream=None):
        self.total, self.total_bytes, self.quiet, self.every_s = total, total_bytes, quiet, every_s
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.done = self.bytes = self.failed = 0
        self._last_line, self._last_done = 0.0, -1
        self._bar = None
        if not quiet and getattr(self.stream, "isatty", lambda: False)() and total:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn, TimeRemainingColumn

            self._bar = Bar(TextColumn("fleet"), BarColumn(), MofNCompleteColumn(), TextColumn("logs"),
                            TextColumn("{task.fields[rate]}"), TextColumn("ETA"), TimeRemainingColumn(),
                            TextColumn("{task.fields[failed]}"), console=Console(file=self.stream),
                            transient=False)
            self._task = self._bar.add_task("audit", total=total, rate="", failed="")
            self._bar.start()

    def rate_mb_s(self) -> float:
        dt = time.monotonic() - self.t0
        return self.bytes / 1e6 / dt if dt > 0 else 0.0

    def update(self, done: int, nbytes: int, failed: int) -> None:
        self.done, self.bytes, self.failed = done, nbytes, failed
        if self.quiet or not self.total:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=done, rate=f"{self.rate_mb_s():.1f} MB/s",
                             failed=f"{failed} failed" if failed else "")
            return
        now = time.monotonic()
        if now - self._last_line >= self.every_s or (done == self.total and self._last_done != done):
            self._last_line, self._last_done = now, done
            print(self.line(), file=self.stream, flush=True)

    def line(self) -> str:
        dt = time.monotonic() - self.t0
        eta = ""
        if 0 < self.bytes and self.done < self.total and self.total_bytes:
            left = max(self.total_bytes - self.bytes, 0) / max(self.bytes / dt, 1e-9)
            eta = f", ETA {left:.0f} s"
        return (f"fleet: {self.done}/{self.total} logs, {self.rate_mb_s():.1f} MB/s, "
                f"{self.failed} failed{eta}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
