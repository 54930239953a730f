"""Peak memory of a whole audit on big logs: ~500 MB ULog and ~500 MB DataFlash, built in a temp dir.

    python benchmarks/bench_memory.py               # 500 MB each (needs ~1 GB of free disk in $TMPDIR)
    python benchmarks/bench_memory.py --mb 200 --only dataflash

Each big log is a real log repeated with shifted time stamps (the builders of bench_ulog.py and
bench_dataflash.py), written to a temporary folder that is removed afterwards (no big file is
kept or committed).  The audit runs as ``python -m auditor check BIG --json FILE -q`` in a child
process; its peak RSS comes from ``os.wait4`` (the kernel's ru_maxrss of that child alone).  The
target (issue 15) is peak RSS <= 0.5 x the file size.  Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or ROOT.parent / "shared" / "real_logs")
if not REAL_LOGS.is_dir():
    REAL_LOGS = Path("/work/shared/real_logs")
SOURCES = {"ulog": REAL_LOGS / "flight-review-rs__ekf_failure.ulg",
           "dataflash": REAL_LOGS / "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"}


def _module(name: str):
    spec = importlib.util.spec_from_file_location(f"ekf_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def build(kind: str, mb: float, folder: Path) -> Path:
    if kind == "ulog":
        mod = _module("bench_ulog")
        mod.WORK = folder            # build_big_ulog writes into its WORK folder
        return mod.build_big_ulog(SOURCES["ulog"], mb)
    mod = _module("bench_dataflash")
    dst = folder / "big.bin"
    mod.build_big_log(SOURCES["dataflash"], dst, mb)
    return dst


def audit_peak(path: Path, out_json: Path) -> tuple[float, float, int]:
    """(wall s, peak RSS bytes of the audit child, exit code)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "auditor", "check", str(path), "--json", str(out_json), "-q"],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace").strip()
    proc.stderr.close()
    if err:
        print("   stderr:", err.splitlines()[-1][:200])
    return wall, usage.ru_maxrss * 1024.0, proc.returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=500.0, help="size of each built log (default 500)")
    ap.add_argument("--only", choices=sorted(SOURCES), help="one format only")
    args = ap.parse_args(argv)
    kinds = [args.only] if args.only else ["ulog", "dataflash"]
    with tempfile.TemporaryDirectory(prefix="ekf-bench-memory-") as tmp:
        folder = Path(tmp)
        for kind in kinds:
            t = time.perf_counter()
            big = build(kind, args.mb, folder)
            size = big.stat().st_size
            print(f"{kind}: built {size / 1e6:.0f} MB from {SOURCES[kind].name} in {time.perf_counter() - t:.0f} s")
            wall, peak, rc = audit_peak(big, folder / f"{kind}.json")
            print(f"{kind}: ekf-audit check {size / 1e6:.0f} MB: exit {rc}, {wall:.1f} s wall, peak RSS "
                  f"{peak / 1e6:.0f} MB = {peak / size:.3f} x the file size (target <= 0.5)")
            big.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
