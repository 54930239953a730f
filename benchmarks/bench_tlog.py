"""Benchmark the MAVLink telemetry-log path on a large tlog (a script, not a test).

Builds ``benchmarks/_work/big_telemetry.tlog`` by repeating the shared real tlog's records (each
copy's 8-byte receive times shifted past the previous copy) to about ``--mb`` MB, then times, each
in a fresh child process and best of ``--repeat``: ``parsers.open_log`` (the auditor's reader),
``python -m auditor check FILE --json /dev/null`` end to end, and pymavlink iterating every
message of the file (``mavlogfile.recv_msg``).  Peak RSS is the child's ``ru_maxrss``.

    python benchmarks/bench_tlog.py [--mb 50] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "benchmarks" / "_work"
SRC = (Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or REPO.parent / "shared" / "real_logs")
       / "masterthesis-target-system__baseline_20260406_010254__telemetry.tlog")


def records(data: bytes):
    """(offset, length) of each tlog record: 8-byte time + one MAVLink v1/v2 frame."""
    pos, out = 0, []
    while pos + 10 <= len(data):
        magic, n = data[pos + 8], data[pos + 9]
        if magic == 0xFE:
            size = 8 + 8 + n
        elif magic == 0xFD:
            size = 8 + 12 + n + (13 if data[pos + 10] & 1 else 0)
        else:
            break
        out.append((pos, size))
        pos += size
    return out


def build(mb: float) -> Path:
    WORK.mkdir(parents=True, exist_ok=True)
    dst = WORK / "big_telemetry.tlog"
    data = SRC.read_bytes()
    recs = records(data)
    t0 = struct.unpack(">Q", data[0:8])[0]
    span = struct.unpack(">Q", data[recs[-1][0]:recs[-1][0] + 8])[0] - t0 + 1_000_000
    copies = max(1, int(mb * 1e6 / len(data)))
    with open(dst, "wb") as fh:
        for k in range(copies):
            for off, size in recs:
                t = struct.unpack(">Q", data[off:off + 8])[0] + k * span
                fh.write(struct.pack(">Q", t) + data[off + 8:off + size])
    return dst


STEPS = {
    "open_log": "from parsers import open_log; open_log({p!r})",
    "check": None,
    "pymavlink recv_msg (all)": ("from pymavlink import mavutil\nm = mavutil.mavlogfile({p!r})\n"
                                 "while m.recv_msg() is not None: pass"),
}


def run(step: str, path: Path) -> tuple[float, float]:
    if step == "check":
        cmd = [sys.executable, "-m", "auditor", "check", str(path), "--json", "/dev/null", "-q"]
    else:
        cmd = [sys.executable, "-c", STEPS[step].format(p=str(path))]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise SystemExit(f"{step} failed (status {status})")
    return wall, ru.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=50.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    path = build(a.mb)
    size = path.stat().st_size / 1e6
    print(f"{path.name}: {size:.1f} MB, {len(records(path.read_bytes()))} records")
    best: dict[str, tuple[float, float]] = {}
    for _ in range(a.repeat):
        for step in STEPS:
            wall, rss = run(step, path)
            if step not in best or wall < best[step][0]:
                best[step] = (wall, rss)
    for step, (wall, rss) in best.items():
        print(f"  {step:<28} {wall:7.2f} s  {size / wall:6.1f} MB/s  peak RSS {rss:6.0f} MB")


if __name__ == "__main__":
    main()
