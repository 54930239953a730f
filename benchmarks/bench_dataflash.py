"""Benchmark the DataFlash path on a ~100 MB log (a script, not a test).

Builds ``benchmarks/_work/big_<name>.bin`` by writing a real log's header records (FMT, FMTU,
UNIT, MULT, PARM, VER) once and then its data records over and over, each copy with TimeUS
shifted past the previous one, and times in one run, each in a fresh child process:

1. a plain file read (the I/O floor),
2. ``python -m auditor check FILE --json /dev/null`` end to end (or ``parsers.open_log`` when
   the check command does not exist),
3. ``parsers.open_log`` alone,
4. pymavlink iterating every message (``recv_msg``),
5. pymavlink ``recv_match(type=<EKF types>, strict=True)``.

Peak RSS is each child's own ``ru_maxrss`` (``os.wait4``); every step is run ``--repeat`` times,
in interleaved rounds, and its best wall time is reported (the VM is noisy).  Children run with bytecode caching on
(``PYTHONDONTWRITEBYTECODE`` removed) after one warm-up run, as an installed tool runs: pip
compiles the package at install.  Usage::

    python benchmarks/bench_dataflash.py [--log PATH] [--mb 100] [--repeat 5] [--keep]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "benchmarks" / "_work"
DEFAULT_LOG = (Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or REPO.parent / "shared" / "real_logs")
               / "masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
HEADER_TYPES = {"FMT", "FMTU", "UNIT", "MULT", "PARM", "VER"}
EKF_TYPES = ["XKF1", "XKF2", "XKF3", "XKF4", "XKF5", "XKFS", "XKQ", "XKV1", "XKV2",
             "NKF1", "NKF2", "NKF3", "NKF4", "NKF5", "NKQ"]


def build_big_log(src: Path, dst: Path, target_mb: float) -> tuple[int, int]:
    """Write the repeated log; returns (copies, bytes)."""
    from pymavlink import DFReader

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        r = DFReader.DFReader_binary(str(src), zero_time_base=True)
    data = np.frombuffer(src.read_bytes(), dtype=np.uint8)
    recs = []  # (offset, length, is_header, has_time)
    for tid, f in r.formats.items():
        n = r.counts[tid] if tid < len(r.counts) else 0
        if not n:
            continue
        has_time = bool(f.columns) and f.columns[0] == "TimeUS" and f.format[0] == "Q"
        for ofs in r.offsets[tid][:n]:
            if ofs + f.len <= len(data):
                recs.append((ofs, f.len, f.name in HEADER_TYPES, has_time))
    recs.sort()
    ofs = np.array([x[0] for x in recs], np.int64)
    ln = np.array([x[1] for x in recs], np.int64)
    hdr = np.array([x[2] for x in recs], bool)
    tim = np.array([x[3] for x in recs], bool)

    def gather(sel):
        idx = np.concatenate([np.arange(o, o + n) for o, n in zip(ofs[sel], ln[sel])])
        return data[idx]

    header = gather(hdr)
    block = gather(~hdr).copy()
    # positions of the TimeUS fields inside the data block
    starts = np.concatenate([[0], np.cumsum(ln[~hdr])[:-1]])
    tpos = starts[tim[~hdr]] + 3
    tidx = tpos[:, None] + np.arange(8)[None, :]
    t0 = block[tidx].copy().view("<u8").reshape(-1)
    shift = int(t0.max() - t0.min()) + 1_000_000
    copies = max(1, int(target_mb * 1e6 // len(block)))
    WORK.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as fh:
        fh.write(header.tobytes())
        for k in range(copies):
            t = (t0 + np.uint64(k * shift)).view(np.uint8).reshape(-1, 8)
            block[tidx] = t
            fh.write(block.tobytes())
    return copies, dst.stat().st_size


CHILD = {
    "read": "import sys\nwith open(sys.argv[1],'rb',buffering=0) as f:\n"
            "    b=bytearray(1<<22)\n    n=0\n    while True:\n"
            "        k=f.readinto(b)\n        if not k: break\n        n+=k\n",
    "open_log": "import sys, time\nsys.path.insert(0, %r)\nt=time.perf_counter()\n"
                "from parsers import open_log\nlog=open_log(sys.argv[1])\n"
                "print(f'{sum(s.n for s in log.streams)} stream rows, in-process "
                "{time.perf_counter()-t:.2f} s', file=sys.stderr)\n" % str(REPO),
    "pymavlink_all": "import sys, contextlib, io\nfrom pymavlink import DFReader\n"
                     "with contextlib.redirect_stdout(io.StringIO()):\n"
                     "    r=DFReader.DFReader_binary(sys.argv[1], zero_time_base=True)\nn=0\n"
                     "while r.recv_msg() is not None: n+=1\nprint(n, file=sys.stderr)\n",
    "pymavlink_ekf": "import sys, contextlib, io\nfrom pymavlink import DFReader\n"
                     "with contextlib.redirect_stdout(io.StringIO()):\n"
                     "    r=DFReader.DFReader_binary(sys.argv[1], zero_time_base=True)\nn=0\n"
                     f"while r.recv_match(type={EKF_TYPES!r}, strict=True) is not None: n+=1\n"
                     "print(n, file=sys.stderr)\n",
}


CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run_child(argv: list[str]) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MB, last stderr line) of one child process."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         env=CHILD_ENV)
    err = p.stderr.read().decode(errors="replace").strip().splitlines()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    note = err[-1] if err else ""
    if p.returncode:
        note = f"exit {p.returncode}: {note}"
    return wall, ru.ru_maxrss / 1024.0, note


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=DEFAULT_LOG)
    ap.add_argument("--mb", type=float, default=100.0)
    ap.add_argument("--keep", action="store_true", help="keep the big log in benchmarks/_work")
    ap.add_argument("--repeat", type=int, default=5, help="runs per step; the best wall time is kept")
    ap.add_argument("--build-only", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not args.log.exists():
        print(f"source log {args.log} not found (set EKF_AUDITOR_REAL_LOGS)", file=sys.stderr)
        return 2
    if args.build_only:
        copies, size = build_big_log(args.log, args.build_only, args.mb)
        print(copies, size)
        return 0
    big = WORK / f"big_{args.log.stem[:40]}.bin"
    t = time.perf_counter()
    # built in a child so this process stays small: forked children start from its RSS
    out = subprocess.run([sys.executable, __file__, "--log", str(args.log), "--mb", str(args.mb),
                          "--build-only", str(big)], check=True, capture_output=True, text=True)
    copies, size = (int(x) for x in out.stdout.split())
    mb = size / 1e6
    print(f"built {big.relative_to(REPO)}: {mb:.1f} MB ({copies} copies of {args.log.name}) "
          f"in {time.perf_counter() - t:.1f} s")

    py = sys.executable
    check = REPO / "auditor" / "commands" / "check.py"
    runs = [("plain file read", [py, "-c", CHILD["read"], str(big)])]
    tiny = args.log.parent / "pymavlink__test.BIN"
    if check.exists():
        runs.append(("ekf-audit check (end to end)",
                     [py, "-m", "auditor", "check", str(big), "--json", "/dev/null", "-q"]))
        if tiny.exists():  # the CLI's fixed cost (interpreter, imports) on a 64 KiB log
            runs.append(("ekf-audit check, 64 KiB log",
                         [py, "-m", "auditor", "check", str(tiny), "--json", "/dev/null", "-q"]))
    else:
        print("auditor/commands/check.py not found: timing parsers.open_log as the audit")
    runs += [("parsers.open_log only", [py, "-c", CHILD["open_log"], str(big)]),
             ("pymavlink iterate all", [py, "-c", CHILD["pymavlink_all"], str(big)]),
             ("pymavlink recv_match EKF strict", [py, "-c", CHILD["pymavlink_ekf"], str(big)])]
    res = {}
    run_child(runs[1][1])  # warm-up: bytecode cache and page cache
    # rounds of every step, interleaved: the VM's speed drifts over a minute, and each step is
    # sampled over the same period (a step's repeats back to back could all land in a slow spell)
    best: dict[str, tuple[float, float, str]] = {}
    for _ in range(max(1, args.repeat)):
        for name, argv in runs:
            got = run_child(argv)
            best[name] = min(best.get(name, got), got)
    print(f"{'step':34s} {'s':>8s} {'MB/s':>9s} {'peak RSS MB':>12s}  note (best of {args.repeat})")
    for name, _ in runs:
        wall, rss, note = best[name]
        res[name] = (wall, rss)
        print(f"{name:34s} {wall:8.2f} {mb / wall:9.1f} {rss:12.1f}  {note[:60]}")
    audit = res.get("ekf-audit check (end to end)", res["parsers.open_log only"])
    full = res["pymavlink iterate all"][0]
    load = os.getloadavg()[0]
    print(f"\nfile size {mb:.1f} MB; load average {load:.1f} on {os.cpu_count()} CPUs")
    if "ekf-audit check, 64 KiB log" in res:
        fixed = res["ekf-audit check, 64 KiB log"][0]
        print(f"ekf-audit fixed start-up cost {fixed:.2f} s; audit minus start-up "
              f"{audit[0] - fixed:.2f} s -> pymavlink iterate-all / that = "
              f"{full / max(audit[0] - fixed, 1e-9):.1f}x")
    print(f"pymavlink iterate-all / parsers.open_log = "
          f"{full / res['parsers.open_log only'][0]:.1f}x")
    print(f"pymavlink iterate-all / audit end-to-end = {full / audit[0]:.1f}x (target >= 20x)")
    print(f"pymavlink recv_match EKF / audit end-to-end = "
          f"{res['pymavlink recv_match EKF strict'][0] / audit[0]:.1f}x")
    print(f"audit end-to-end / plain read = {audit[0] / res['plain file read'][0]:.1f}x")
    print(f"audit peak RSS {audit[1]:.0f} MB vs file {mb:.0f} MB "
          f"({'below' if audit[1] < mb else 'ABOVE'} the file size)")
    if not args.keep:
        big.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
