"""A bounded pool of worker processes that audit uploaded logs.

Each audit (parse, audit, plot series, .rrd) runs in one of ``workers`` processes, so the server
stays responsive and a crash in a parser or in native code kills a worker, not the server: the
pool is then replaced (``BrokenProcessPool``) and the audit retried once on the new pool. At most
``workers`` logs are in memory at once, whatever the number of uploads.

Workers report their phase (``parsing``, ``auditing``, ``rendering``) through a queue that a
thread of the server drains into :attr:`AuditPool.phases`; the same queue carries the report as
soon as it and the plot series are ready, so the page draws while the worker still writes the
.rrd recording (the slowest step on a large log).
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

_phase_queue = None   # set in each worker by _init


def _init(queue) -> None:
    global _phase_queue
    _phase_queue = queue


def _phase(job_id: str, phase: str, payload=None) -> None:
    if _phase_queue is not None:
        _phase_queue.put((job_id, phase, payload))


def run_audit(job_id: str, log_path: str, out_dir: str, filename: str) -> dict:
    """Audit one log (in a worker). Returns ``{"report": dict, "rrd": bool}`` or, for a log that
    cannot be read, ``{"error": "<filename>: <problem>"}`` (the CLI's line, with the client's
    file name in place of the server's temporary path)."""
    from parsers import LogError, open_log

    from .. import evaluate
    from ..report.series import plot_series

    _phase(job_id, "parsing")
    try:
        log = open_log(log_path)
    except LogError as exc:
        return {"error": f"{filename}: {exc.problem}"}
    _phase(job_id, "auditing")
    evaluation = evaluate(log)
    result = evaluation.result
    result.log.path = filename          # never the server's temporary path
    report = json.loads(result.to_json(indent=None))   # the CLI's JSON exactly (NaN -> null)
    _phase(job_id, "rendering")
    out = Path(out_dir)
    series = plot_series(log, evaluation)
    from ..report.html import json_for_script
    (out / "series.json").write_text(json_for_script(series), encoding="utf-8")
    _phase(job_id, "result", report)     # the page can draw now; the recording follows
    rrd = False
    try:
        from ..timeline import TimelineError, write_rrd
        log.path = filename
        write_rrd(log, evaluation, out / "recording.rrd")
        rrd = True
    except (TimelineError, OSError):
        rrd = False
    return {"report": report, "rrd": rrd}


class AuditPool:
    """``ProcessPoolExecutor`` of ``workers`` spawned processes, replaced when it breaks."""

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self.phases: dict[str, str] = {}
        self._on_result: dict = {}
        self.replacements = 0
        self._ctx = multiprocessing.get_context("spawn")   # no fork of a threaded server
        self._lock = threading.Lock()
        self._executor, self._queue = self._start()

    def _start(self):
        queue = self._ctx.Queue()
        executor = ProcessPoolExecutor(self.workers, mp_context=self._ctx, initializer=_init, initargs=(queue,))
        threading.Thread(target=self._drain, args=(queue,), daemon=True, name="audit-phases").start()
        return executor, queue

    def _drain(self, queue) -> None:
        while True:
            try:
                item = queue.get()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            job_id, phase, payload = item
            if phase == "result":
                callback = self._on_result.get(job_id)
                if callback is not None:
                    callback(payload)
            elif job_id in self.phases:
                self.phases[job_id] = phase

    def _replace(self, broken) -> None:
        with self._lock:
            if self._executor is not broken:
                return   # another request replaced it already
            old_queue = self._queue
            self._executor, self._queue = self._start()
            self.replacements += 1
        broken.shutdown(wait=False, cancel_futures=True)
        try:
            old_queue.put(None)
            old_queue.close()
        except (OSError, ValueError):
            pass

    def pids(self) -> list[int]:
        """Process ids of the live workers (tests kill one to check the pool recovers)."""
        procs = getattr(self._executor, "_processes", None) or {}
        return [p.pid for p in procs.values() if p.is_alive()]

    async def audit(self, job_id: str, log_path: str, out_dir: str, filename: str, on_result=None) -> dict:
        """Run :func:`run_audit` in a worker; one retry on a fresh pool if a worker dies.
        ``on_result(report)`` is called on this event loop as soon as the worker has the report
        (before it writes the recording)."""
        self.phases[job_id] = "queued"
        if on_result is not None:
            loop = asyncio.get_running_loop()
            self._on_result[job_id] = lambda report: loop.call_soon_threadsafe(on_result, report)
        try:
            for attempt in (1, 2):
                executor = self._executor
                try:
                    future = executor.submit(run_audit, job_id, log_path, out_dir, filename)
                    return await asyncio.wrap_future(future)
                except BrokenProcessPool:
                    self._replace(executor)
                    if attempt == 2:
                        return {"error": f"{filename}: the audit worker crashed twice on this log",
                                "crash": True}
        finally:
            self.phases.pop(job_id, None)
            self._on_result.pop(job_id, None)
        raise AssertionError("unreachable")

    def shutdown(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
        try:
            self._queue.put(None)
            self._queue.close()
            self._queue.join_thread()
        except (OSError, ValueError):
            pass


def read_series(out_dir: str | Path) -> dict | None:
    path = Path(out_dir) / "series.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None
