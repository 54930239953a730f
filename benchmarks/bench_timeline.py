"""Benchmark: how long writing the rerun .rrd takes for a ~100 MB log, and how big it gets.

Two cases:

1. **A real ~100 MB ULog**, made by repeating a real log's data section with every uint64
   ``*time*`` field shifted forward (so each topic stays monotonic), the definitions and
   subscriptions kept once. Timed: parse (``open_log``), audit, ``write_rrd``.
2. **High-rate synthetic streams** (in memory): what a log with full-rate innovation logging
   holds (default 2 instances x 8 sensors x 3 axes at 50 Hz for 1 h), timed for ``write_rrd``
   only, to show the writer's cost per sample.

Usage::

    python benchmarks/bench_timeline.py [--source LOG] [--mb 100] [--hours 1.0] [--log BIG_LOG ...]

Files go to ``benchmarks/_work/`` (git-ignored); the big log is reused when present.
"""

from __future__ import annotations

import argparse
import os
import re
import struct
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
WORK = REPO / "benchmarks" / "_work"
REAL_LOGS = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS") or REPO.parent / "shared" / "real_logs")
DEFAULT_SOURCE = REAL_LOGS / "flight-review-rs__ekf_failure.ulg"

_SIZES = {"int8_t": 1, "uint8_t": 1, "bool": 1, "char": 1, "int16_t": 2, "uint16_t": 2,
          "int32_t": 4, "uint32_t": 4, "float": 4, "int64_t": 8, "uint64_t": 8, "double": 8}
_FIELD = re.compile(r"^([A-Za-z0-9_]+)(?:\[(\d+)\])?$")


def _layout(name: str, formats: dict[str, list[tuple[str, str]]], cache: dict) -> tuple[int, list[int]]:
    """(size, offsets of uint64 fields whose name contains "time") of a ULog format."""
    if name in cache:
        return cache[name]
    size, stamps = 0, []
    for ftype, fname in formats.get(name, []):
        m = _FIELD.match(ftype)
        if not m:
            continue
        base, count = m.group(1), int(m.group(2) or 1)
        if base in _SIZES:
            if base == "uint64_t" and "time" in fname:
                stamps += [size + 8 * i for i in range(count)]
            size += _SIZES[base] * count
        else:
            sub_size, sub_stamps = _layout(base, formats, cache)
            for i in range(count):
                stamps += [size + sub_size * i + s for s in sub_stamps]
            size += sub_size * count
    cache[name] = (size, stamps)
    return cache[name]


def build_big_ulog(src: Path, dst: Path, target_bytes: int) -> Path:
    """Repeat ``src``'s data messages (D, L, C, S, O) with shifted timestamps up to ``target_bytes``."""
    raw = src.read_bytes()
    pos, defs_end = 16, None
    formats: dict[str, list[tuple[str, str]]] = {}
    subs: dict[int, str] = {}
    body_parts, patches, body_len = [], [], 0
    while pos + 3 <= len(raw):
        size, typ = struct.unpack_from("<HB", raw, pos)
        end = pos + 3 + size
        if end > len(raw) or not size:
            break
        kind = chr(typ)
        if kind == "F":
            text = raw[pos + 3:end].decode("ascii", "replace")
            name, _, fields = text.partition(":")
            formats[name] = [tuple(f.split(" ", 1)) for f in fields.split(";") if " " in f]
        elif kind == "A":
            _, msg_id = struct.unpack_from("<BH", raw, pos + 3)
            subs[msg_id] = raw[pos + 6:end].decode("ascii", "replace")
        if defs_end is None and kind in "ADLCSOR":
            defs_end = pos
        if kind in "DLCSO":
            if kind == "D":
                (msg_id,) = struct.unpack_from("<H", raw, pos + 3)
                _, stamps = _layout(subs.get(msg_id, ""), formats, {})
                patches += [body_len + 5 + s for s in stamps if s + 8 <= size - 2]
            elif kind == "L":
                patches.append(body_len + 4)
            elif kind == "C":
                patches.append(body_len + 6)
            body_parts.append(raw[pos:end])
            body_len += end - pos
        pos = end
    if defs_end is None:
        raise SystemExit(f"{src}: no data section found")
    body = np.frombuffer(b"".join(body_parts), dtype=np.uint8)
    idx = np.asarray(patches, dtype=np.int64)[:, None] + np.arange(8)
    stamps = body[idx].copy().view("<u8").ravel()
    live = stamps[(stamps > 0) & (stamps < 10**13)]  # ignore UTC-like or garbage values
    span = int(live.max() - live.min()) + 1_000_000 if len(live) else 1_000_000
    repeats = max(0, int(np.ceil((target_bytes - len(raw)) / max(1, len(body)))))
    with open(dst, "wb") as fh:
        fh.write(raw[:pos])
        for r in range(1, repeats + 1):
            shifted = np.where((stamps > 0) & (stamps < 10**13), stamps + np.uint64(r * span), stamps)
            out = body.copy()
            out[idx] = shifted.astype("<u8").view(np.uint8).reshape(-1, 8)
            fh.write(out.tobytes())
    return dst


def _timed(label, fn, results):
    t = time.perf_counter()
    value = fn()
    results[label] = time.perf_counter() - t
    return value


def _points(log) -> int:
    n = sum(s.n * (3 * s.dim + 2) for s in log.streams)   # innovation, sigma x1..4, nis, test ratio
    if log.motion is not None:
        rate_t = log.motion.angular_rate_time_us
        n += 3 * len(log.motion.time_us) + 2 * (0 if rate_t is None else len(rate_t))
    return int(n)


def bench_real(source: Path, mb: float, big: Path | None = None) -> None:
    from auditor import evaluate
    from auditor.timeline import write_rrd
    from parsers import open_log

    WORK.mkdir(parents=True, exist_ok=True)
    big = big or WORK / f"big_{source.stem}_{int(mb)}MB.ulg"
    if not big.exists():
        t = time.perf_counter()
        build_big_ulog(source, big, int(mb * 1e6))
        print(f"built {big.name}: {big.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s "
              f"(from {source.name}, {source.stat().st_size / 1e6:.1f} MB)")
    res: dict[str, float] = {}
    log = _timed("parse", lambda: open_log(big), res)
    report = _timed("audit", lambda: evaluate(log), res)
    rrd = WORK / (big.stem + ".rrd")
    _timed("write_rrd", lambda: write_rrd(log, report, rrd), res)   # cold: includes rerun/pyarrow imports
    _timed("write_rrd_warm", lambda: write_rrd(log, report, rrd), res)
    samples = sum(s.n for s in log.streams)
    print(f"[real] {big.name}: {big.stat().st_size / 1e6:.1f} MB {log.format} log, {log.duration_s / 60:.0f} min, "
          f"{len(log.streams)} streams, {samples} innovation samples, ~{_points(log) / 1e6:.2f} M points")
    print(f"[real]   parse {res['parse']:.2f} s | audit {res['audit']:.2f} s | "
          f"write_rrd {res['write_rrd']:.2f} s cold (incl. rerun import), {res['write_rrd_warm']:.2f} s warm | "
          f".rrd {rrd.stat().st_size / 1e6:.1f} MB")


def synthetic_log(hours: float, rate_hz: float = 50.0, instances: int = 2):
    from parsers.model import FlightLog, InnovationStream, Motion, Provenance

    rng = np.random.default_rng(0)
    n = int(hours * 3600 * rate_hz)
    t = 1_000_000 + (np.arange(n) * (1e6 / rate_hz)).astype(np.int64)
    sensors = ["gnss_pos", "gnss_vel", "baro_hgt", "mag", "ev_pos", "ev_vel", "rng_hgt", "airspeed"]
    streams = []
    for inst in range(instances):
        for sensor in sensors:
            k = 1 if sensor in ("baro_hgt", "rng_hgt", "airspeed") else 3
            var = np.full((n, k), 0.5)
            innov = rng.standard_normal((n, k)).astype(np.float64) * 0.7
            tr = innov**2 / (25 * var)
            rej = tr.max(axis=1) > 1
            streams.append(InnovationStream(
                sensor=sensor, instance=inst, time_us=t + inst * 100, innovation=innov,
                innovation_variance=var, test_ratio=tr, gate=5.0, fused=~rej, rejected=rej,
                axes=("N", "E", "D")[:k] if k == 3 else ("D",), units="m",
                provenance=Provenance("synthetic", [])))
    motion = Motion(time_us=t, velocity_ned=rng.standard_normal((n, 3)),
                    angular_rate=rng.standard_normal((n, 3)) * 0.1, angular_rate_time_us=t)
    return FlightLog(path="synthetic.ulg", format="sim", autopilot="sim", firmware="", vehicle="",
                     start_us=int(t[0]), end_us=int(t[-1]), sha256="00" * 32, streams=streams,
                     in_air=[(int(t[0]), int(t[-1]))], in_air_source="synthetic", parameters={},
                     primary=[(int(t[0]), 0)], motion=motion)


def bench_synthetic(hours: float) -> None:
    from auditor.timeline import write_rrd

    WORK.mkdir(parents=True, exist_ok=True)
    log = synthetic_log(hours)
    write_rrd(synthetic_log(0.01), None, WORK / "warmup.rrd")  # imports and one-time init
    rrd = WORK / "synthetic_highrate.rrd"
    res: dict[str, float] = {}
    _timed("write_rrd", lambda: write_rrd(log, None, rrd), res)
    samples = sum(s.n for s in log.streams)
    print(f"[synthetic] {len(log.streams)} streams at 50 Hz for {hours:g} h: {samples / 1e6:.2f} M innovation "
          f"samples, ~{_points(log) / 1e6:.1f} M points")
    print(f"[synthetic]   write_rrd {res['write_rrd']:.2f} s "
          f"({_points(log) / res['write_rrd'] / 1e6:.1f} M points/s) | .rrd {rrd.stat().st_size / 1e6:.1f} MB")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="real ULog to repeat")
    ap.add_argument("--mb", type=float, default=100.0, help="size of the repeated log (MB)")
    ap.add_argument("--log", type=Path, action="append", default=[],
                    help="also time an existing big log (any format), e.g. benchmarks/_work/*.bin")
    ap.add_argument("--hours", type=float, default=1.0, help="duration of the synthetic high-rate flight")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_real:
        if args.source.exists():
            bench_real(args.source, args.mb)
        else:
            print(f"[real] skipped: {args.source} not found (set EKF_AUDITOR_REAL_LOGS)")
    for path in args.log:
        bench_real(args.source, args.mb, big=path)
    if not args.skip_synthetic:
        bench_synthetic(args.hours)
    return 0


if __name__ == "__main__":
    sys.exit(main())
