"""The fleet's result store: one Parquet file per log per table, DuckDB views over them.

Layout under the output folder ``DIR``::

    DIR/flights/<sha256>.v<S>.parquet          one row: the log, its vehicle, its status
    DIR/sensors/<sha256>.v<S>.parquet          one row per EKF instance x sensor (every scalar)
    DIR/findings/<sha256>.v<S>.parquet         one row per finding, with its fix
    DIR/recommendations/<sha256>.v<S>.parquet  one row per recommended parameter value
    DIR/results/<sha256>.v<S>.json             the ``check --json`` object of the log
    DIR/reports/<sha256>.v<S>.html             its HTML report (``--reports``)
    DIR/findings/_fleet.v<S>.parquet           the fleet findings (baselines, trends), rewritten per run
    DIR/baselines/_fleet.v<S>.parquet, DIR/trends/_fleet.v<S>.parquet

``S`` is the result schema version (:data:`auditor.report.result.SCHEMA_VERSION`): a log is done
when its flights file for the current version exists. Every file is written atomically
(:func:`auditor.atomic.atomic_path`) and the flights file last, so it is the commit mark: a run
killed at any moment leaves whole files only, and a log without its flights file is audited
again (its other files are overwritten under the same names). The DuckDB views show only rows
of logs whose flights file exists, so a half-recorded log is never visible.
"""

from __future__ import annotations

import array
import datetime as dt
import itertools
import json
import math
import operator
import os
from pathlib import Path

from ..atomic import atomic_path, atomic_write
from ..report.result import SCHEMA_VERSION

TABLES = ("flights", "sensors", "findings", "recommendations")
FLEET_NAME = "_fleet"

_T = None   # pyarrow types, filled on first use (pyarrow's import costs 0.1 s)


def _types():
    global _T
    if _T is None:
        import pyarrow as pa
        s, f, i, b = pa.string(), pa.float64(), pa.int64(), pa.bool_()
        ls = pa.list_(pa.string())
        _T = {
            "flights": {
                "sha256": s, "path": s, "size_bytes": i, "format": s, "autopilot": s, "firmware": s,
                "estimator": s, "vehicle_type": s, "hardware": s, "vehicle_id": s, "vehicle_id_source": s,
                "airframe": s, "start_utc": pa.timestamp("us", tz="UTC"), "start_utc_source": s,
                "duration_s": f, "in_air_s": f, "status": s, "findings_fail": i, "findings_warn": i,
                "findings_info": i, "sensors_evaluated": i, "auditor_version": s, "schema_version": i,
                "error": s, "failure": s, "audit_s": f, "worker_pid": i, "worker_peak_rss_mb": f,
                "audited_at": pa.timestamp("us", tz="UTC"), "mtime_ns": i,
            },
            "sensors": {
                "sha256": s, "vehicle_id": s, "airframe": s, "sensor": s, "instance": i, "primary": b,
                "dim": i, "dof": i, "samples": i, "logged_samples": i, "windows": i, "windows_high": i,
                "windows_low": i, "window": i, "verdict": s, "reason": s, "nis_kind": s, "source": s,
                "gate_param": s, "noise_param": s, "delay_param": s, "units": s, "axes": ls, "notes": ls,
                "diagnoses": ls, "rejected_count": i, "rejected_bursts": i, "rate_hz": f, "nis_mean": f,
                "nis_ratio": f, "nis_band_low": f, "nis_band_high": f, "effect": f, "p_high": f, "p_low": f,
                "gate": f, "rejected_fraction": f, "rejected_longest_s": f,
            },
            "findings": {
                "sha256": s, "vehicle_id": s, "airframe": s, "origin": s, "code": s, "name": s,
                "severity": s, "sensor": s, "instance": i, "t_start": f, "t_end": f, "message": s,
                "spans": s, "fix_param": s, "fix_current": f, "fix_suggested": f, "fix_why": s,
            },
            "recommendations": {
                "sha256": s, "vehicle_id": s, "param": s, "current": f, "suggested": f, "why": s,
                "sources": s,
            },
            "baselines": {
                "airframe": s, "sensor": s, "metric": s, "flights": i, "vehicles": i, "median": f, "mad": f,
                "scale": s, "low": f, "high": f, "outliers": i, "values": pa.list_(f),
            },
            "trends": {
                "vehicle_id": s, "sensor": s, "metric": s, "flights": i, "kendall_tau": f, "p_value": f,
                "p_adjusted": f, "tests": i, "theil_sen_slope": f, "scale": s, "fitted_first": f,
                "fitted_last": f, "significant": b, "worse": b, "latest_sha256": s, "shas": ls,
                "values": pa.list_(f),
            },
        }
    return _T


def file_key(sha256: str) -> str:
    return f"{sha256}.v{SCHEMA_VERSION}"


def table_file(out: str | os.PathLike, table: str, name: str) -> Path:
    return Path(out) / table / f"{file_key(name)}.parquet"


# --------------------------------------------------------------------------------------------
# Rows


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _flatten(d: dict, prefix: str = ""):
    """Every scalar of a (nested) sensor record as ``name_sub`` columns; lists of strings stay lists,
    numeric per-axis lists stay in the JSON result."""
    for k, v in d.items():
        name = prefix + k
        if isinstance(v, dict):
            yield from _flatten(v, name + "_")
        elif isinstance(v, (list, tuple)):
            if name == "nis_band" and len(v) == 2:
                yield "nis_band_low", v[0]
                yield "nis_band_high", v[1]
            elif all(isinstance(x, str) for x in v):
                yield name, list(v)
        else:
            yield name, _finite(v)


def sensor_rows(sha: str, flight: dict, result: dict) -> list[dict]:
    rows = []
    for s in result.get("sensors", []):
        row = {"sha256": sha, "vehicle_id": flight.get("vehicle_id"), "airframe": flight.get("airframe")}
        row.update(_flatten(s))
        iv = (s.get("rejected") or {}).get("intervals") or []
        row["rejected_bursts"] = len(iv)                   # derived: spans of consecutive rejected fixes
        row["rejected_longest_s"] = max((i["t_end"] - i["t_start"] for i in iv), default=0.0)
        rows.append(row)
    return rows


def finding_row(sha: str, flight: dict, f: dict, origin: str = "audit") -> dict:
    fix = f.get("fix") or {}
    return {"sha256": sha, "vehicle_id": flight.get("vehicle_id"), "airframe": flight.get("airframe"),
            "origin": origin, "code": f["code"], "name": f.get("name"), "severity": f["severity"],
            "sensor": f.get("sensor"), "instance": f.get("instance"), "t_start": _finite(f.get("t_start")),
            "t_end": _finite(f.get("t_end")), "message": f["message"], "spans": json.dumps(f.get("spans") or []),
            "fix_param": fix.get("param"), "fix_current": _finite(fix.get("current")),
            "fix_suggested": _finite(fix.get("suggested")), "fix_why": fix.get("why")}


def recommendation_rows(sha: str, flight: dict, result: dict) -> list[dict]:
    return [{"sha256": sha, "vehicle_id": flight.get("vehicle_id"), "param": r["param"],
             "current": _finite(r.get("current")), "suggested": _finite(r.get("suggested")),
             "why": r.get("why"), "sources": json.dumps(r.get("from", []))}
            for r in result.get("recommendations", [])]


#: the one table whose columns vary from log to log (every scalar of the sensor record); every
#: other table has exactly its fixed columns, so DuckDB reads it without unifying schemas by
#: name, which holds every file's reader in memory (3,180 flights files: 256 MB against 85 MB)
OPEN_SCHEMA = ("sensors",)
#: the file in a store's folder that says its tables were written so (a store without it is read
#: by name everywhere)
CLOSED_MARK = ".closed-schemas"


def to_table(rows: list[dict], fixed: dict, open_schema: bool = False):
    """A pyarrow table: the fixed columns with their types and, with ``open_schema``, any other
    column typed by its values (bool, float64 for every number, string; lists of strings; a column
    of nulls only is left out)."""
    import pyarrow as pa

    names: dict[str, None] = dict.fromkeys(fixed)
    for r in rows if open_schema else ():
        names.update(dict.fromkeys(r))
    arrays, fields = [], []
    for n in names:
        vals = [r.get(n) for r in rows]
        typ = fixed.get(n)
        if typ is None:
            present = [v for v in vals if v is not None]
            if not present:
                continue
            if all(isinstance(v, bool) for v in present):
                typ = pa.bool_()
            elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
                typ, vals = pa.float64(), [None if v is None else float(v) for v in vals]
            elif all(isinstance(v, list) for v in present):
                typ, vals = pa.list_(pa.string()), [None if v is None else [str(x) for x in v] for v in vals]
            else:
                typ, vals = pa.string(), [None if v is None else (v if isinstance(v, str) else json.dumps(v))
                                          for v in vals]
        arrays.append(to_array(vals, typ))
        fields.append(pa.field(n, typ))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


_EPOCH, _US = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc), dt.timedelta(microseconds=1)


def to_array(values: list, typ):
    """``pa.array(values, type=typ)`` for the store's types (string, float64, int64, bool,
    timestamp[us, UTC], list of strings; None is null), built from its buffers. ``pa.array`` on a
    Python list imports pandas (pyarrow checks every input for a pandas object, importing pandas
    to do so: 0.45 s), and nothing else in the fleet client needs pandas. Values convert as
    ``pa.array`` converts them: a number into a float column, a whole float into an int one
    (2.5 raises), a naive datetime as UTC."""
    import numpy as np
    import pyarrow as pa

    n = len(values)
    nulls = sum(v is None for v in values)
    bitmap = pa.py_buffer(np.packbits(np.array([v is not None for v in values], bool), bitorder="little")) \
        if nulls else None

    def offsets(lengths):
        return pa.py_buffer(array.array("i", itertools.accumulate(lengths, initial=0)))

    if pa.types.is_string(typ):
        data = [b"" if v is None else str.encode(v) for v in values]
        return pa.Array.from_buffers(typ, n, [bitmap, offsets(map(len, data)), pa.py_buffer(b"".join(data))], nulls)
    if pa.types.is_float64(typ):
        data = array.array("d", [0.0 if v is None else v for v in values])
    elif pa.types.is_int64(typ):
        data = array.array("q", [0 if v is None else int(v) if isinstance(v, float) and v.is_integer()
                                 else operator.index(v) for v in values])
    elif pa.types.is_boolean(typ):
        data = np.packbits(np.array([bool(v) for v in values], bool), bitorder="little")
    elif pa.types.is_list(typ):
        child = to_array([x for v in values if v is not None for x in v], typ.value_type)
        return pa.Array.from_buffers(typ, n, [bitmap, offsets(0 if v is None else len(v) for v in values)], nulls,
                                     children=[child])
    elif pa.types.is_timestamp(typ) and typ.unit == "us":     # since 1970 UTC (a naive datetime is UTC)
        data = array.array("q", [0 if v is None else (v.replace(tzinfo=v.tzinfo or dt.timezone.utc) - _EPOCH) // _US
                                 for v in values])
    else:
        raise TypeError(f"no store column of type {typ}")
    return pa.Array.from_buffers(typ, n, [bitmap, pa.py_buffer(data)], nulls)


def write_table(path: Path, table) -> None:
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="snappy")


# --------------------------------------------------------------------------------------------
# The store


#: the tables :meth:`Store.connect` defines: the per-log ones and the fleet-level ones
VIEWS = (*TABLES, "baselines", "trends")


class Store:
    """The output folder; the client is its only writer."""

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        for t in TABLES + ("results", "baselines", "trends", "reports"):
            (self.out / t).mkdir(parents=True, exist_ok=True)
        mark = self.out / CLOSED_MARK
        if not mark.exists() and not any((self.out / "flights").glob("*.parquet")):
            mark.touch()        # a new store: only OPEN_SCHEMA tables have other columns than the fixed
        #: tables outside OPEN_SCHEMA have exactly their fixed columns (else: a store written before)
        self.closed = mark.exists()

    def _read(self, con, table: str) -> str:
        """The DuckDB source over a table's files. A table of one schema is one ``read_parquet``;
        an open one (or any, in a store written before the tables were closed) is a union by name
        of one ``read_parquet`` per group of files with the same columns. DuckDB's own
        ``union_by_name`` holds every file's reader in memory, 0.23 MB per file (3,180 sensors
        files: 741 MB), where grouping reads the footers once in about 80 MB."""
        glob = _glob(self.out, table)
        if self.closed and table not in OPEN_SCHEMA:
            return f"read_parquet({_sql(glob)})"
        groups = con.execute(
            "SELECT list(file_name ORDER BY file_name) FROM (SELECT file_name, string_agg(name || ':' || "
            f"duckdb_type, ',' ORDER BY column_id) AS cols FROM parquet_schema({_sql(glob)}) GROUP BY file_name) "
            "GROUP BY cols ORDER BY min(file_name)").fetchall()
        parts = [f"SELECT * FROM read_parquet([{', '.join(_sql(f) for f in files)}])" for (files,) in groups]
        return "(" + " UNION ALL BY NAME ".join(parts) + ")"

    def remove_stale_parts(self) -> int:
        """Delete the temporary files a killed run left (``.<name>.<random>.part``; never visible to
        the views). Only the run that owns the folder calls this: one run per folder at a time."""
        n = 0
        for t in TABLES + ("results", "baselines", "trends", "reports"):
            for p in (self.out / t).glob(".*.part"):
                p.unlink(missing_ok=True)
                n += 1
        return n

    def has(self, sha: str) -> bool:
        return table_file(self.out, "flights", sha).exists()

    def recorded(self) -> dict[str, str]:
        """sha256 -> status of every log recorded under the current schema version."""
        files = list((self.out / "flights").glob(f"*.v{SCHEMA_VERSION}.parquet"))
        if not files:
            return {}
        con = _duckdb()
        rows = con.execute(f"SELECT sha256, status FROM {self._read(con, 'flights')}").fetchall()
        con.close()
        return dict(rows)

    def recorded_files(self) -> dict[tuple[str, int, int], tuple[str, str]]:
        """(path, size, mtime_ns) -> (sha256, status) of every log recorded under the current schema
        version with its file's modification time."""
        files = list((self.out / "flights").glob(f"*.v{SCHEMA_VERSION}.parquet"))
        if not files:
            return {}
        con = _duckdb()
        try:
            src = self._read(con, "flights")
            if "mtime_ns" not in {r[0] for r in con.execute(f"DESCRIBE SELECT * FROM {src}").fetchall()}:
                return {}
            rows = con.execute(f"SELECT path, size_bytes, mtime_ns, sha256, status FROM {src} "
                               "WHERE mtime_ns IS NOT NULL AND size_bytes IS NOT NULL").fetchall()
        finally:
            con.close()
        return {(p, int(n), int(m)): (sha, st) for p, n, m, sha, st in rows}

    def write_log(self, payload: dict, audited_at) -> str:
        """Write one log's four tables and its JSON result; the flights file last (the commit mark)."""
        T = _types()
        flight = dict(payload["flight"], audited_at=audited_at)
        result = payload["result"]
        sha = flight["sha256"]
        write_table(table_file(self.out, "sensors", sha), to_table(sensor_rows(sha, flight, result), T["sensors"], True))
        write_table(table_file(self.out, "findings", sha),
                    to_table([finding_row(sha, flight, f) for f in result.get("findings", [])], T["findings"]))
        write_table(table_file(self.out, "recommendations", sha),
                    to_table(recommendation_rows(sha, flight, result), T["recommendations"]))
        with atomic_write(self.out / "results" / f"{file_key(sha)}.json") as fh:
            from ..report.result import to_json
            fh.write(to_json(result, indent=None) + "\n")   # compact: the C encoder, ~20x faster
        if payload.get("report_html"):
            with atomic_write(self.out / "reports" / f"{file_key(sha)}.html") as fh:
                fh.write(payload["report_html"])
        write_table(table_file(self.out, "flights", sha), to_table([flight], T["flights"]))
        return sha

    def write_fleet(self, table: str, rows: list[dict], fixed: dict | None = None) -> None:
        """The fleet-level rows of one table (fleet findings, baselines, trends), replaced as a whole."""
        fixed = fixed if fixed is not None else _types().get(table, {})
        write_table(table_file(self.out, table, FLEET_NAME), to_table(rows, fixed))

    def connect(self, tables: tuple = VIEWS, memory: tuple = ()):
        """A DuckDB connection with the views ``flights``, ``sensors``, ``findings``,
        ``recommendations`` (rows of recorded logs only), ``baselines`` and ``trends``.

        ``tables``: define only these (``flights`` always). ``memory``: load these into memory once
        (temporary tables of the same names) instead, for tables queried several times. Defining a
        view reads every file's footer and each query through it reads the files again: a
        per-file cost, 1-4 ms with thousands of logs, that a query's projection keeps small
        (measured on 3,180 logs: all sensor columns 10 s, two of them 3 s)."""
        con = _duckdb()
        self.define(con, ("flights", *tables), memory)
        return con

    def define(self, con, tables: tuple, memory: tuple = ()) -> None:
        """Define ``tables`` (again) on an open :meth:`connect` connection, as :meth:`connect` does
        (``flights`` only when named, and first). The page reads the fleet tables the analysis
        has just rewritten over the analysis's own connection: a new one costs 0.2 s at 45 logs
        (DuckDB's start, the flights table, the footers of every sensors file)."""
        for t in (t for t in VIEWS if t in tables):
            if any((self.out / t).glob(f"*.v{SCHEMA_VERSION}.parquet")):
                src = self._read(con, t)
                kind = "TEMP TABLE" if t in memory else "VIEW"
                con.execute(f"CREATE OR REPLACE {kind} {t} AS SELECT * FROM {src} "
                            + ("" if t in ("flights", "baselines", "trends") else
                               "WHERE sha256 IN (SELECT sha256 FROM flights)"))
            else:
                cols = ", ".join(f"NULL::{_duck(typ)} AS {n}" for n, typ in _types().get(t, {"sha256": None}).items())
                con.execute(f"CREATE OR REPLACE VIEW {t} AS SELECT {cols} WHERE false")


def hold(con, table: str, columns) -> None:
    """Replace the view ``table`` on ``con`` by a temporary table of those of ``columns`` it has,
    for a run of queries that each need some of them: every query through the view opens every
    file again, so the files are read once instead of once per query."""
    wanted = set(columns)
    keep = ", ".join(f'"{r[0]}"' for r in con.execute(f"DESCRIBE {table}").fetchall() if r[0] in wanted)
    con.execute(f"CREATE OR REPLACE TEMP TABLE {table}_held AS SELECT {keep} FROM {table}")
    con.execute(f"DROP VIEW {table}")
    con.execute(f"ALTER TABLE {table}_held RENAME TO {table}")


def _duckdb():
    """A DuckDB connection for reading the store. Rows come in no particular order unless the
    query orders them: keeping the files' order holds their rows in memory as they are read
    (a table of 3,180 flights files: 764 MB against 191 MB without). No progress bar: DuckDB's
    own would print into ``fleet query``'s output."""
    import duckdb

    con = duckdb.connect()
    con.execute("SET enable_progress_bar = false")
    con.execute("SET preserve_insertion_order = false")
    return con


def records(con, query: str) -> list[dict]:
    """The rows of a DuckDB query as dicts of column name -> value. Plain rows, not ``.df()``: the
    fleet client (run, analysis, page, ranking) never imports pandas (0.45 s of a run's fixed cost)."""
    cur = con.execute(query)
    names = [d[0] for d in cur.description]
    return [dict(zip(names, r)) for r in cur.fetchall()]


def _sql(text: str) -> str:
    """A SQL string literal (a path may hold a quote)."""
    return "'" + text.replace("'", "''") + "'"


def _glob(out: Path, table: str) -> str:
    return str(out / table / f"*.v{SCHEMA_VERSION}.parquet")


def _duck(typ) -> str:
    import pyarrow as pa

    if typ is None or pa.types.is_string(typ):
        return "VARCHAR"
    if pa.types.is_timestamp(typ):
        return "TIMESTAMPTZ"
    if pa.types.is_list(typ):
        return "DOUBLE[]" if pa.types.is_floating(typ.value_type) else "VARCHAR[]"
    return {"int64": "BIGINT", "double": "DOUBLE", "bool": "BOOLEAN"}[str(typ)]
