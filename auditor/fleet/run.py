"""The fleet run on Dask: workers audit, the client writes.

One code path for a local cluster and an existing one: :func:`dask_client` gives a
``distributed.Client`` for a ``LocalCluster`` of processes (one thread each, a memory limit per
worker, bound to 127.0.0.1, no dashboard, forked from a server with the audit loaded) or for
``--scheduler ADDR``; :func:`run_fleet` then

* hashes each log on the client (the resume key is its sha256 and the result schema version) and
  skips logs already recorded (``--force`` re-audits; logs whose last attempt timed out or killed
  its worker are tried again). A file recorded under the same path with the same size and
  modification time is taken as unchanged without hashing it again (as make and rsync do: a
  re-run over a large fleet then costs a ``stat`` per log, not a read of every byte). Into an
  empty folder (or with ``--force``) nothing needs skipping, so the client hashes nothing: the
  worker's reader hashes the file it reads anyway, and that is the key;
* keeps one task per worker thread in flight, so the client's memory does not grow with the
  number of logs, and submits the largest logs first;
* writes each finished log's Parquet files as it arrives (:class:`.store.Store`, atomic,
  flights file last);
* records a task that exceeds ``timeout_s`` as failed (``timeout``), cancels it and restarts its
  worker (a Python thread cannot be stopped: the process is replaced);
* retries once elsewhere a task whose worker died under it (a crash, the memory limit, the OS OOM
  killer). A task that dies twice (distributed's ``KilledWorker``) is a suspect, not yet a
  culprit: with two or more workers, a log waiting at the scheduler can be handed to a worker just
  as another log crashes it or a timeout restart takes it down. Suspects are audited again at the
  end of the run, one at a time with nothing else in flight, so a death there is the log's own; only
  then is it recorded as failed (``killed``). A finished result lost with its worker before the
  client fetched it is audited again. Every other log completes;
* then writes the baselines, trends and the page, while a LocalCluster stops in a thread of its
  own (joined before returning). The client never imports pandas (the workers do).

Scheduler settings the run relies on (set for a LocalCluster; set them on a real cluster's
scheduler and workers, see README): ``distributed.scheduler.allowed-failures = 1`` (one retry
after a worker death), ``distributed.scheduler.worker-saturation = 1.0`` (a worker holds only
the task it runs, so a death or a timeout restart rarely takes a bystander with it) and
``distributed.worker.memory.pause = False`` (a worker above 80 % memory must not stop taking
tasks; above 95 % its nanny restarts it).
"""

from __future__ import annotations

import contextlib
import itertools
import datetime as dt
import logging
import os
import shutil
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from .discover import Candidate, discover
from .progress import Progress
from .store import Store

ALLOWED_FAILURES = 1
#: one thread per worker is the layout: the math libraries' pools capped to one thread too
WORKER_THREAD_CAPS = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}
NO_WORKER_GRACE_S = 60.0   # a cluster without any worker this long: the remaining logs are failed
DASK_CONFIG = {
    "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.worker.memory.pause": False,
    "distributed.worker.memory.spill": False,
    "distributed.worker.memory.target": False,
    # measured on the 45-log benchmark (benchmarks/bench_fleet.py): the worker's statistical profiler
    # (a stack sample every 10 ms) and the nanny's MALLOC_TRIM_THRESHOLD_=65536 (glibc then maps and
    # unmaps every large numpy buffer, +13 % CPU on the same audits) cost the workers 15-25 % more
    # CPU than the serial loop spends; the thread caps stay (one thread per worker is the layout)
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ": WORKER_THREAD_CAPS,
    # the client's process hosts the scheduler and the nannies: their periodic callbacks (event-loop
    # health ticks every 20 ms in each server, dashboard samples every 0.5 s, work stealing and the
    # memory manager, both idle with one task per worker and no data kept) cost it 0.8 s of CPU per
    # 45-log run (4.9 -> 4.1 s, 3 runs each), CPU the two workers need on a 2-core machine
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.scheduler.work-stealing": False,
    "distributed.scheduler.active-memory-manager.start": False,
}
#: status of a log whose task timed out or killed its worker: it depends on the machine, so the
#: next run tries it again (an unreadable log is "error" and stays done)
RETRIED_STATUS = ("failed",)


@dataclass
class FleetOptions:
    out: str
    workers: int | None = None          # LocalCluster workers (default: one per core)
    memory_limit: str | None = None     # per worker ("3GB"); default: the machine's memory / workers, at most 4 GB
    timeout_s: float | None = None      # per log
    scheduler: str | None = None        # an existing cluster's scheduler address
    force: bool = False
    vehicle_from: str = "auto"
    config: dict | None = None          # AuditConfig fields
    quiet: bool = False
    analyse: bool = True                # baselines, trends, fleet findings and the page after the run
    reports: bool = False               # per-flight HTML reports, rendered by the workers (when the HTML
                                        # report module auditor.report.html is installed)
    max_in_flight: int | None = None


@dataclass
class Summary:
    total: int = 0
    audited: int = 0
    skipped: int = 0
    failed: Counter = field(default_factory=Counter)   # failure kind -> count
    bytes: int = 0
    wall_s: float = 0.0                 # from the start until every log is recorded
    analysis_s: float = 0.0             # baselines, trends and the page (the cluster stops meanwhile)
    unmatched: list[str] = field(default_factory=list)
    workers: int = 0

    @property
    def n_failed(self) -> int:
        return sum(self.failed.values())

    def text(self, out: str) -> str:
        fail = ", ".join(f"{k} {v}" for k, v in sorted(self.failed.items()))
        rate = (f"{(self.audited + self.n_failed) / self.wall_s:.2f} logs/s, {self.bytes / 1e6 / self.wall_s:.1f} MB/s"
                if self.wall_s > 0 else "")
        return (f"fleet: {self.total} logs: {self.audited} audited, {self.skipped} skipped (already done), "
                f"{self.n_failed} failed{f' ({fail})' if fail else ''}; {self.wall_s:.1f} s wall on "
                f"{self.workers} worker(s){', ' + rate if rate else ''}; results in {out}")


def _default_memory_limit(workers: int) -> str:
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return "4GB"
    return f"{min(4 << 30, total // max(workers, 1)) // (1 << 20)}MiB"


def start_fork_server() -> bool:
    """Start the fork server the local cluster's workers are forked from, if it is not running.

    It is a fresh single-threaded process that loads :mod:`.worker_preload` (distributed and the
    audit, with the math libraries capped to one thread) while this process loads distributed, so a
    worker, and a worker restarted after a timeout or a crash, starts with its imports done: measured
    (benchmarks/bench_fleet.py), two workers are up with their imports done 0.8-1.1 s after the
    process starts instead of 1.6-2.2 s (spawned workers each import distributed, 0.9 s, then the
    audit); the server holds 60 MB. Forking the client instead would copy its threads' locks (its
    event loop runs by then); the server has no thread.

    distributed sets its own preload on first use and imports for it numpy, pandas and lz4 in this
    process (the client never needs pandas); ``distributed.utils._forkserver_preload_set``, not
    public API, tells it the server is set up. Without that flag: False, and the workers are
    spawned as before."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():     # Windows: spawned workers
        return False
    import multiprocessing.forkserver

    # started before distributed is imported here: the two imports run side by side
    multiprocessing.get_context("forkserver").set_forkserver_preload([f"{__package__}.worker_preload"])
    multiprocessing.forkserver.ensure_running()
    import distributed.utils as dutils

    if not hasattr(dutils, "_forkserver_preload_set"):
        return False
    dutils._forkserver_preload_set = True
    return True


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, memory_limit: str | None = None):
    """A ``distributed.Client``: an existing cluster's (``scheduler``) or a new LocalCluster's, whose
    workers are forked from a preloaded server (:func:`start_fork_server`)."""
    config = dict(DASK_CONFIG)
    if not scheduler and start_fork_server():
        config["distributed.worker.multiprocessing-method"] = "forkserver"
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(config):
        if scheduler:
            client = Client(scheduler, timeout="30s")
            try:
                yield client
            finally:
                client.close()
            return
        n = workers or os.cpu_count() or 1
        scratch = tempfile.mkdtemp(prefix="ekf-audit-dask-")
        try:
            # the scheduler's folder in the scratch one too (else a dask-scratch-space is left behind)
            with dask.config.set({"temporary-directory": scratch}), \
                    LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                 dashboard_address=None, memory_limit=memory_limit or _default_memory_limit(n),
                                 # the scheduler's HTTP routes (health, metrics) start anyway: on a free
                                 # loopback port, not on 8787 (taken by any other cluster: a warning)
                                 scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                 local_directory=scratch, silence_logs=logging.ERROR) as cluster:
                # not ``with Client(...)``: that makes it the context's current client, a token
                # only the thread that set it may reset, and run_fleet stops the cluster in another
                client = Client(cluster)
                try:
                    yield client
                finally:
                    client.close()
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def _failed_payload(c: Candidate, sha: str | None, kind: str, message: str) -> dict:
    """The record of a log whose task did not return (timeout, killed worker)."""
    from .. import __version__
    from ..report.result import SCHEMA_VERSION
    from .identity import folder_id

    return {"flight": {"sha256": sha, "path": c.path, "size_bytes": c.size, "format": c.format,
                       "vehicle_id": folder_id(c.path), "vehicle_id_source": "folder", "status": "failed",
                       "findings_fail": 0, "findings_warn": 0, "findings_info": 0, "sensors_evaluated": 0,
                       "auditor_version": __version__, "schema_version": SCHEMA_VERSION,
                       "error": f"{c.path}: {message}", "failure": kind},
            "result": {"schema_version": SCHEMA_VERSION, "log": {"path": c.path}, "status": "error",
                       "error": f"{c.path}: {message}", "sensors": [], "findings": [], "recommendations": [],
                       "warnings": []}}


def _now():
    return dt.datetime.now(dt.timezone.utc)


def run_fleet(paths: list[str], opts: FleetOptions, *, task=None, progress_stream=None) -> Summary:
    """Audit every log under ``paths`` into ``opts.out``; see the module docstring. ``task``: the
    per-path function (default :func:`.task.audit_one`); ``progress_stream``: where progress and
    per-log read errors go (stderr by default)."""
    from parsers import file_sha256

    from .task import audit_one

    task = task or audit_one
    t0 = time.monotonic()
    cands, unmatched = discover(paths)
    summary = Summary(total=len(cands), unmatched=unmatched)
    if not cands and unmatched:          # nothing matched: leave the output folder alone
        return summary
    store = Store(opts.out)
    store.remove_stale_parts()
    recorded = {} if opts.force else store.recorded()
    unchanged = {} if opts.force else store.recorded_files()
    progress = Progress(len(cands), sum(c.size for c in cands), quiet=opts.quiet, stream=progress_stream)
    seen: set[str] = set()

    def todo():
        """(candidate, sha or None) of the logs to audit, hashed lazily (skipped ones counted);
        None when nothing is recorded, so nothing can be skipped (the worker's sha is the key)."""
        for c in cands:
            if not recorded:
                yield c, None
                continue
            known = unchanged.get((c.path, c.size, c.mtime_ns))
            if known and known[1] not in RETRIED_STATUS and known[0] not in seen:
                summary.skipped += 1
                seen.add(known[0])
                continue
            try:
                sha = file_sha256(c.path)
            except OSError as exc:      # vanished or unreadable since discovery: nothing to record
                summary.failed["unreadable"] += 1
                progress.stream.write(f"error: {c.path}: cannot read ({exc.strerror or exc})\n")
                continue
            if sha in seen or (sha in recorded and recorded[sha] not in RETRIED_STATUS):
                summary.skipped += 1
                seen.add(sha)
                continue
            seen.add(sha)
            yield c, sha

    def record(c: Candidate, sha: str, payload: dict) -> None:
        fl = payload["flight"]
        if not (fl.get("sha256") or sha):        # the worker could not hash it (a failed task)
            try:
                sha = file_sha256(c.path)
            except OSError as exc:
                summary.failed["unreadable"] += 1
                progress.stream.write(f"error: {c.path}: cannot read ({exc.strerror or exc})\n")
                return
        fl["sha256"] = fl.get("sha256") or sha
        fl["mtime_ns"] = c.mtime_ns or None      # as discovered, before hashing: a later change misses
        store.write_log(payload, _now())
        if fl.get("failure"):
            summary.failed[fl["failure"]] += 1
        else:
            summary.audited += 1
        summary.bytes += c.size

    def tick() -> None:
        progress.update(summary.audited + summary.n_failed + summary.skipped, summary.bytes, summary.n_failed)

    queue = todo()
    first = next(queue, None)           # nothing to audit (all done): no cluster is started
    closing = None                      # the thread stopping the local cluster
    if first is not None:
        cluster = contextlib.ExitStack()
        client = cluster.enter_context(dask_client(opts.scheduler, opts.workers, opts.memory_limit))
        if opts.analyse:                # its imports while the workers audit, not after the last log
            threading.Thread(target=_import_analysis, name="ekf-audit-imports", daemon=True).start()
        try:
            summary.workers = len(client.nthreads())
            _drive(client, itertools.chain([first], queue), opts, task, record, tick)
        except BaseException:           # an error or Ctrl-C: stop the cluster here, then propagate
            cluster.close()
            raise
        if opts.scheduler or not opts.analyse:
            cluster.close()             # an existing cluster: only our client to close, at once
        else:
            # stopping a LocalCluster (its nannies, worker processes, scheduler) is 0.2-0.4 s of
            # waiting, a fixed cost of every run: every result is written by now, so it runs in a
            # thread while this one does the analysis and the page, and is joined below
            closing = _close_in_background(cluster, progress.stream)
    try:
        tick()
        progress.close()
        summary.wall_s = time.monotonic() - t0      # every log recorded (the analysis not included)
        if opts.analyse:
            t = time.monotonic()
            write_analysis(store)
            summary.analysis_s = time.monotonic() - t
    finally:                            # also on Ctrl-C: the cluster is stopped before we return
        if closing is not None:
            closing.join()
    return summary


def write_analysis(store: Store) -> None:
    """The baselines, trends and fleet findings, then the page, on one DuckDB connection, with the
    sensors files read once for the baselines, the ranking and the page's notes (each query through
    the view would open every file again)."""
    from .baselines import SENSOR_COLUMNS as BASELINE_COLUMNS, analyse
    from .page import write_page
    from .rank import SENSOR_COLUMNS as RANK_COLUMNS
    from .store import hold

    con = store.connect(("sensors",), memory=("flights",))
    try:
        hold(con, "sensors", (*BASELINE_COLUMNS, *RANK_COLUMNS))
        analyse(store, con=con)
        write_page(store, con=con)
    finally:
        con.close()


def _import_analysis() -> None:
    """Import what the analysis and the page need and the run does not (DuckDB, jinja2: 0.2-0.3 s
    of the client's CPU): in a thread during the audits, this costs the workers a little of a core;
    after the last log it is the run's critical path, with the workers gone and a core idle."""
    try:
        import duckdb  # noqa: F401
        import jinja2  # noqa: F401

        from . import baselines, page, rank  # noqa: F401
    except ImportError:                 # the analysis imports them again, and says what is missing
        pass


def _close_in_background(cluster: contextlib.ExitStack, stream) -> threading.Thread:
    """``cluster.close()`` (the cluster's shutdown, then its scratch folder's removal) in a thread
    of its own. A failure there is one warning line on ``stream``: the results are complete."""
    def close() -> None:
        try:
            cluster.close()
        except Exception as exc:  # noqa: BLE001 - the run's results are written: report, do not raise
            stream.write(f"warning: stopping the local Dask cluster failed ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:200]}); the results are complete\n")

    # not a daemon: if the main thread dies first, the interpreter still waits for the cluster to stop
    thread = threading.Thread(target=close, name="ekf-audit-cluster-close")
    thread.start()
    return thread



def _drive(client, queue, opts: FleetOptions, task, record, tick) -> None:
    """One task per worker thread in flight; record results as they arrive; then the suspects alone.

    The next task is submitted before the finished one is written, so the worker waits only for
    one round trip. A log whose task got ``KilledWorker`` goes to ``suspects``; once the queue is
    empty and nothing is in flight, each suspect runs alone (``cap`` 1), where no other log can
    take its worker down."""
    from distributed import KilledWorker, wait

    from .task import warm_up

    client.run(warm_up)                           # imports on every worker, before the first log
    cap = opts.max_in_flight or max(sum(client.nthreads().values()), 1)
    in_flight: dict = {}                          # future -> (candidate, sha)
    suspects: list = []                           # (candidate, sha) whose worker died twice under them
    alone: set[str] = set()                       # paths of suspects already run alone
    lost: dict[str, int] = {}                     # path -> results lost with a dying worker
    started: dict[str, tuple[float, str]] = {}    # key -> (first seen running, worker)
    exhausted = False
    no_worker_since = None

    def top_up(exhausted: bool) -> bool:
        """Submit until ``cap`` tasks are in flight, then the suspects one at a time; True once the
        queue is empty."""
        while not exhausted and len(in_flight) < cap:
            item = next(queue, None)
            if item is None:
                exhausted = True
                break
            submit(*item)
        if exhausted and suspects and not in_flight:
            c, sha = suspects.pop(0)
            alone.add(c.path)
            submit(c, sha)
        return exhausted

    def submit(c, sha) -> None:
        fut = client.submit(task, c.path, opts.vehicle_from, opts.config, opts.reports, pure=False,
                            key=f"audit-{(sha or 'new')[:20]}-{time.monotonic_ns()}")
        in_flight[fut] = (c, sha)

    while True:
        exhausted = top_up(exhausted)
        tick()
        if not in_flight:
            return
        try:
            done, _ = wait(list(in_flight), timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        finished = []
        for fut in done:
            finished.append((fut, *in_flight.pop(fut)))
            started.pop(fut.key, None)
        exhausted = top_up(exhausted)                # keep the workers busy while we write
        for fut, c, sha in finished:
            if fut.status == "finished":
                record(c, sha, fut.result())
            elif fut.status == "error":
                exc = fut.exception()
                if isinstance(exc, KilledWorker) and c.path not in alone:
                    suspects.append((c, sha))        # perhaps a bystander: judged alone at the end
                elif isinstance(exc, KilledWorker):
                    msg = (f"the worker process died while auditing it, {ALLOWED_FAILURES + 1} times among "
                           f"other logs and {ALLOWED_FAILURES + 1} times alone (a crash, or the memory limit "
                           f"of {opts.memory_limit or 'the worker'})")
                    record(c, sha, _failed_payload(c, sha, "killed", msg))
                else:
                    msg = f"the task raised {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
                    record(c, sha, _failed_payload(c, sha, "exception", msg))
            elif fut.status == "lost" and c.path not in alone:
                # it had finished, but its worker died (another log's crash) before the result was
                # fetched: the log is innocent; run it again (alone, if it keeps happening)
                lost[c.path] = lost.get(c.path, 0) + 1
                if lost[c.path] <= ALLOWED_FAILURES:
                    submit(c, sha)
                else:
                    suspects.append((c, sha))
            else:   # cancelled by someone else (a cluster shutting down): never silently lost
                record(c, sha, _failed_payload(c, sha, "killed", f"the task was {fut.status} by the cluster"))
            fut.release()
        if opts.timeout_s:
            _expire(client, in_flight, started, opts.timeout_s, record)
        # a cluster whose workers are all gone (and not coming back) must not hang the run
        if client.nthreads():
            no_worker_since = None
        elif no_worker_since is None:
            no_worker_since = time.monotonic()
        elif time.monotonic() - no_worker_since > NO_WORKER_GRACE_S:
            msg = f"no worker left in the cluster for {NO_WORKER_GRACE_S:g} s"
            for fut, (c, sha) in list(in_flight.items()) + [(None, item) for item in (*queue, *suspects)]:
                record(c, sha, _failed_payload(c, sha, "no_worker", msg))
                if fut is not None:
                    fut.cancel()
            return


def _expire(client, in_flight: dict, started: dict, timeout_s: float, record) -> None:
    """Record tasks running longer than ``timeout_s`` as failed, cancel them, restart their workers."""
    now = time.monotonic()
    running = {}
    for worker, keys in client.processing().items():
        for k in keys:
            running[k] = worker
    by_key = {f.key: f for f in in_flight}
    restart = set()
    for key, worker in running.items():
        if key not in by_key:
            continue
        t_first, w = started.setdefault(key, (now, worker))
        if w != worker:                       # rescheduled after a worker death: the clock restarts
            started[key] = (now, worker)
            continue
        if now - t_first > timeout_s:
            fut = by_key[key]
            c, sha = in_flight.pop(fut)
            started.pop(key, None)
            fut.cancel()
            record(c, sha, _failed_payload(c, sha, "timeout", f"no result after {timeout_s:g} s (timeout); "
                                           "the task was cancelled and its worker restarted"))
            restart.add(worker)
    if restart:
        client.restart_workers(sorted(restart), timeout=120, raise_for_error=False)   # a loaded machine is slow
