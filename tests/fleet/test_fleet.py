"""Fleet screening on a real Dask cluster (LocalCluster, and dask scheduler/worker processes).

The fleet is simulated: vehicles V1, V2 (PX4) and V4 (ArduPilot) fly healthy; V3's GNSS velocity
noise grows flight after flight (its first flight healthy, then the true noise 1.6x ... 3.0x what
the filter is told, over 8 flights: with n flights the smallest Mann-Kendall p is 2/n!, and 8 are
needed to pass Benjamini-Hochberg over the ~30 vehicle x sensor x metric tests), so the ranking, the outlier and the trend findings must point at V3's later
flights and at nothing else on gnss_vel.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import pyarrow.parquet as pq
import pytest

from auditor.fleet.run import FleetOptions, run_fleet
from auditor.fleet.store import Store, table_file
from auditor.report.result import SCHEMA_VERSION

from conftest import REPO, real_log_path

FLIGHTS = 6
V3_FACTORS = [None, 1.6, 1.8, 2.0, 2.2, 2.4, 2.7, 3.0]   # flight i of V3: true / claimed GNSS velocity sigma
N_LOGS = 3 * FLIGHTS + len(V3_FACTORS)
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _simulate(path: Path, scenario="healthy", seed=0, **knobs):
    from auditor.sim import simulate
    simulate(scenario, str(path), fmt="dataflash" if path.suffix == ".bin" else "ulog", duration=60, seed=seed,
             truth_json=False, **knobs)


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fleet_logs")
    for v, ext in ((1, ".ulg"), (2, ".ulg"), (3, ".ulg"), (4, ".bin")):
        (root / f"V{v}").mkdir()
        for i in range(len(V3_FACTORS) if v == 3 else FLIGHTS):
            p = root / f"V{v}" / f"flight_{i + 1:02d}{ext}"
            if v == 3 and V3_FACTORS[i]:
                _simulate(p, "overconfident", seed=300 + i, sensor="gnss_vel", factor=V3_FACTORS[i])
            else:
                _simulate(p, seed=100 * v + i)
    (root / "V1" / "notes.txt").write_text("not a log")       # skipped: neither a log nor named like one
    return root


@pytest.fixture(scope="module")
def fleet_run(fleet_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet_out")
    summary = run_fleet([str(fleet_dir)], FleetOptions(out=str(out), workers=2, vehicle_from="folder", quiet=True))
    return out, summary


def _con(out):
    return Store(out).connect()


def test_every_log_once_with_identity(fleet_run, fleet_dir):
    out, summary = fleet_run
    assert (summary.total, summary.audited, summary.n_failed, summary.workers) == (N_LOGS, N_LOGS, 0, 2)
    con = _con(out)
    n, distinct = con.execute("SELECT count(*), count(DISTINCT sha256) FROM flights").fetchone()
    assert n == distinct == N_LOGS
    rows = con.execute("SELECT vehicle_id, vehicle_id_source, format, count(*) FROM flights GROUP BY ALL "
                       "ORDER BY 1").fetchall()
    assert rows == [("V1", "folder", "ulog", 6), ("V2", "folder", "ulog", 6), ("V3", "folder", "ulog", 8),
                    ("V4", "folder", "dataflash", 6)]
    # the simulated DataFlash logs carry a GPS week/time: a UTC start; the simulated ULogs do not
    assert con.execute("SELECT count(*) FROM flights WHERE start_utc IS NOT NULL").fetchone()[0] == 6
    # the example query of the issue runs
    got = con.execute("SELECT vehicle_id, sensor, median(effect) FROM sensors GROUP BY ALL").fetchall()
    assert {(v, s) for v, s, _ in got} >= {("V3", "gnss_vel"), ("V4", "gnss_vel")}


def test_ranking_points_at_the_degrading_vehicle(fleet_run):
    from auditor.fleet.rank import rank

    out, _ = fleet_run
    ranked = rank(Store(out))
    top = [(r["vehicle_id"], Path(r["path"]).name) for r in ranked[:7]]
    assert set(top) == {("V3", f"flight_{i:02d}.ulg") for i in range(2, 9)}
    assert top[0] == ("V3", "flight_08.ulg")                  # the largest injected factor ranks first
    assert "gnss_vel" in ranked[0]["reason"] and "overconfident" in ranked[0]["reason"]
    # the CLI gives the same list as JSON
    cp = subprocess.run([sys.executable, "-m", "auditor", "fleet", "rank", str(out), "--top", "5", "--json"],
                        capture_output=True, text=True, env=ENV, check=True)
    js = json.loads(cp.stdout)
    assert [j["sha256"] for j in js] == [r["sha256"] for r in ranked[:5]]
    assert set(js[0]) == {"rank", "sha256", "path", "vehicle_id", "score", "reason"}


def test_outlier_and_trend_findings(fleet_run):
    out, _ = fleet_run
    con = _con(out)
    fleet = con.execute("SELECT f.code, f.vehicle_id, f.sensor, f.severity, fl.path, f.message FROM findings f "
                        "JOIN flights fl USING (sha256) WHERE f.origin = 'fleet'").fetchall()
    trend = [r for r in fleet if r[0] == "FLT201" and r[2] == "gnss_vel"]
    assert [(r[1], Path(r[4]).name, r[3]) for r in trend] == [("V3", "flight_08.ulg", "warn")]
    assert "rising over the last 8 flights" in trend[0][5]
    outliers = {(r[1], Path(r[4]).name) for r in fleet if r[0] == "FLT101" and r[2] == "gnss_vel"}
    # the largest factors (effect ~ factor^2 = 5.8 ... 9) stand out from the other quadrotor flights
    assert {("V3", f"flight_{i:02d}.ulg") for i in (6, 7, 8)} <= outliers
    assert {v for v, _ in outliers} == {"V3"}
    # the trend table holds every tested vehicle x sensor, with BH-adjusted p-values >= the raw ones
    rows = con.execute("SELECT vehicle_id, sensor, p_value, p_adjusted, significant FROM trends "
                       "WHERE metric = 'effect'").fetchall()
    assert {(v, s) for v, s, *_ in rows} >= {(v, "gnss_vel") for v in ("V1", "V2", "V3", "V4")}
    assert all(q >= p for _, _, p, q, _ in rows)
    assert [v for v, s, _, _, sig in rows if s == "gnss_vel" and sig] == ["V3"]
    # the ArduPilot copter has its own baseline group, not mixed with the PX4 quadrotors
    groups = con.execute("SELECT airframe, flights FROM baselines WHERE sensor = 'gnss_vel' AND metric = 'effect' "
                         "ORDER BY 1").fetchall()
    assert [n for _, n in groups] == [FLIGHTS, N_LOGS - FLIGHTS]


def test_parquet_matches_check_json(fleet_run, fleet_dir):
    out, _ = fleet_run
    log = fleet_dir / "V3" / "flight_07.ulg"
    cp = subprocess.run([sys.executable, "-m", "auditor", "check", str(log), "--json", "-", "-q"],
                        capture_output=True, text=True, env=ENV, check=True)
    ref = json.loads(cp.stdout)
    sha = ref["log"]["sha256"]
    assert json.loads((out / "results" / f"{sha}.v{SCHEMA_VERSION}.json").read_text()) == ref
    sensors = pq.read_table(table_file(out, "sensors", sha)).to_pylist()
    assert len(sensors) == len(ref["sensors"])
    by_key = {(s["sensor"], s["instance"]): s for s in sensors}
    for s in ref["sensors"]:
        row = by_key[(s["sensor"], s["instance"])]
        for k in ("verdict", "effect", "nis_mean", "samples", "windows_high", "p_high", "diagnoses"):
            assert row[k] == s[k], (s["sensor"], k)
        assert row["rejected_count"] == s["rejected"]["count"]
        assert row["nis_band_low"] == s["nis_band"][0]
    findings = pq.read_table(table_file(out, "findings", sha)).to_pylist()
    assert [(f["code"], f["sensor"], f["message"], f["fix_param"], f["fix_suggested"]) for f in findings] == \
        [(f["code"], f["sensor"], f["message"], (f["fix"] or {}).get("param"), (f["fix"] or {}).get("suggested"))
         for f in ref["findings"]]
    recs = pq.read_table(table_file(out, "recommendations", sha)).to_pylist()
    assert [(r["param"], r["suggested"]) for r in recs] == [(r["param"], r["suggested"]) for r in ref["recommendations"]]
    flight = pq.read_table(table_file(out, "flights", sha)).to_pylist()[0]
    assert (flight["status"], flight["findings_fail"]) == (ref["status"],
                                                          sum(f["severity"] == "fail" for f in ref["findings"]))


def test_query_cli_json_and_csv(fleet_run):
    out, _ = fleet_run
    sql = "SELECT vehicle_id, count(*) AS n FROM flights GROUP BY ALL ORDER BY 1"
    cp = subprocess.run([sys.executable, "-m", "auditor", "fleet", "query", str(out), sql, "--json"],
                        capture_output=True, text=True, env=ENV, check=True)
    counts = {1: FLIGHTS, 2: FLIGHTS, 3: len(V3_FACTORS), 4: FLIGHTS}
    assert json.loads(cp.stdout) == [{"vehicle_id": f"V{i}", "n": n} for i, n in counts.items()]
    cp = subprocess.run([sys.executable, "-m", "auditor", "fleet", "query", str(out), sql, "--csv"],
                        capture_output=True, text=True, env=ENV, check=True)
    assert cp.stdout.splitlines() == ["vehicle_id,n"] + [f"V{i},{n}" for i, n in counts.items()]
    cp = subprocess.run([sys.executable, "-m", "auditor", "fleet", "query", str(out), "SELECT nope FROM flights"],
                        capture_output=True, text=True, env=ENV)
    assert cp.returncode == 2 and len(cp.stderr.strip().splitlines()) == 1 and "nope" in cp.stderr


def test_connect_memory_tables_hold_the_views_rows(fleet_run):
    """The analysis and the page load some tables into memory: the same rows as the views."""
    import duckdb
    import pandas as pd

    out, _ = fleet_run
    views = Store(out).connect()
    mem = Store(out).connect(("sensors", "findings"), memory=("flights", "sensors", "findings"))
    for t in ("flights", "sensors", "findings"):
        q = f"SELECT * FROM {t} ORDER BY ALL"
        pd.testing.assert_frame_equal(mem.execute(q).df(), views.execute(q).df())
    kinds = dict(mem.execute("SELECT table_name, table_type FROM information_schema.tables").fetchall())
    assert kinds == {"flights": "LOCAL TEMPORARY", "sensors": "LOCAL TEMPORARY", "findings": "LOCAL TEMPORARY"}
    with pytest.raises(duckdb.CatalogException):
        mem.execute("SELECT * FROM recommendations")          # not asked for
    # DuckDB's own progress bar (queries over 2 s) would print into `fleet query --json`
    assert views.execute("SELECT current_setting('enable_progress_bar')").fetchone()[0] is False


def test_held_sensors_are_the_views_columns_read_once(fleet_run, tmp_path):
    """``hold`` (the fleet run's analysis, ranking and page share one read of the sensors files):
    the asked columns the view has, its rows exactly, and no file opened again afterwards."""
    import pandas as pd

    from auditor.fleet.store import hold

    out, _ = fleet_run
    copy = tmp_path / "store"
    shutil.copytree(out, copy)
    cols = ("sha256", "sensor", "primary", "effect", "no_such_column")
    view = Store(copy).connect(("sensors",))
    held = Store(copy).connect(("sensors",))
    hold(held, "sensors", cols)
    shutil.rmtree(copy / "sensors")                      # the held table needs no file any more
    q = 'SELECT sha256, sensor, "primary", effect FROM sensors ORDER BY ALL'
    assert [r[0] for r in held.execute("DESCRIBE sensors").fetchall()] == ["sha256", "sensor", "primary", "effect"]
    got = held.execute(q).df()
    assert len(got) > N_LOGS
    shutil.copytree(out / "sensors", copy / "sensors")
    pd.testing.assert_frame_equal(got, view.execute(q).df())


def test_ranking_ties_are_ordered_the_same_every_time(fleet_run, tmp_path):
    """Flights of equal score and path (a file recorded again under new content) rank by sha256,
    whatever order DuckDB reads the files in: here copies of one flight whose files are named in
    the reverse order of the keys they hold."""
    import pyarrow as pa

    from auditor.fleet.rank import rank
    from auditor.fleet.store import TABLES

    out, _ = fleet_run
    copy = tmp_path / "store"
    shutil.copytree(out, copy)
    # a flight without fleet findings (those are in the fleet's own file, not copied with it)
    top = _con(copy).execute("SELECT min(sha256) FROM flights WHERE sha256 NOT IN "
                             "(SELECT sha256 FROM findings WHERE origin = 'fleet')").fetchone()[0]
    shas = sorted([top, *(f"{k:x}{top[1:]}" for k in (3, 6, 9, 12) if f"{k:x}" != top[0])])
    tables = {t: pq.read_table(table_file(copy, t, top)) for t in TABLES if table_file(copy, t, top).exists()}
    for name, key in zip(shas, reversed(shas)):           # file order = reversed key order
        for t, tab in tables.items():
            tab = tab.set_column(tab.schema.get_field_index("sha256"), "sha256",
                                 pa.array([key] * tab.num_rows, pa.string()))
            pq.write_table(tab, table_file(copy, t, name))
    for _ in range(3):
        tied = [r for r in rank(Store(copy)) if r["sha256"][1:] == top[1:]]    # the flight and its copies
        assert len(tied) == len(shas) and len({(r["score"], r["path"]) for r in tied}) == 1   # a tie indeed
        assert [r["sha256"] for r in tied] == shas
        assert [r["rank"] for r in tied] == list(range(tied[0]["rank"], tied[0]["rank"] + len(shas)))


def test_closed_schemas_and_a_store_written_before(tmp_path):
    """Every table but sensors is written with exactly its fixed columns (read without unifying
    names); a store written before that (no marker) is still read by name."""
    import pyarrow as pa

    from auditor.fleet.store import OPEN_SCHEMA, _types

    new = Store(tmp_path / "new")
    assert new.closed and OPEN_SCHEMA == ("sensors",)
    sha = "cd" * 32
    flight = {"sha256": sha, "path": "/x/a.ulg", "vehicle_id": "V9", "vehicle_id_source": "folder",
              "status": "error", "error": "/x/a.ulg: not a log", "failure": "unreadable", "schema_version": 1,
              "not_a_column": 7}
    new.write_log({"flight": flight, "result": {"status": "error", "sensors": [], "findings": [],
                                                "recommendations": []}}, None)
    assert pq.read_schema(table_file(new.out, "flights", sha)).names == list(_types()["flights"])
    old_dir = tmp_path / "the pilot's old store"      # a quote in the path: SQL literals escaped
    (old_dir / "flights").mkdir(parents=True)
    pq.write_table(pa.table({"sha256": ["ef" * 32], "path": ["/x/b.ulg"], "status": ["pass"]}),
                   table_file(old_dir, "flights", "ef" * 32))
    shutil.copy(table_file(new.out, "flights", sha), table_file(old_dir, "flights", sha))
    old = Store(old_dir)
    assert not old.closed and not (old_dir / ".closed-schemas").exists()
    rows = old.connect().execute("SELECT path, status, vehicle_id FROM flights ORDER BY path").fetchall()
    assert rows == [("/x/a.ulg", "error", "V9"), ("/x/b.ulg", "pass", None)]
    assert old.recorded() == {sha: "error", "ef" * 32: "pass"}


def test_fleet_page_is_self_contained_and_escaped(fleet_run):
    out, _ = fleet_run
    html = (out / "index.html").read_text()
    assert "flight_06.ulg" in html and "FLT201" in html and "<svg" in html
    for ref in ("http://", "https://", "//cdn", "<script", "<link"):
        assert ref not in html.replace('xmlns="http://www.w3.org/2000/svg"', "")
    # every ranked flight links to its JSON result, which exists
    import re
    links = re.findall(r'href="(results/[0-9a-f]{64}\.v\d+\.json)"', html)
    assert len(set(links)) == N_LOGS and all((out / link).exists() for link in links)


def test_page_escapes_log_strings(tmp_path):
    from auditor.fleet.page import write_page

    store = Store(tmp_path)
    evil = "<script>alert(1)</script>"
    flight = {"sha256": "ab" * 32, "path": f"/x/{evil}.ulg", "vehicle_id": evil, "vehicle_id_source": "folder",
              "status": "error", "error": f"/x/{evil}.ulg: not a log", "failure": "unreadable", "schema_version": 1}
    store.write_log({"flight": flight, "result": {"status": "error", "sensors": [], "findings": [],
                                                  "recommendations": []}}, None)
    html = Path(write_page(store)).read_text()
    assert evil not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    # one unreadable flight: no baseline and no trend, and the page says why instead of empty tables
    assert html.count("Not evaluated: a") == 2 and "one airframe and sensor is 0." in html


def test_resume_skips_done_and_force_reaudits(fleet_run, fleet_dir, tmp_path):
    out, _ = fleet_run
    again = run_fleet([str(fleet_dir)], FleetOptions(out=str(out), workers=2, vehicle_from="folder", quiet=True))
    assert (again.audited, again.skipped, again.workers) == (0, N_LOGS, 0)   # no cluster started at all
    # a new log in a copy of the results: only it is audited
    out2 = tmp_path / "out2"
    shutil.copytree(out, out2)
    logs = tmp_path / "logs"
    shutil.copytree(fleet_dir / "V1", logs / "V1")
    _simulate(logs / "V1" / "flight_07.ulg", seed=107)
    more = run_fleet([str(logs)], FleetOptions(out=str(out2), workers=1, vehicle_from="folder", quiet=True))
    assert (more.audited, more.skipped) == (1, FLIGHTS)
    forced = run_fleet([str(logs / "V1")], FleetOptions(out=str(out2), workers=1, vehicle_from="folder",
                                                       quiet=True, force=True))
    assert forced.audited == FLIGHTS + 1
    n, d = _con(out2).execute("SELECT count(*), count(DISTINCT sha256) FROM flights").fetchone()
    assert n == d == N_LOGS + 1


def test_bad_logs_fail_alone(fleet_dir, tmp_path):
    """A truncated, a corrupt, a non-log and an empty 'log' among good ones: one row each, the statuses
    `check --json` gives for the same files, and the good logs audited."""
    logs = tmp_path / "mixed"
    logs.mkdir()
    good = [fleet_dir / "V1" / "flight_01.ulg", fleet_dir / "V4" / "flight_01.bin"]
    for g in good:
        shutil.copy(g, logs / g.name)
    data = good[0].read_bytes()
    (logs / "truncated.ulg").write_bytes(data[: len(data) // 3])
    (logs / "corrupt.ulg").write_bytes(data[:4000] + os.urandom(200_000))
    (logs / "text.bin").write_text("this is not a DataFlash log\n")
    (logs / "empty.ulg").write_bytes(b"")
    shutil.copy(real_log_path("px4-ulog-rs__corrupt_actuator_armed_wrong_size.ulg"), logs / "real_corrupt.ulg")
    out = tmp_path / "out"
    s = run_fleet([str(logs)], FleetOptions(out=str(out), workers=2, quiet=True, analyse=False))
    assert s.total == 7 and s.audited + s.n_failed == 7
    con = _con(out)
    got = dict(con.execute("SELECT regexp_extract(path, '[^/]+$'), status FROM flights").fetchall())
    assert len(got) == 7
    for name, status in got.items():
        cp = subprocess.run([sys.executable, "-m", "auditor", "check", str(logs / name), "--json", "-", "-q"],
                            capture_output=True, text=True, env=ENV)
        assert json.loads(cp.stdout)["status"] == status, name
    assert got["text.bin"] == got["empty.ulg"] == "error"
    err = con.execute("SELECT error FROM flights WHERE path LIKE '%text.bin'").fetchone()[0]
    assert "text.bin" in err and "\n" not in err
    assert {got["flight_01.ulg"], got["flight_01.bin"]} <= {"pass", "warn", "fail"}


def test_crash_hang_and_memory_hog_recorded_others_complete(fleet_dir, tmp_path):
    from fleet_faults import faulty_audit

    logs = tmp_path / "logs"
    logs.mkdir()
    names = ["crash.ulg", "hang.ulg", "hog.ulg", "a.ulg", "b.ulg", "c.bin", "d.bin"]
    srcs = [fleet_dir / "V1" / f"flight_0{i}.ulg" for i in range(1, 6)] + [fleet_dir / "V4" / "flight_01.bin",
                                                                         fleet_dir / "V4" / "flight_02.bin"]
    for n, src in zip(names, srcs):
        shutil.copy(src, logs / n)
    task = functools.partial(faulty_audit, crash=("crash.ulg",), hang=("hang.ulg",), hog=("hog.ulg",))
    # timeout 30 s: far above an innocent log's audit (~1 s) even on a loaded 2-core machine
    out = tmp_path / "out"
    # two workers: a bystander can be handed to a worker just as another log's crash or a timeout
    # restart takes it down; such a log is judged again alone at the end, so it must still complete
    s = run_fleet([str(logs)], FleetOptions(out=str(out), workers=2, memory_limit="700MiB", timeout_s=30,
                                            quiet=True, analyse=False), task=task)
    got = {Path(p).name: (st, fail, err) for p, st, fail, err in
           _con(out).execute("SELECT path, status, failure, error FROM flights").fetchall()}
    assert len(got) == 7
    assert got["crash.ulg"][:2] == ("failed", "killed") and "died" in got["crash.ulg"][2]
    assert got["hog.ulg"][:2] == ("failed", "killed")
    assert got["hang.ulg"][:2] == ("failed", "timeout") and "30 s" in got["hang.ulg"][2]
    for n in ("a.ulg", "b.ulg", "c.bin", "d.bin"):
        assert got[n][0] in ("pass", "warn", "fail") and got[n][1] is None, (n, got[n])
    assert dict(s.failed) == {"killed": 2, "timeout": 1}
    # failures that depend on the machine are tried again by the next run; the others stay done
    again = run_fleet([str(logs)], FleetOptions(out=str(out), workers=1, quiet=True, analyse=False))
    assert (again.audited, again.skipped) == (3, 4)
    n, d = _con(out).execute("SELECT count(*), count(DISTINCT sha256) FROM flights WHERE status <> 'failed'").fetchone()
    assert n == d == 7


def test_worker_killed_during_a_task_is_retried(fleet_dir, tmp_path):
    import psutil

    from fleet_faults import faulty_audit

    logs = tmp_path / "logs"
    shutil.copytree(fleet_dir / "V4", logs)
    marks = tmp_path / "marks"
    marks.mkdir()
    task = functools.partial(faulty_audit, pause=("flight_03.bin",), marker_dir=str(marks))
    killed = []

    def killer():
        while not killed:
            for m in marks.iterdir():
                pid = int(m.read_text() or 0)
                if pid:
                    psutil.Process(pid).kill()          # SIGKILL the worker process mid-task
                    killed.append(pid)
                    return
            time.sleep(0.05)

    import threading
    th = threading.Thread(target=killer, daemon=True)
    th.start()
    s = run_fleet([str(logs)], FleetOptions(out=str(tmp_path / "out"), workers=2, quiet=True, analyse=False),
                  task=task)
    th.join(5)
    assert len(killed) == 1 and len(list(marks.iterdir())) == 2     # ran twice: killed once, then retried
    assert (s.audited, s.n_failed) == (FLIGHTS, 0)
    pid = _con(tmp_path / "out").execute("SELECT worker_pid FROM flights WHERE path LIKE '%flight_03.bin'").fetchone()
    assert pid[0] != killed[0]                                      # its result came from the retry


def _children(pid):
    import psutil
    try:
        return [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def test_sigkilled_client_then_resume_every_log_exactly_once(fleet_dir, tmp_path):
    import psutil

    out = tmp_path / "out"
    logs = [str(fleet_dir / "V1"), str(fleet_dir / "V4")]
    n_logs = 2 * FLIGHTS
    cmd = [sys.executable, "-m", "auditor", "fleet", *logs, "--out", str(out), "--workers", "2",
           "--vehicle-from", "folder", "-q"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "flights").glob("*.parquet"))) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    kids = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = len(list((out / "flights").glob("*.parquet")))
    assert 5 <= first < n_logs
    # no partial file under a final name: every visible Parquet file reads back whole
    for f in out.glob("*/*.parquet"):
        pq.read_table(f)
    # the workers do not outlive their client
    deadline = time.monotonic() + 30
    while any(psutil.pid_exists(k) and psutil.Process(k).status() != psutil.STATUS_ZOMBIE for k in kids) \
            and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if psutil.pid_exists(k) and psutil.Process(k).status() != psutil.STATUS_ZOMBIE]
    s = run_fleet(logs, FleetOptions(out=str(out), workers=2, vehicle_from="folder", quiet=True, analyse=False))
    assert s.skipped >= first and s.audited + s.skipped == n_logs
    con = duckdb.connect()
    for table in ("flights", "sensors", "findings"):
        n_files = len(list((out / table).glob(f"*.v{SCHEMA_VERSION}.parquet")))
        assert n_files == n_logs, table
    n, d = con.execute(f"SELECT count(*), count(DISTINCT sha256) FROM read_parquet('{out}/flights/*.parquet')").fetchone()
    assert n == d == n_logs
    # each log's sensors come from one file only
    dup = con.execute(f"SELECT count(*) FROM (SELECT sha256, sensor, instance, count(*) c FROM "
                      f"read_parquet('{out}/sensors/*.parquet', union_by_name=true) GROUP BY ALL HAVING c > 1)").fetchone()
    assert dup[0] == 0
    assert not list(out.glob("*/.*.part"))


def test_ctrl_c_in_a_terminal_stops_the_run_in_one_line(fleet_dir, tmp_path):
    """Ctrl-C in a terminal signals the whole process group (client, fork server, workers): the run
    exits 130 with one line and no worker's traceback, leaves no process behind and no partial file."""
    import psutil

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "auditor", "fleet", str(fleet_dir), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)            # its own group, as a shell gives a job
    deadline = time.monotonic() + 120
    while not list((out / "flights").glob("*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.05)
    kids = _children(proc.pid)
    assert kids                                               # the cluster was up
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "ekf-audit: interrupted"
    deadline = time.monotonic() + 30
    while [k for k in kids if psutil.pid_exists(k)] and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if psutil.pid_exists(k) and psutil.Process(k).status() != psutil.STATUS_ZOMBIE]
    for f in out.glob("*/*.parquet"):
        pq.read_table(f)
    assert not list(out.glob("*/.*.part"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_existing_cluster_via_scheduler_address(fleet_dir, tmp_path):
    """A real `dask scheduler` and `dask worker` as processes on 127.0.0.1; the fleet connects by address."""
    port = _free_port()
    env = {**ENV, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1",
           "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0", "DASK_DISTRIBUTED__WORKER__MEMORY__PAUSE": "False"}
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                               "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                               "--memory-limit", "2GB", "--local-directory", str(tmp_path / "w")],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        from distributed import Client
        with Client(f"tcp://127.0.0.1:{port}", timeout="60s") as c:
            c.wait_for_workers(1, timeout=60)
        out = tmp_path / "out"
        cp = subprocess.run([sys.executable, "-m", "auditor", "fleet", "run", str(fleet_dir / "V4"), "--out", str(out),
                             "--scheduler", f"tcp://127.0.0.1:{port}", "-q"],
                            capture_output=True, text=True, env=ENV, timeout=300)
        assert cp.returncode == 0, cp.stderr
        assert f"{FLIGHTS} audited" in cp.stderr and "1 worker(s)" in cp.stderr
        pids = {r[0] for r in _con(out).execute("SELECT worker_pid FROM flights").fetchall()}
        assert pids and pids <= set(_children(worker.pid))       # the external worker did the audits
    finally:
        for p in (worker, sched):
            p.terminate()
        for p in (worker, sched):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_discovery_by_content_and_globs(fleet_dir, tmp_path):
    from auditor.fleet.discover import discover

    d = tmp_path / "d"
    d.mkdir()
    shutil.copy(fleet_dir / "V4" / "flight_01.bin", d / "renamed.dat")      # a log under another name
    (d / "readme.md").write_text("hello")
    (d / "broken.ulg").write_text("hello")                               # named like a log: reported
    cands, unmatched = discover([str(d), str(fleet_dir / "V1" / "*.ulg"), str(tmp_path / "nothing*")])
    names = sorted(Path(c.path).name for c in cands)
    assert names == sorted(["broken.ulg", "renamed.dat"] + [f"flight_{i:02d}.ulg" for i in range(1, 7)])
    assert {Path(c.path).name: c.format for c in cands}["renamed.dat"] == "dataflash"
    assert len(unmatched) == 1 and "nothing*" in unmatched[0]


def test_identity_rules_on_real_logs():
    from pyulog import ULog
    from pymavlink import DFReader

    from parsers import open_log
    from auditor.fleet.identity import vehicle_identity

    px4 = real_log_path("flight-review-rs__ekf_failure.ulg")
    ref = ULog(str(px4), message_name_filter_list=[]).msg_info_dict["sys_uuid"]
    assert vehicle_identity(open_log(px4), str(px4)) == (ref, "sys_uuid")
    assert vehicle_identity(open_log(px4), str(px4), "folder") == (px4.parent.name, "folder")
    ap = real_log_path("ardupilot-log-diagnosis__log_0036_mechanical_failure.bin")
    df = DFReader.DFReader_binary(str(ap))
    msgs = []
    while (m := df.recv_match(type="MSG")) is not None:
        msgs.append(m.Message)
    board = next(t for t in msgs if t.startswith("PX4v2 "))
    assert vehicle_identity(open_log(ap), str(ap)) == (board, "board_id")


def test_fleet_rules_doc_in_sync_and_explain():
    from auditor.fleet.rules import rules_markdown

    assert (REPO / "docs" / "fleet-rules.md").read_text() == rules_markdown()
    cp = subprocess.run([sys.executable, "-m", "auditor", "explain", "FLT201"], capture_output=True, text=True,
                        env=ENV, check=True)
    assert cp.stdout.startswith("FLT201 fleet-nis-trend") and "Benjamini-Hochberg" in cp.stdout


def test_reports_rendered_by_the_worker_and_linked(fleet_dir, tmp_path):
    """--reports: the worker renders the single-log HTML report (it needs the FlightLog), the
    client writes it under reports/, the fleet page links it instead of the JSON."""
    from auditor.fleet.page import write_page
    from auditor.fleet.task import audit_one

    good = audit_one(str(fleet_dir / "V3" / "flight_08.ulg"), "folder", None, True)
    (tmp_path / "bad.ulg").write_text("not a log")
    bad = audit_one(str(tmp_path / "bad.ulg"), "folder", None, True)
    assert "<html" in good["report_html"].lower() and "gnss_vel" in good["report_html"]
    assert "bad.ulg" in bad["report_html"]
    store = Store(tmp_path / "out")
    for p in (good, bad):
        store.write_log(p, None)
    html = Path(write_page(store)).read_text()
    for p in (good, bad):
        link = f"reports/{p['flight']['sha256']}.v{SCHEMA_VERSION}.html"
        assert f'href="{link}"' in html and (tmp_path / "out" / link).read_text() == p["report_html"]


def test_local_cluster_listens_on_loopback_only():
    """Every socket the local cluster opens (scheduler, its HTTP routes, workers, nannies) is bound to
    127.0.0.1, and not to the fixed dashboard port 8787 that another cluster may hold."""
    import psutil

    from auditor.fleet.run import dask_client

    with dask_client(None, 2) as client:
        assert len(client.nthreads()) == 2
        me = psutil.Process()
        listening = [c.laddr for p in [me] + me.children(recursive=True)
                     for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 4                    # scheduler + HTTP, and each worker
    assert {a.ip for a in listening} == {"127.0.0.1"}
    assert 8787 not in {a.port for a in listening}


def test_local_workers_are_forked_from_the_preloaded_server():
    """The local cluster's workers, and a worker restarted, are children of the fork server (not of
    this process), start with the audit already imported and the math libraries capped to one
    thread (set in the server before numpy loaded: the nanny's environment does not reach them)."""
    import multiprocessing.forkserver

    from auditor.fleet.run import WORKER_THREAD_CAPS, dask_client

    def probe():
        return (os.getppid(), "auditor.checks.timing" in sys.modules,
                {k: os.environ.get(k) for k in WORKER_THREAD_CAPS})

    with dask_client(None, 2) as client:
        server = multiprocessing.forkserver._forkserver._forkserver_pid
        first = client.run(probe)
        client.restart_workers(list(first)[:1], timeout=60)
        again = client.run(probe)
    assert server not in (None, os.getpid())
    caps = {k: str(v) for k, v in WORKER_THREAD_CAPS.items()}
    assert len(first) == 2 and len(again) == 2 and set(again) != set(first)
    assert all(r == (server, True, caps) for r in [*first.values(), *again.values()])


def test_resume_does_not_rehash_unchanged_files(fleet_dir, tmp_path, monkeypatch):
    """The client hashes nothing into an empty folder; a re-run takes a file recorded under the same
    path, size and modification time as done without reading it; a changed file (new size and
    time) is hashed and audited again."""
    import parsers

    logs = tmp_path / "logs"
    logs.mkdir()
    for src in (fleet_dir / "V1" / "flight_01.ulg", fleet_dir / "V4" / "flight_01.bin"):
        shutil.copy(src, logs / src.name)
    out = str(tmp_path / "out")
    hashed = []                                 # files the client hashes (the workers are other processes)
    real = parsers.file_sha256
    monkeypatch.setattr(parsers, "file_sha256", lambda p: hashed.append(p) or real(p))
    first = run_fleet([str(logs)], FleetOptions(out=out, workers=1, quiet=True, analyse=False))
    assert first.audited == 2 and hashed == []  # an empty folder: nothing to skip, the workers' sha is the key
    shas = {r[0] for r in _con(Path(out)).execute("SELECT sha256 FROM flights").fetchall()}
    assert shas == {real(str(p)) for p in logs.iterdir()}
    again = run_fleet([str(logs)], FleetOptions(out=out, workers=1, quiet=True, analyse=False))
    assert (again.audited, again.skipped, again.workers, hashed) == (0, 2, 0, [])
    changed = logs / "flight_01.bin"
    with open(changed, "ab") as fh:             # a longer file: another size and modification time
        fh.write(b"\0" * 16)
    third = run_fleet([str(logs)], FleetOptions(out=out, workers=1, quiet=True, analyse=False))
    assert (third.audited, third.skipped) == (1, 1) and hashed == [str(changed)]
    n, d = _con(Path(out)).execute("SELECT count(*), count(DISTINCT sha256) FROM flights").fetchone()
    assert n == d == 3                          # the old content's row stays: it is another log


def test_fleet_client_does_not_import_pandas(fleet_dir, tmp_path):
    """A fleet run (audits, Parquet writes, analysis, page) and the ranking leave pandas unimported
    in the client: the workers need it, the client does not (its import is 0.45 s of the run's
    fixed cost)."""
    logs = [str(fleet_dir / "V1" / "flight_01.ulg"), str(fleet_dir / "V4" / "flight_01.bin")]
    code = ("import sys\nfrom auditor.fleet.run import FleetOptions, run_fleet\nfrom auditor.fleet.rank import rank\n"
            "from auditor.fleet.store import Store\n"
            f"s = run_fleet({logs!r}, FleetOptions(out={str(tmp_path / 'out')!r}, workers=1, quiet=True))\n"
            f"print(s.audited, len(rank(Store({str(tmp_path / 'out')!r}))), 'pandas' in sys.modules)")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=300)
    assert cp.returncode == 0, cp.stderr[-2000:]
    assert cp.stdout.split() == ["2", "2", "False"]
    assert (tmp_path / "out" / "index.html").exists()


def test_store_arrays_are_the_arrays_pyarrow_builds():
    """:func:`to_array` (built from buffers, no pandas import) gives what ``pa.array`` gives for
    every column type of the store, nulls, empty input and conversions included."""
    import datetime as dt

    import numpy as np
    import pyarrow as pa

    from auditor.fleet.store import to_array

    utc = dt.timezone.utc
    cases = [
        (pa.string(), ["gnss_vel", None, "é€ \"'<", ""]), (pa.string(), [None, None]),
        (pa.float64(), [1.5, None, 3, np.float64(-2.25), True, -0.0, float("inf")]),
        (pa.int64(), [1, None, 3.0, np.int32(-4), 2 ** 62]),
        (pa.bool_(), [True, None, False, np.bool_(True)] * 5),
        (pa.timestamp("us", tz="UTC"), [dt.datetime(2020, 1, 1, 1, 2, 3, 456789, tzinfo=utc), None,
                                        dt.datetime(2020, 1, 1), dt.datetime(1960, 1, 1, 0, 0, 0, 1),
                                        dt.datetime(2021, 6, 1, tzinfo=dt.timezone(dt.timedelta(hours=-5)))]),
        (pa.list_(pa.string()), [["a", "b"], None, [], ["c", None], ("d",)]),
    ]
    cases += [(typ, []) for typ, _ in cases]                     # a log without findings: empty columns
    for typ, values in cases:
        got = to_array(values, typ)
        got.validate(full=True)
        assert got.type == typ and got.equals(pa.array(values, type=typ)), (typ, got)
    nan = to_array([float("nan"), None], pa.float64()).to_pylist()
    assert np.isnan(nan[0]) and nan[1] is None                 # NaN stays a value, None is the null
    with pytest.raises(TypeError):
        to_array([2.5], pa.int64())                              # pa.array refuses to truncate too


def test_cluster_stopped_while_the_page_is_written_and_a_failed_stop_loses_nothing(fleet_dir, tmp_path, monkeypatch):
    """The local cluster stops in a thread while the client writes the analysis and the page:
    when run_fleet returns, no worker process is left and the cluster's scratch folder is gone. A
    stop that fails (injected: the real close runs, then raises) is one warning line, and the
    results, the fleet tables and the page are all there."""
    import io
    import multiprocessing.forkserver
    import tempfile

    import psutil
    from distributed import LocalCluster

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))     # the scratch folder lands here
    (tmp_path / "tmp").mkdir()
    real_close = LocalCluster.close

    def failing_close(self, *args, **kwargs):
        out = real_close(self, *args, **kwargs)
        raise RuntimeError("injected: the scheduler did not answer")

    logs = [str(fleet_dir / "V1" / f"flight_0{i}.ulg") for i in (1, 2, 3)]
    for inject in (False, True):
        if inject:
            monkeypatch.setattr(LocalCluster, "close", failing_close)
        err = io.StringIO()
        out = tmp_path / f"out{int(inject)}"
        s = run_fleet(logs, FleetOptions(out=str(out), workers=2, quiet=True), progress_stream=err)
        assert (s.audited, s.n_failed) == (3, 0) and s.analysis_s > 0
        # the fork server the workers come from stays for the next run; under it, no worker is left
        server = multiprocessing.forkserver._forkserver._forkserver_pid
        workers = [p for p in psutil.Process().children(recursive=True)
                   if "resource_tracker" not in " ".join(p.cmdline()) and p.pid != server]
        assert workers == []
        assert list((tmp_path / "tmp").iterdir()) == []
        lines = err.getvalue().splitlines()
        if inject:
            assert len(lines) == 1 and lines[0].startswith("warning: stopping the local Dask cluster failed")
            assert "injected: the scheduler did not answer" in lines[0]
        else:
            assert lines == []
        assert _con(out).execute("SELECT count(*) FROM flights").fetchone()[0] == 3
        assert (out / "index.html").exists() and (out / "baselines" / f"_fleet.v{SCHEMA_VERSION}.parquet").exists()
