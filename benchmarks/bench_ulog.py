"""ULog benchmark (issue 2, "Benchmark"): the audit end to end vs pyulog, on a ~100 MB log.

    /work/venv/bin/python benchmarks/bench_ulog.py [--source LOG.ulg] [--mb 100] [--repeat 3]

1. Builds benchmarks/_work/big_<source>_x<N>.ulg (gitignored): the source log's header and definitions,
   its data section once as it is, then N-1 more copies of its data messages ('D') with every uint64
   ``timestamp`` and ``timestamp_sample`` field shifted by the log's span (+1 s) per copy, so the
   estimator streams stay monotonic.  Field offsets come from pyulog's parse of the source.
2. Times, side by side, each case in its own subprocess (wall time including interpreter start and
   imports, the in-process time of the work itself, and the child's own peak RSS from os.wait4):
     audit            ``python -m auditor check FILE --json /dev/null`` as the project ships it (run
                      through runpy.run_module in the child, which is what ``-m`` does)
     audit+lean       the same, with pyulog.ULog(path, message_name_filter_list=...) answered by
                      parsers.ulog.reader (what parsers/ulog/build.py does once it switches; skipped if it
                      already uses the lean reader)
     pyulog full      ``pyulog.ULog(path)``
     pyulog filtered  ``pyulog.ULog(path, message_name_filter_list=TOPICS)``  (TOPICS of parsers.ulog)
     lean reader      ``parsers.ulog.reader.read_ulog_topics(path, TOPICS)``
     plain read       reading the file in 8 MiB chunks (the I/O floor; RSS stays small)
   and prints seconds, MB/s, the ratio to pyulog's full parse and peak RSS, best of --repeat runs.
   CPU seconds (the child's user+sys from wait4) are printed too: on a shared machine they are a steadier
   measure than wall time.
3. Prints MB/s of pyulog full / filtered and the lean reader on every real .ulg in ../shared/real_logs
   (EKF_AUDITOR_REAL_LOGS overrides), in-process CPU time, best of 3.
Targets (issue 2): the audit at least 2x faster than pyulog's full parse, peak RSS below the file size.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "benchmarks" / "_work"
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or ROOT.parent / "shared" / "real_logs")
DEFAULT_SOURCE = REAL_LOGS / "flight-review-rs__ekf_failure.ulg"
PY = sys.executable

_SIZES = {"int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4,
          "int64_t": 8, "uint64_t": 8, "float": 4, "double": 8, "bool": 1, "char": 1}


# ------------------------------------------------------------------------------------------ building

def _walk(raw: bytes, start: int):
    """(offset, type, size) of every message from ``start`` (a plain sequential header walk)."""
    pos, out = start, []
    n = len(raw)
    while pos + 3 <= n:
        size = raw[pos] | raw[pos + 1] << 8
        if pos + 3 + size > n:
            break
        out.append((pos, raw[pos + 2], size))
        pos += 3 + size
    return out


def build_big_ulog(source: Path, target_mb: float) -> Path:
    from pyulog import ULog

    raw = source.read_bytes()
    with contextlib.redirect_stdout(io.StringIO()):
        ref = ULog(str(source))
    msgs = _walk(raw, 16)
    data_start = next(p for p, t, _ in msgs if t in (ord("A"), ord("L"), ord("C")))
    # offsets of the time fields inside each msg_id's payload (after the 2-byte msg_id)
    time_offsets: dict[int, list[int]] = {}
    for d in ref.data_list:
        off, offs = 0, []
        for f in d.field_data:
            if f.field_name in ("timestamp", "timestamp_sample") and f.type_str == "uint64_t":
                offs.append(off)
            off += _SIZES[f.type_str]
        time_offsets[d.msg_id] = offs
    dmsgs = [(p, s) for p, t, s in msgs if t == ord("D") and p >= data_start]
    template = b"".join(raw[p:p + 3 + s] for p, s in dmsgs)
    # positions of the uint64 time fields inside the template
    tpos, cur = [], 0
    for p, s in dmsgs:
        mid = raw[p + 3] | raw[p + 4] << 8
        for o in time_offsets.get(mid, ()):
            if 3 + 2 + o + 8 <= 3 + s:
                tpos.append(cur + 5 + o)
        cur += 3 + s
    tpos = np.asarray(tpos, np.int64)
    t0, t1 = ref.start_timestamp, ref.last_timestamp
    span = int(t1 - t0) + 1_000_000
    copies = max(1, int(round((target_mb * 1e6 - len(raw)) / len(template))) + 1)
    out = WORK / f"big_{source.stem}_x{copies}.ulg"
    if out.exists() and out.stat().st_mtime > source.stat().st_mtime:
        return out
    WORK.mkdir(parents=True, exist_ok=True)
    tmpl = np.frombuffer(template, np.uint8)
    gather = tpos[:, None] + np.arange(8)
    base_ts = tmpl[gather].copy().view("<u8").reshape(-1)
    nonzero = base_ts != 0                     # keep "never set" zero times at zero
    with open(str(out) + ".tmp", "wb") as fh:
        fh.write(raw)                          # copy 0: the whole log as it is
        for k in range(1, copies):
            blk = tmpl.copy()
            shifted = base_ts + np.uint64(k * span) * nonzero
            blk[gather] = shifted.view(np.uint8).reshape(-1, 8)
            fh.write(blk.tobytes())
    os.replace(str(out) + ".tmp", out)
    return out


# ------------------------------------------------------------------------------------------ cases

_CHILD_PRELUDE = r"""
import sys, time, json, io, contextlib
sys.path.insert(0, {root!r})
path = {path!r}
def topics():
    try:
        from parsers.ulog.build import TOPICS
        return list(TOPICS)
    except Exception:
        return ["estimator_innovations", "estimator_innovation_variances", "estimator_innovation_test_ratios",
                "estimator_status", "estimator_status_flags", "estimator_selector_status", "ekf2_innovations",
                "vehicle_land_detected", "vehicle_local_position", "vehicle_angular_velocity"]
"""

CASES = {
    "pyulog full": """
from pyulog import ULog
t = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    u = ULog(path)
work = time.perf_counter() - t
rows = sum(len(d.data['timestamp']) for d in u.data_list)
""",
    "pyulog filtered": """
from pyulog import ULog
T = topics()
t = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    u = ULog(path, message_name_filter_list=T)
work = time.perf_counter() - t
rows = sum(len(d.data['timestamp']) for d in u.data_list)
""",
    "lean reader": """
from parsers.ulog.reader import read_ulog_topics
T = topics()
t = time.perf_counter()
u = read_ulog_topics(path, T)
work = time.perf_counter() - t
rows = sum(len(d.data['timestamp']) for d in u.data_list)
""",
    "plain read": """
t = time.perf_counter()
rows = 0
with open(path, 'rb') as fh:
    buf = bytearray(8 << 20)
    while True:
        n = fh.readinto(buf)
        if not n:
            break
        rows += n
work = time.perf_counter() - t
""",
}

_AUDIT = """
import runpy
t = time.perf_counter()
sys.argv = ['auditor', 'check', path, '--json', '/dev/null']
sys.stdout = io.StringIO()
try:
    runpy.run_module('auditor', run_name='__main__')
except SystemExit as e:
    code = e.code
work = time.perf_counter() - t
rows = None
"""

_PATCH_LEAN = """
import pyulog
from parsers.ulog.reader import read_ulog_topics, ULogReaderError
_orig = pyulog.ULog
def _lean_or_pyulog(log_file, message_name_filter_list=None, *a, **k):
    if message_name_filter_list is not None and isinstance(log_file, str):
        try:
            return read_ulog_topics(log_file, message_name_filter_list)
        except ULogReaderError:
            pass
    return _orig(log_file, message_name_filter_list, *a, **k)
pyulog.ULog = _lean_or_pyulog
"""


_CHILD_REPORT = r"""
def _peak_rss_kb():
    # VmHWM of this process since exec.  (The parent's wait4()/getrusage(RUSAGE_CHILDREN) ru_maxrss is no
    # good here: subprocess starts children with vfork, and Linux carries the parent's high-water mark
    # over the exec, so every child would report at least the parent's peak.)
    try:
        with open('/proc/self/status') as fh:
            for line in fh:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1])
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
sys.__stdout__.write('@@' + json.dumps({'work': work, 'rows': rows, 'hwm_kb': _peak_rss_kb()}) + '\n')
"""


def run_case(code: str) -> dict:
    """Run ``code`` in a fresh interpreter: wall time, the child's CPU time (wait4) and peak RSS."""
    t = time.perf_counter()
    proc = subprocess.Popen([PY, "-c", code + _CHILD_REPORT], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    out = proc.stdout.read()
    err = proc.stderr.read()
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    rep = None
    for line in out.decode(errors="replace").splitlines():
        if line.startswith("@@"):
            rep = json.loads(line[2:])
    if rep is None:
        raise RuntimeError(f"benchmark child failed (rc={proc.returncode}):\n{err.decode()[-2000:]}")
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "work": rep["work"], "rows": rep["rows"],
            "rss_mb": rep["hwm_kb"] / 1024.0}


_REAL_LOGS_CHILD = r"""
import glob, os
from pyulog import ULog
from parsers.ulog.reader import read_ulog_topics
T = topics()
def best(f, k=3):
    b = 1e9
    for _ in range(k):
        c = time.process_time()
        f()
        b = min(b, time.process_time() - c)
    return b
res = []
for p in sorted(glob.glob(os.path.join({logs!r}, '*.ulg'))):
    with contextlib.redirect_stdout(io.StringIO()):
        full = best(lambda: ULog(p))
        filt = best(lambda: ULog(p, message_name_filter_list=T))
    lean = best(lambda: read_ulog_topics(p, T))
    res.append((os.path.basename(p), os.path.getsize(p), full, filt, lean))
work = 0.0
rows = res
"""


def real_logs_table(prelude: str) -> None:
    """In-process CPU time (best of 3) per real log: pyulog full / filtered vs the lean reader."""
    if not REAL_LOGS.is_dir() or not list(REAL_LOGS.glob("*.ulg")):
        print(f"\n(no real logs in {REAL_LOGS}; skipped the per-log table)")
        return
    res = run_case(prelude + _REAL_LOGS_CHILD.format(logs=str(REAL_LOGS)))["rows"]
    print(f"\nreal logs in {REAL_LOGS} (in-process CPU s, best of 3; MB/s = size / CPU time)")
    hdr = f"{'log':<54} {'MB':>5} {'full MB/s':>9} {'filt MB/s':>9} {'lean MB/s':>9} {'vs full':>7} {'vs filt':>7}"
    print(hdr)
    print("-" * len(hdr))
    tot = [0.0, 0.0, 0.0, 0.0]
    for name, size, full, filt, lean in res:
        mb = size / 1e6
        tot = [tot[0] + mb, tot[1] + full, tot[2] + filt, tot[3] + lean]
        print(f"{name:<54} {mb:5.2f} {mb / full:9.1f} {mb / filt:9.1f} {mb / lean:9.1f} "
              f"{full / lean:6.1f}x {filt / lean:6.1f}x")
    mb, full, filt, lean = tot
    print(f"{'all ' + str(len(res)) + ' logs':<54} {mb:5.1f} {mb / full:9.1f} {mb / filt:9.1f} {mb / lean:9.1f} "
          f"{full / lean:6.1f}x {filt / lean:6.1f}x")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="real ULog to repeat")
    ap.add_argument("--mb", type=float, default=100.0, help="size of the built log in MB (default 100)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported")
    ap.add_argument("--file", type=Path, help="benchmark this ULog instead of building one")
    ap.add_argument("--no-real-logs", action="store_true", help="skip the per-real-log MB/s table")
    args = ap.parse_args(argv)

    if args.file:
        big = args.file
    else:
        if not args.source.exists():
            print(f"source log not found: {args.source}", file=sys.stderr)
            return 2
        t = time.perf_counter()
        big = build_big_ulog(args.source, args.mb)
        print(f"built {big.relative_to(ROOT) if big.is_relative_to(ROOT) else big} "
              f"in {time.perf_counter() - t:.1f} s")
    size_mb = big.stat().st_size / 1e6
    prelude = _CHILD_PRELUDE.format(root=str(ROOT), path=str(big))

    cases: dict[str, str] = {}
    has_cli = (ROOT / "auditor" / "__main__.py").exists()
    build = ROOT / "parsers" / "ulog" / "build.py"
    uses_lean = build.exists() and "read_ulog_topics" in build.read_text()
    if has_cli:
        cases["audit (as shipped)"] = prelude + _AUDIT
        if not uses_lean:
            cases["audit + lean reader"] = prelude + _PATCH_LEAN + _AUDIT
    else:
        audit_open = "\nfrom parsers import open_log\nt = time.perf_counter()\nopen_log(path)\n" \
                     "work = time.perf_counter() - t\nrows = None\n"
        cases["open_log (no CLI yet)"] = prelude + audit_open
    for name, body in CASES.items():
        cases[name] = prelude + body

    results = {}
    for name, code in cases.items():
        runs = [run_case(code) for _ in range(max(1, args.repeat))]
        best = min(runs, key=lambda r: r["wall"])
        best["rss_mb"] = max(r["rss_mb"] for r in runs)
        results[name] = best

    full = results["pyulog full"]["wall"]
    full_cpu = results["pyulog full"]["cpu"]
    print(f"\nfile: {big}  {size_mb:.1f} MB   (best of {args.repeat} by wall time; wall and cpu = the whole "
          f"subprocess incl. Python start and imports; work = the call itself, in-process; "
          f"RSS = the child's peak, VmHWM)")
    hdr = f"{'case':<22} {'wall s':>7} {'MB/s':>7} {'cpu s':>6} {'work s':>7} {'MB/s':>7} " \
          f"{'vs full (wall)':>14} {'(cpu)':>6} {'peak RSS MB':>11} {'RSS/file':>8} {'rows':>9}"
    print(hdr)
    print("-" * len(hdr))
    for name, r in results.items():
        print(f"{name:<22} {r['wall']:7.3f} {size_mb / r['wall']:7.1f} {r['cpu']:6.2f} {r['work']:7.3f} "
              f"{size_mb / r['work']:7.1f} {full / r['wall']:13.2f}x {full_cpu / r['cpu']:5.2f}x "
              f"{r['rss_mb']:11.1f} {r['rss_mb'] / size_mb:8.2f} {'' if r['rows'] is None else r['rows']:>9}")
    if "pyulog filtered" in results and "lean reader" in results:
        lr, pf = results["lean reader"], results["pyulog filtered"]
        print(f"\nlean reader vs pyulog: {results['pyulog full']['work'] / lr['work']:.1f}x the full parse, "
              f"{pf['work'] / lr['work']:.1f}x the filtered parse (in-process times); same rows: "
              f"{lr['rows'] == pf['rows']}")
    if not args.no_real_logs:
        real_logs_table(_CHILD_PRELUDE.format(root=str(ROOT), path=""))
    print("\ntargets (issue 2): audit >= 2x faster than pyulog full parse, peak RSS < file size")
    for name in [n for n in results if n.startswith(("audit", "open_log"))]:
        r = results[name]
        speed = full / r["wall"]
        print(f"  {name:<22} {speed:5.2f}x wall ({full_cpu / r['cpu']:.2f}x cpu)  "
              f"{'PASS' if speed >= 2 else 'FAIL'} speed   "
              f"RSS {r['rss_mb']:.0f} MB / file {size_mb:.0f} MB  "
              f"{'PASS' if r['rss_mb'] < size_mb else 'FAIL'} memory")
    return 0


if __name__ == "__main__":
    sys.exit(main())
