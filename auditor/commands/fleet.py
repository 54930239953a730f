"""``ekf-audit fleet``: screen a fleet of logs on Dask (see auditor/fleet/).

    ekf-audit fleet PATHS... --out DIR [--workers N] [--memory-limit 3GB] [--timeout-s 600]
    ekf-audit fleet run PATHS... --out DIR      (the same; "run" is the default action)
    ekf-audit fleet rank DIR [--top 20] [--json]
    ekf-audit fleet query DIR "SELECT ..." [--json | --csv]

The first word after ``fleet`` picks the action when it is ``run``, ``rank`` or ``query``;
anything else is a path of the default ``run``. A log folder that is really named ``rank`` is
given as ``./rank`` (or with ``fleet run rank``).
"""

from __future__ import annotations

import argparse
import json

from . import ExitCode, say, streams

ACTIONS = ("run", "rank", "query")


def register(sub) -> None:
    p = sub.add_parser("fleet", help="screen many logs on Dask: Parquet results, ranking, baselines, trends",
                       description="Audit a fleet of logs in parallel (Dask), store one Parquet result per log, "
                                   "rank the flights, and compare each with the fleet. Actions: "
                                   "`fleet [run] PATHS --out DIR`, `fleet rank DIR`, `fleet query DIR SQL`.",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("args", nargs=argparse.REMAINDER, help="[run|rank|query] and that action's arguments "
                                                          "(`ekf-audit fleet run --help`)")
    p.set_defaults(func=run)


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ekf-audit fleet [run]", description="Audit every log under PATHS into DIR.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files, folders (recursive) or globs")
    p.add_argument("--out", required=True, metavar="DIR", help="result folder (Parquet tables, index.html)")
    p.add_argument("--workers", type=int, help="local Dask worker processes (default: one per core)")
    p.add_argument("--memory-limit", metavar="SIZE", help="per worker, e.g. 3GB (default: memory / workers, <= 4 GB)")
    p.add_argument("--timeout-s", type=float, metavar="S", help="per log: record it as failed after S seconds")
    p.add_argument("--scheduler", metavar="ADDR", help="use an existing Dask cluster (tcp://host:8786)")
    p.add_argument("--force", action="store_true", help="re-audit logs already in DIR")
    p.add_argument("--vehicle-from", choices=("auto", "folder"), default="auto",
                   help="vehicle id: auto (sys_uuid, BRD_SERIAL_NUM, board id, else folder) or the folder name")
    p.add_argument("--reports", action="store_true", help="also write a per-flight HTML report under DIR/reports/")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress, only the final summary")
    return p


def _rank_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ekf-audit fleet rank", description="The flights to look at first.")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--top", type=int, default=20, help="how many (0: all; default 20)")
    p.add_argument("--json", action="store_true", help="JSON list: rank, sha256, path, vehicle_id, score, reason")
    return p


def _query_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ekf-audit fleet query", description="Run DuckDB SQL over the fleet tables "
                                "flights, sensors, findings, recommendations, baselines, trends.")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("sql", metavar="SQL")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="rows as a JSON list of objects")
    g.add_argument("--csv", action="store_true", help="rows as CSV")
    return p


def run(args, out=None, err=None) -> ExitCode:
    out, err = streams(out, err)
    argv = list(args.args)
    action = argv.pop(0) if argv and argv[0] in ACTIONS else "run"
    parser = {"run": _run_parser, "rank": _rank_parser, "query": _query_parser}[action]()
    if not argv:
        parser.print_help(err)
        return ExitCode.BAD_INPUT
    try:
        ns = parser.parse_args(argv)
    except SystemExit as exc:      # argparse: --help (0) or a usage error (2)
        return ExitCode(int(exc.code or 0))
    return {"run": _do_run, "rank": _do_rank, "query": _do_query}[action](ns, out, err)


def _store(path: str, err):
    import os

    from ..fleet.store import Store

    if not os.path.isdir(os.path.join(path, "flights")):
        say(err, f"ekf-audit fleet: {path}: not a fleet result folder (no flights/ table; run `ekf-audit fleet "
                 f"PATHS --out {path}` first)")
        return None
    return Store(path)


def _console(stream):
    from rich.console import Console

    console = Console(file=stream, highlight=False)
    if not console.is_terminal:
        console.width = 250    # a redirected table keeps its columns
    return console


def _do_run(ns, out, err) -> ExitCode:
    from ..fleet.run import FleetOptions, run_fleet

    opts = FleetOptions(out=ns.out, workers=ns.workers, memory_limit=ns.memory_limit, timeout_s=ns.timeout_s,
                        scheduler=ns.scheduler, force=ns.force, vehicle_from=ns.vehicle_from, quiet=ns.quiet,
                        reports=ns.reports, config={"include_ground": True} if ns.include_ground else None)
    try:
        summary = run_fleet(ns.paths, opts, progress_stream=err)
    except OSError as exc:    # no scheduler at --scheduler, or the local cluster could not start
        where = f"the scheduler at {ns.scheduler}" if ns.scheduler else "a local Dask cluster"
        say(err, f"ekf-audit fleet: cannot use {where} ({' '.join(str(exc).split())[:200]})")
        return ExitCode.BAD_INPUT
    for line in summary.unmatched:
        say(err, f"error: {line}")
    say(err, summary.text(ns.out))
    return ExitCode.BAD_INPUT if summary.unmatched and not summary.total else ExitCode.OK


def _do_rank(ns, out, err) -> ExitCode:
    from ..fleet.rank import rank

    store = _store(ns.dir, err)
    if store is None:
        return ExitCode.BAD_INPUT
    rows = rank(store, ns.top or None)
    if ns.json:
        say(out, json.dumps([{k: r[k] for k in ("rank", "sha256", "path", "vehicle_id", "score", "reason")}
                             for r in rows], indent=2))
        return ExitCode.OK
    from rich.table import Table

    t = Table("#", "score", "vehicle", "log", "reason", box=None, highlight=False)
    for r in rows:
        t.add_row(str(r["rank"]), f"{r['score']:.1f}", str(r["vehicle_id"]), r["path"], r["reason"])
    _console(out).print(t, markup=False)
    return ExitCode.OK


def _do_query(ns, out, err) -> ExitCode:
    import duckdb

    store = _store(ns.dir, err)
    if store is None:
        return ExitCode.BAD_INPUT
    con = store.connect()
    try:
        cur = con.execute(ns.sql)
        cols = [d[0] for d in cur.description] if cur.description else []
        rows = cur.fetchall() if cols else []
    except duckdb.Error as exc:
        say(err, f"ekf-audit fleet query: {' '.join(str(exc).split())}")
        return ExitCode.BAD_INPUT
    finally:
        con.close()
    if ns.json:
        say(out, json.dumps([dict(zip(cols, r)) for r in rows], indent=2, default=str))
    elif ns.csv:
        import csv

        w = csv.writer(out, lineterminator="\n")
        w.writerow(cols)
        w.writerows(rows)
    else:
        from rich.table import Table

        t = Table(*cols, box=None, highlight=False)
        for r in rows:
            t.add_row(*("" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v)) for v in r))
        _console(out).print(t, markup=False)
    return ExitCode.OK
