"""Fleet benchmark (issue 12, "Benchmark"): serial in-process loop vs ``ekf-audit fleet --workers 1/2``.

    /work/venv/bin/python benchmarks/bench_fleet.py [--sim 32] [--durations 60,240,900] [--repeat 3] [--peer PYTHON]
    /work/venv/bin/python benchmarks/bench_fleet.py --scale 3000     # the fleet tables at thousands of logs

1. Builds benchmarks/_work/fleet/ (gitignored): ``--sim`` simulated logs of mixed sizes (PX4 ULog
   and ArduPilot DataFlash, flights of ``--durations`` s in turn, several scenarios) plus every
   real log of ../shared/real_logs that is a .ulg or .bin (EKF_AUDITOR_REAL_LOGS overrides): 40+ logs.
2. Runs, each in its own subprocess (so each process's memory is its own):
     serial     a plain loop ``for path: auditor.fleet.task.audit_one(path)`` (the worker's own
                function, nothing else: no Dask, no Parquet);
     pool 2     the same function on a bare ``ProcessPoolExecutor(2)``: what two processes give on
                this machine without Dask (and without its isolation: one crashing log loses every
                pending task of a bare pool);
     fleet w=1  ``run_fleet(..., workers=1)`` into a fresh folder (LocalCluster start, hashing,
                scheduling, Parquet writes, the analysis and the page included; the cluster stops
                in a thread while the client writes the analysis and the page);
     fleet w=2  the same with 2 workers;
     fleet w=2 half  the same on the first half of the logs (client memory vs number of logs);
     cluster    a LocalCluster's start (up, with the workers' imports done) and stop, timed in a
                process of its own, so that each fleet run starts cold, as a user's does.
   ``--repeat N`` runs the cases in turn N times and reports each case's median run. The children
   import the tree with its bytecode cached (see ``child_env``), as an installed package does.
   The parent samples the RSS of the client process and of each of its descendants (the Dask
   workers) every 50 ms with psutil and keeps the peaks.
3. Prints first how much one process slows with a second beside it on this machine (a pure-Python
   and a numpy kernel: :func:`machine_reference`), then wall time, logs/s, MB/s, the speed-up over
   serial, the peak RSS of the client and of each worker, and the per-log overhead of the fleet
   machinery:
     overhead/log = (recorded(w=1) - cluster start - sum of the worker audit times) / logs
   where recorded is run_fleet's time until every log is recorded (``Summary.wall_s``; the
   analysis and page come after it, ``Summary.analysis_s``), the worker audit times come from
   flights.audit_s and the cluster's start and stop come from the "cluster" case; and the
   steady-state speed-up: serial wall / (recorded(w=2) - cluster start), the rate a
   fleet of thousands of logs sees once the fixed costs are paid.
4. The peer, side by side: Auterion's ``batch_process_logdata_ekf`` (ecl_ekf_analysis, a serial
   loop, PX4 ULog only) over the ULog logs, against our serial loop and ``--workers 2`` on the same
   ULog logs. ``--peer`` names the Python that has it installed (not on PyPI: install it from its
   GitHub repository with ``pip install --no-deps`` plus numpy scipy pyulog simplejson
   python-intervals matplotlib); without it the peer rows are left out and the output says so.
5. ``--scale N`` instead: audits the set once into a store, copies its per-log Parquet files under
   new keys up to N logs (distinct flights to DuckDB), then times the analysis and the page, and
   one ``fleet query``, each in its own process, with that process's peak RSS.
Targets (issue 12): w=2 at least 1.7x the serial loop; overhead under 50 ms per log; client memory
flat in the number of logs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "benchmarks" / "_work" / "fleet"
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or ROOT.parent / "shared" / "real_logs")
SCENARIOS = [("healthy", {}), ("overconfident", {"sensor": "gnss_vel", "factor": 2.0}), ("glitches", {}),
             ("gnss_delay", {}), ("heading_bias", {}), ("underconfident", {"sensor": "baro_hgt"})]


def build(n_sim: int, durations: tuple[int, ...]) -> list[str]:
    sys.path.insert(0, str(ROOT))
    from auditor.sim import simulate

    WORK.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n_sim):
        scen, knobs = SCENARIOS[i % len(SCENARIOS)]
        ext = ".bin" if i % 2 else ".ulg"
        dur = durations[i % len(durations)]
        p = WORK / f"V{i % 4}" / f"sim_{i:03d}_{scen}_{dur}s{ext}"
        p.parent.mkdir(exist_ok=True)
        if not p.exists():
            simulate(scen, str(p), fmt="dataflash" if ext == ".bin" else "ulog", duration=dur, seed=i,
                     truth_json=False, **knobs)
        paths.append(str(p))
    if REAL_LOGS.is_dir():
        paths += sorted(str(p) for p in REAL_LOGS.iterdir() if p.suffix.lower() in (".ulg", ".bin"))
    return paths


# ------------------------------------------------------------------------------------- child modes

def child(mode: str, listfile: str, out: str, workers) -> None:
    sys.path.insert(0, str(ROOT))
    paths = Path(listfile).read_text().split("\n")
    t0 = time.perf_counter()
    res: dict = {"mode": mode, "logs": len(paths), "bytes": sum(os.path.getsize(p) for p in paths)}
    if mode == "serial":
        from auditor.fleet.task import audit_one
        audit_s = 0.0
        for p in paths:
            r = audit_one(p)
            audit_s += r["flight"]["audit_s"]
        res["audit_s"] = audit_s
    elif mode == "pool":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        from auditor.fleet.task import audit_one, warm_up
        with ProcessPoolExecutor(int(workers), mp_context=mp.get_context("spawn"), initializer=warm_up) as pool:
            t0 = time.perf_counter()              # the pool's start-up is not charged (it has no cluster)
            order = sorted(paths, key=os.path.getsize, reverse=True)
            res["audit_s"] = sum(r["flight"]["audit_s"] for r in pool.map(audit_one, order))
    elif mode == "scale":                         # analysis, page and a query over a store of `workers` logs
        import pyarrow.parquet as pq

        from auditor.fleet.run import FleetOptions, run_fleet
        from auditor.fleet.store import TABLES, Store, table_file

        run_fleet(paths, FleetOptions(out=out, workers=2, quiet=True, analyse=False))
        store = Store(out)
        shas = [r[0] for r in store.connect().execute("SELECT sha256 FROM flights").fetchall()]
        n = 0
        for k in range(1, int(workers) // len(shas)):     # copies under new keys: distinct flights
            for sha in shas:
                new = f"{k:04x}{sha[4:]}"
                for t in TABLES:
                    src = table_file(out, t, sha)
                    if src.exists():
                        tab = pq.read_table(src)
                        tab = tab.set_column(tab.schema.get_field_index("sha256"), "sha256",
                                             pa_array([new] * tab.num_rows))
                        pq.write_table(tab, table_file(out, t, new))
                n += 1
        res["logs"] = len(shas) + n
        # each in its own process, which prints its own peak RSS (this one's includes the copying)
        peak = "import resource, sys; print('PEAK', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)"
        steps = {"analysis_page": "from auditor.fleet.store import Store; from auditor.fleet.run import write_analysis; "
                                  f"write_analysis(Store({out!r}))",
                 "query": "from auditor.cli import main; main(['fleet', 'query', "
                          f"{out!r}, 'SELECT sensor, median(effect) FROM sensors GROUP BY ALL'])"}
        for name, code in steps.items():
            t = time.perf_counter()
            cp = subprocess.run([sys.executable, "-c", f"{code}\n{peak}"], check=True, capture_output=True, text=True)
            res[f"{name}_s"] = time.perf_counter() - t
            res[f"{name}_peak_mb"] = int(cp.stderr.split("PEAK")[-1]) / 1024
        t0 = time.perf_counter()
    elif mode == "peer":                          # the peer's own batch CLI over a folder of the ULogs
        import glob
        folder = os.path.join(out, "ulogs")
        os.makedirs(folder)
        for p in paths:
            os.symlink(p, os.path.join(folder, os.path.basename(p)))
        exe = os.path.join(os.path.dirname(str(workers)), "batch_process_logdata_ekf")
        t0 = time.perf_counter()
        cp = subprocess.run([exe, folder, "--overwrite"], capture_output=True, text=True)
        res["peer_rc"] = cp.returncode
        res["peer_json"] = len(glob.glob(os.path.join(folder, "*.json")))
    elif mode == "cluster":                       # a cluster's start and stop, in a process of its own
        from auditor.fleet.run import dask_client

        with dask_client(None, int(workers)) as client:
            from auditor.fleet.task import warm_up
            client.run(warm_up)                   # as run_fleet does: up and its imports done
            res["cluster_start_s"] = time.perf_counter() - t0
            t = time.perf_counter()
        res["cluster_stop_s"] = time.perf_counter() - t
    else:
        from auditor.fleet.run import FleetOptions, run_fleet
        from auditor.fleet.store import Store

        workers = int(workers)
        # a cold process, as a user's run: the cluster's start is timed by the "cluster" mode in
        # another (the fork server its workers come from outlives a cluster, and would be warm)
        # the logs are given as files: discovery by content, hashing and resume bookkeeping included
        s = run_fleet(paths, FleetOptions(out=out, workers=workers, quiet=True))
        res["recorded_s"], res["analysis_page_s"] = s.wall_s, s.analysis_s
        con = Store(out).connect()
        res["audit_s"], res["worker_peak_rss_mb_reported"] = con.execute(
            "SELECT sum(audit_s), max(worker_peak_rss_mb) FROM flights").fetchone()
        res["audited"], res["failed"] = s.audited, s.n_failed
    res["wall_s"] = time.perf_counter() - t0
    print("RESULT " + json.dumps(res), flush=True)


def pa_array(values):
    import pyarrow as pa
    return pa.array(values, pa.string())


def _python_kernel(n: int = 6_000_000) -> float:
    t = time.perf_counter()
    acc = 0
    for i in range(n):
        acc += i * i
    return time.perf_counter() - t


def _numpy_kernel(n: int = 40) -> float:
    import numpy as np

    a = np.random.default_rng(0).random(8_000_000)      # 64 MB: beyond the caches, as a log's arrays
    t = time.perf_counter()
    for _ in range(n):
        a = a * 1.0001 + 0.5
    return time.perf_counter() - t


def machine_reference() -> str:
    """How much one process slows when a second runs beside it, for a pure-Python loop and for
    numpy streaming 64 MB arrays: the ceiling any two-process run of the audits (numpy over large
    arrays) meets on this machine. Each round runs the kernel alone, then two at once (their mean);
    the median of the rounds' ratios, as the machine's speed drifts between rounds."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    out = []
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for name, kernel in (("pure Python", _python_kernel), ("numpy on 64 MB arrays", _numpy_kernel)):
            pool.submit(kernel).result()                  # both processes started, numpy loaded
            ratios = []
            for _ in range(5):
                alone = pool.submit(kernel).result()
                both = list(pool.map(kernel, [kernel.__defaults__[0]] * 2))
                ratios.append(sum(both) / 2 / alone)
            out.append(f"{name} {sorted(ratios)[2]:.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f})")
    return "one process's time with a second beside it: " + ", ".join(out)


def child_env() -> dict:
    """The children's environment: the source tree on the path, and its modules' bytecode cached
    (under _work/) as a pip install compiles it, even where PYTHONDONTWRITEBYTECODE is set (as on
    the machine this was written on: each process would compile the auditor anew, 0.2 s)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPATH": str(ROOT), "PYTHONPYCACHEPREFIX": str(WORK.parent / "pycache")}


def measure(mode: str, paths: list[str], workers=0) -> dict:
    import psutil

    with tempfile.TemporaryDirectory() as tmp:
        listfile = os.path.join(tmp, "logs.txt")
        Path(listfile).write_text("\n".join(paths))
        proc = subprocess.Popen([sys.executable, __file__, "--child", mode, listfile, os.path.join(tmp, "out"),
                                 str(workers)], stdout=subprocess.PIPE, text=True, env=child_env())
        me = psutil.Process(proc.pid)
        client_peak, worker_peak, server_peak = 0, {}, 0
        while proc.poll() is None:
            try:
                client_peak = max(client_peak, me.memory_info().rss)
                for c in me.children(recursive=True):
                    try:
                        rss = c.memory_info().rss
                        if "multiprocessing.forkserver" in " ".join(c.cmdline()) and c.ppid() == me.pid:
                            server_peak = max(server_peak, rss)     # the fork server, not a worker
                        else:
                            worker_peak[c.pid] = max(worker_peak.get(c.pid, 0), rss)
                    except psutil.NoSuchProcess:
                        pass
            except psutil.NoSuchProcess:
                break
            time.sleep(0.05)
        out = proc.stdout.read()
    line = next(l for l in out.splitlines() if l.startswith("RESULT "))
    res = json.loads(line[7:])
    res["client_peak_mb"] = client_peak / 2**20
    res["fork_server_peak_mb"] = server_peak / 2**20
    # worker processes: the big ones (the nanny's spawned worker); tiny helpers (resource tracker) left out
    res["worker_peaks_mb"] = sorted((v / 2**20 for v in worker_peak.values() if v > 60 * 2**20), reverse=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim", type=int, default=32, help="simulated logs (plus the real ones)")
    ap.add_argument("--durations", default="60,240,900", help="simulated flight lengths in s, in turn")
    ap.add_argument("--peer", help="a Python with Auterion's ecl_ekf_analysis installed")
    ap.add_argument("--scale", type=int, default=0,
                    help="instead of the runs: time the analysis, the page and a query over a store of "
                         "this many logs (the set's results copied under new keys), with the client's RSS")
    ap.add_argument("--repeat", type=int, default=1, help="run every case this many times, in turn; "
                    "report each case's median run")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        mode, listfile, out, workers = args.child
        child(mode, listfile, out, workers)
        return
    paths = build(args.sim, tuple(int(d) for d in args.durations.split(",")))
    mb = sum(os.path.getsize(p) for p in paths) / 1e6
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine: compare with care)")
    print(f"{len(paths)} logs, {mb:.0f} MB ({sum(p.endswith('.ulg') for p in paths)} ULog, "
          f"{sum(p.lower().endswith('.bin') for p in paths)} DataFlash; sizes "
          f"{min(os.path.getsize(p) for p in paths) / 1e6:.2f}-{max(os.path.getsize(p) for p in paths) / 1e6:.1f} MB)")
    if args.scale:
        r = measure("scale", paths, args.scale)
        print(f"store of {r['logs']} logs: analysis+page {r['analysis_page_s']:.1f} s, peak RSS "
              f"{r['analysis_page_peak_mb']:.0f} MB; a query {r['query_s']:.1f} s, peak RSS {r['query_peak_mb']:.0f} MB "
              "(each in its own process, imports included)")
        return
    print(machine_reference())
    # bytecode compiled once, before any case is timed
    compile_all = ("from auditor.fleet.task import warm_up; import auditor.fleet.run, auditor.fleet.baselines, "
                   "auditor.fleet.page, distributed; warm_up()")
    subprocess.run([sys.executable, "-c", compile_all], env=child_env(), check=True)
    cases = [("serial", paths, 0), ("pool", paths, 2), ("fleet", paths, 1), ("fleet", paths, 2),
             ("fleet", paths[: len(paths) // 2], 2), ("cluster", paths[:1], 1), ("cluster", paths[:1], 2)]
    # the cases in turn, --repeat times: the machine's speed drifts (10-30 % between minutes here),
    # so each case's figures are those of its median run
    done = [[] for _ in cases]
    for _ in range(args.repeat):
        for i, (mode, subset, w) in enumerate(cases):
            done[i].append(measure(mode, subset, w))
    runs = [sorted(d, key=lambda r: r["wall_s"])[len(d) // 2] for d in done]
    w1_start, w2_start = runs[5], runs[6]
    for r, c in ((runs[2], w1_start), (runs[3], w2_start), (runs[4], w2_start)):
        r["cluster_start_s"], r["cluster_stop_s"] = c["cluster_start_s"], c["cluster_stop_s"]
    if args.repeat > 1:
        walls = ["/".join(f"{r['wall_s']:.1f}" for r in d) for d in done[:5]]
        walls += ["/".join(f"{r['cluster_start_s']:.2f}" for r in d) for d in done[5:]]
        print(f"each case run {args.repeat} times in turn, the median run's figures below; walls (s): serial "
              f"{walls[0]}, pool {walls[1]}, w=1 {walls[2]}, w=2 {walls[3]}, w=2 half {walls[4]}; cluster "
              f"start w=1 {walls[5]}, w=2 {walls[6]}")
    runs = runs[:5]
    serial = runs[0]["wall_s"]
    names = ["serial loop", "bare process pool, 2", "fleet --workers 1", "fleet --workers 2",
             "fleet --workers 2 (half)"]
    print(f"{'case':26s} {'logs':>5s} {'wall s':>8s} {'logs/s':>7s} {'MB/s':>6s} {'x serial':>8s} "
          f"{'client MB':>9s}  worker peak MB")
    for name, r in zip(names, runs):
        print(f"{name:26s} {r['logs']:5d} {r['wall_s']:8.2f} {r['logs'] / r['wall_s']:7.2f} "
              f"{r['bytes'] / 1e6 / r['wall_s']:6.1f} {serial / r['wall_s'] if r['logs'] == len(paths) else float('nan'):8.2f} "
              f"{r['client_peak_mb']:9.0f}  {', '.join(f'{w:.0f}' for w in r['worker_peaks_mb'][:2])}")
    w1, w2 = runs[2], runs[3]
    over = (w1["recorded_s"] - w1["cluster_start_s"] - w1["audit_s"]) / w1["logs"]
    steady = w2["recorded_s"] - w2["cluster_start_s"]
    print(f"cluster start {w1['cluster_start_s']:.2f} s + stop {w1['cluster_stop_s']:.2f} s (w=1), "
          f"{w2['cluster_start_s']:.2f} + {w2['cluster_stop_s']:.2f} s (w=2); analysis+page {w1['analysis_page_s']:.2f} s "
          f"(w=1), {w2['analysis_page_s']:.2f} s (w=2), the stop meanwhile; after the last log recorded, "
          f"{w1['wall_s'] - w1['recorded_s']:.2f} s (w=1), {w2['wall_s'] - w2['recorded_s']:.2f} s (w=2) to the end; "
          f"serial audit time {runs[0]['audit_s']:.2f} s, w=1 worker audit time {w1['audit_s']:.2f} s")
    print(f"steady state, w=2 from the cluster up to the last log recorded: {steady:.2f} s, {serial / steady:.2f}x "
          f"serial (the bare pool of 2: {serial / runs[1]['wall_s']:.2f}x)")
    print(f"per-log overhead of the fleet machinery (w=1, beyond the audits, cluster start excluded): "
          f"{1000 * over:.0f} ms; with every fixed cost (end-to-end wall): "
          f"{1000 * (w1['wall_s'] - w1['audit_s']) / w1['logs']:.0f} ms")
    print(f"client peak RSS: {runs[4]['client_peak_mb']:.0f} MB for {runs[4]['logs']} logs, "
          f"{w2['client_peak_mb']:.0f} MB for {w2['logs']} logs; the fork server the workers come from "
          f"{w2['fork_server_peak_mb']:.0f} MB")
    ulogs = [p for p in paths if p.endswith(".ulg")]
    if args.peer:
        peer = measure("peer", ulogs, args.peer)
        ours = [measure("serial", ulogs), measure("fleet", ulogs, 2)]
        print(f"peer, the same {len(ulogs)} ULog logs ({sum(os.path.getsize(p) for p in ulogs) / 1e6:.0f} MB): "
              f"ecl_ekf_analysis batch {peer['wall_s']:.2f} s ({peer['peer_json']} JSON results, exit {peer['peer_rc']}); "
              f"our serial loop {ours[0]['wall_s']:.2f} s; fleet --workers 2 {ours[1]['wall_s']:.2f} s "
              f"({peer['wall_s'] / ours[1]['wall_s']:.2f}x the peer)")
    else:
        print("peer: not measured (give --peer PYTHON with Auterion's ecl_ekf_analysis installed)")
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
