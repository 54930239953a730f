"""Mutation fuzzing of the whole audit (open_log + audit + the JSON report) over real logs.

    python benchmarks/fuzz.py --cases 10000 --seed 1                 # the shared real logs
    python benchmarks/fuzz.py --cases 300 --logs sample_logs/*.bin --write-failures /tmp/fails
    python benchmarks/fuzz.py --seed 1 --case 4711 --write-failures /tmp/one   # one case again

Every case is deterministic from (seed, case index): the index picks a seed file and a mutation
kind, and a ``random.Random`` seeded with both draws the mutation's positions and bytes, so a
case is re-made exactly from its index.  Each case runs in a child forked from this process (the
libraries are imported once, here) with a memory cap (``resource.setrlimit(RLIMIT_AS)``) and a
wall-clock timeout (the child is killed).  Outcomes:

    ok              the audit ran (whatever it found)
    log_error       a LogError: one printable line naming the file (the expected answer for a file
                    with nothing readable)
    internal_error  a LogError that reports a parser bug ("internal error in ...")
    bad_message     a LogError whose message is not one printable line naming the file
    uncaught        any other exception (a traceback in the CLI)
    timeout         killed after --timeout seconds
    memory          MemoryError under the cap
    crash           the child died (signal, or exited without a result)

Only ok and log_error are passes.  The summary gives the counts by outcome, by seed file and by
mutation, the slowest cases (wall and CPU time, and CPU time relative to the same log
undamaged, scaled by the file's growth where the damage added bytes), the largest peak-RSS growth relative to the file size, and one line per failure
signature.  ``--write-failures DIR`` writes every failing case's bytes and a JSON line about it.
Nothing here asserts: tests/test_fuzz.py runs a few hundred cases and asserts.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import random
import resource
import select
import signal
import struct
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

ULOG_MAGIC = b"ULog\x01\x12\x35"
DF_HEAD = b"\xa3\x95"
PASS = ("ok", "log_error")


# --------------------------------------------------------------------------------------------
# Structure-aware helpers: where the length fields and time stamps of each format are


def ulog_messages(raw: bytes, limit: int = 200_000) -> list[tuple[int, int, int]]:
    """(offset, type, size) of the first ``limit`` messages of a ULog, walked sequentially."""
    out, pos = [], 16
    while pos + 3 <= len(raw) and len(out) < limit:
        size = raw[pos] | raw[pos + 1] << 8
        if pos + 3 + size > len(raw):
            break
        out.append((pos, raw[pos + 2], size))
        pos += 3 + size
    return out


def dataflash_records(raw: bytes, limit: int = 400_000) -> list[tuple[int, int, int, bool]]:
    """(offset, type, length, has TimeUS) of the records of a DataFlash log, walked with its FMTs."""
    lengths = {0x80: 89}
    timed: set[int] = set()
    out, pos = [], 0
    while pos + 3 <= len(raw) and len(out) < limit:
        if raw[pos:pos + 2] != DF_HEAD:
            pos += 1
            continue
        typ = raw[pos + 2]
        n = lengths.get(typ)
        if n is None or pos + n > len(raw):
            pos += 1
            continue
        if typ == 0x80:
            t, length = raw[pos + 3], raw[pos + 4]
            fmt = raw[pos + 9:pos + 25].split(b"\0")[0]
            cols = raw[pos + 25:pos + 89].split(b"\0")[0]
            if length >= 3:
                lengths[t] = length
                if fmt.startswith(b"Q") and cols.startswith(b"TimeUS"):
                    timed.add(t)
        out.append((pos, typ, n, typ in timed))
        pos += n
    return out


# --------------------------------------------------------------------------------------------
# Mutations: each takes (rng, raw bytes, the other seed files) and returns the damaged bytes


def _span(rng, n, max_len):
    length = rng.randrange(1, max(2, min(max_len, n)))
    at = rng.randrange(0, max(1, n - length))
    return at, length


def m_bitflip(rng, raw, others):
    b = bytearray(raw)
    for _ in range(rng.randrange(1, 33)):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def m_byteset(rng, raw, others):
    b = bytearray(raw)
    for _ in range(rng.randrange(1, 65)):
        b[rng.randrange(len(b))] = rng.randrange(256)
    return bytes(b)


def m_truncate(rng, raw, others):
    return raw[:rng.randrange(1, len(raw))]


def m_truncate_head(rng, raw, others):
    """Cut inside the header / definitions / first FMT records."""
    return raw[:rng.randrange(1, min(len(raw), 65536))]


def m_duplicate_chunk(rng, raw, others):
    """A logger restart or SD card write repeated a block: time goes backwards after it."""
    at, length = _span(rng, len(raw), 1 << 18)
    chunk = raw[at:at + length]
    dest = at + length if rng.random() < 0.7 else rng.randrange(len(raw))
    return raw[:dest] + chunk + raw[dest:]


def m_delete_chunk(rng, raw, others):
    at, length = _span(rng, len(raw), 1 << 18)
    return raw[:at] + raw[at + length:]


def m_swap_chunks(rng, raw, others):
    a, la = _span(rng, len(raw), 1 << 16)
    b, lb = _span(rng, len(raw), 1 << 16)
    if a > b:
        a, la, b, lb = b, lb, a, la
    if a + la > b:
        return raw
    return raw[:a] + raw[b:b + lb] + raw[a + la:b] + raw[a:a + la] + raw[b + lb:]


def m_overwrite_random(rng, raw, others):
    at, length = _span(rng, len(raw), 1 << 16)
    return raw[:at] + rng.randbytes(length) + raw[at + length:]


def m_overwrite_zeros(rng, raw, others):
    at, length = _span(rng, len(raw), 1 << 16)
    return raw[:at] + bytes(length) + raw[at + length:]


def m_overwrite_ff(rng, raw, others):
    at, length = _span(rng, len(raw), 1 << 16)
    return raw[:at] + b"\xff" * length + raw[at + length:]


def m_insert_garbage(rng, raw, others):
    at = rng.randrange(len(raw))
    return raw[:at] + rng.randbytes(rng.randrange(1, 4096)) + raw[at:]


def m_splice(rng, raw, others):
    """The head of this log followed by the tail of another file (any format)."""
    other = rng.choice(others)
    return raw[:rng.randrange(1, len(raw))] + other[rng.randrange(len(other)):]


def m_magic_then_random(rng, raw, others):
    """A valid head (ULog header / first FMT records) and then random bytes."""
    head = raw[:rng.choice([16, 64, 300, 4096])]
    return head + rng.randbytes(rng.randrange(1, 1 << 20))


def m_two_logs(rng, raw, others):
    """A reboot: a second whole log (this one or another) appended in the same file."""
    return raw + rng.choice(others + [raw])


def m_length_field(rng, raw, others):
    """A message size (ULog) or an FMT Length (DataFlash) set to 0, 1, 0xFF or 0xFFFF."""
    b = bytearray(raw)
    if raw.startswith(ULOG_MAGIC):
        msgs = ulog_messages(raw)
        for _ in range(rng.randrange(1, 4)):
            if not msgs:
                break
            pos = rng.choice(msgs)[0]
            b[pos:pos + 2] = struct.pack("<H", rng.choice([0, 1, 0xFF, 0xFFFF, 0x8000]))
    else:
        fmts = [r[0] for r in dataflash_records(raw, 4000) if r[1] == 0x80]
        for _ in range(rng.randrange(1, 4)):
            if not fmts:
                break
            b[rng.choice(fmts) + 4] = rng.choice([0, 1, 2, 3, 0xFF])
    return bytes(b)


def _timestamps(raw: bytes):
    """Offsets of the 8-byte time stamps of the data messages (ULog) / timed records (DataFlash)."""
    if raw.startswith(ULOG_MAGIC):
        return [p + 5 for p, t, s in ulog_messages(raw) if t == ord("D") and s >= 10]
    return [p + 3 for p, t, n, timed in dataflash_records(raw) if timed]


def m_time_jump(rng, raw, others):
    """Every time stamp after a point shifted by up to +-1000 s (a clock jump)."""
    b = bytearray(raw)
    offs = _timestamps(raw)
    if not offs:
        return raw
    k = rng.randrange(len(offs))
    delta = rng.choice([-1, 1]) * rng.randrange(1, 1_000_000_000)
    for o in offs[k:]:
        t = int.from_bytes(b[o:o + 8], "little")
        b[o:o + 8] = ((t + delta) % (1 << 64)).to_bytes(8, "little")
    return bytes(b)


def m_time_reset(rng, raw, others):
    """The clock restarts near zero at a point (a reboot inside one log)."""
    b = bytearray(raw)
    offs = _timestamps(raw)
    if not offs:
        return raw
    k = rng.randrange(len(offs))
    t0 = int.from_bytes(b[offs[k]:offs[k] + 8], "little") - rng.randrange(0, 5_000_000)
    for o in offs[k:]:
        t = int.from_bytes(b[o:o + 8], "little")
        b[o:o + 8] = ((t - t0) % (1 << 64)).to_bytes(8, "little")
    return bytes(b)


def m_time_scramble(rng, raw, others):
    """Single time stamps set to random or repeated values (non-monotonic time)."""
    b = bytearray(raw)
    offs = _timestamps(raw)
    if not offs:
        return raw
    for _ in range(rng.randrange(1, 200)):
        o = rng.choice(offs)
        src = rng.choice(offs)
        b[o:o + 8] = b[src:src + 8] if rng.random() < 0.5 else rng.randbytes(8)
    return bytes(b)


MUTATIONS = {name[2:]: fn for name, fn in globals().items() if name.startswith("m_")}


def make_case(seed: int, index: int, files: list[Path], blobs: dict[Path, bytes]):
    """(seed file, mutation name, damaged bytes) of case ``index``: a pure function of its inputs."""
    rng = random.Random(f"{seed}/{index}")
    src = files[rng.randrange(len(files))]
    kind = sorted(MUTATIONS)[rng.randrange(len(MUTATIONS))]
    raw = blobs[src]
    others = [blobs[f] for f in files if f != src] or [raw]
    data = MUTATIONS[kind](rng, raw, others)
    if rng.random() < 0.15:   # a second, different damage on top
        kind2 = sorted(MUTATIONS)[rng.randrange(len(MUTATIONS))]
        data = MUTATIONS[kind2](rng, data, others) or data
        kind = f"{kind}+{kind2}"
    return src, kind, data or b"\0"


# --------------------------------------------------------------------------------------------
# Running one case in a forked child


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def _run_child(path: str, mem_bytes: int, wfd: int) -> None:
    """In the forked child: cap memory, audit ``path``, write one JSON result line, exit."""
    res: dict = {}
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with open("/proc/self/clear_refs", "w") as fh:   # reset the peak-RSS counter (VmHWM)
            fh.write("5")
        base = _status_kb("VmRSS")
        size = _status_kb("VmSize") * 1024
        resource.setrlimit(resource.RLIMIT_AS, (size + mem_bytes, size + mem_bytes))
        from auditor import audit
        from parsers import LogError, open_log

        c0 = time.process_time()
        try:
            result = audit(open_log(path))
            json.dumps(result.to_dict())
            res = {"outcome": "ok", "message": result.status}
        except LogError as exc:
            msg = str(exc)
            if not (msg.isprintable() and msg.startswith(path)):
                res = {"outcome": "bad_message", "message": msg}
            elif "internal error" in msg:
                res = {"outcome": "internal_error", "message": msg}
            else:
                res = {"outcome": "log_error", "message": msg}
        except MemoryError:
            res = {"outcome": "memory", "message": "MemoryError"}
        except BaseException as exc:  # noqa: BLE001 - the point of the harness
            tb = traceback.extract_tb(exc.__traceback__)
            where = [f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in tb[-3:]]
            res = {"outcome": "uncaught", "message": f"{type(exc).__name__}: {exc}"[:300],
                   "where": " <- ".join(reversed(where))}
        res["cpu_s"] = time.process_time() - c0
        res["rss_base_kb"] = base
        res["rss_peak_kb"] = _status_kb("VmHWM")
    except BaseException as exc:  # noqa: BLE001
        res = {"outcome": "crash", "message": f"harness: {type(exc).__name__}: {exc}"}
    os.write(wfd, (json.dumps(res) + "\n").encode())
    os._exit(0)


@dataclass
class Case:
    index: int
    seed_file: str
    mutation: str
    size: int
    outcome: str = ""
    message: str = ""
    where: str = ""
    wall_s: float = 0.0
    cpu_s: float = 0.0
    rss_growth_mb: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def signature(self) -> str:
        msg = self.message.split(" (")[0] if self.outcome == "log_error" else self.message
        for token in ("/", "'"):
            msg = msg.split(token)[0] if token == "'" else msg
        return f"{self.outcome}: {self.where or ''} {msg[:120]}".strip()


def run_case(path: str, timeout_s: float, mem_mb: int) -> dict:
    """Fork, run the case in the child, collect its result (or kill it at the timeout)."""
    r, w = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        _run_child(path, mem_mb << 20, w)
    os.close(w)
    buf = b""
    deadline = t0 + timeout_s
    timed_out = False
    try:
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([r], [], [], left)
            if not ready:
                continue
            chunk = os.read(r, 65536)
            if not chunk:
                break
            buf += chunk
    except KeyboardInterrupt:       # the run is being stopped: take the child down with it
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        os.close(r)
        raise
    wall = time.perf_counter() - t0
    if timed_out:
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    os.close(r)
    if timed_out:
        return {"outcome": "timeout", "message": f"killed after {timeout_s:g} s", "wall_s": wall}
    try:
        res = json.loads(buf.decode())
    except ValueError:
        sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
        return {"outcome": "crash", "message": f"child died (signal {sig}, status {status})", "wall_s": wall}
    res["wall_s"] = wall
    return res


# --------------------------------------------------------------------------------------------


def default_logs() -> list[Path]:
    shared = Path(os.environ.get("EKF_AUDITOR_REAL_LOGS", ROOT.parent / "shared" / "real_logs"))
    if not shared.is_dir():
        shared = Path("/work/shared/real_logs")
    return sorted(p for p in shared.iterdir() if p.suffix.lower() in (".ulg", ".bin", ".tlog"))


def fuzz(files: list[Path], cases: int, seed: int, *, timeout_s: float = 10.0, mem_mb: int = 2048,
         first: int = 0, write_failures: str | None = None, progress=None,
         json_path: str | None = None) -> dict:
    """Run ``cases`` cases (indices ``first`` ...) and return the summary dict.

    With ``json_path`` the summary so far is (atomically) rewritten every ``progress`` cases; an
    interruption (Ctrl-C, SIGTERM) ends the run early with the summary of the finished cases."""
    import parsers  # noqa: F401  - imported once here, shared by every forked child
    import auditor  # noqa: F401

    files = sorted(Path(f) for f in files)
    blobs = {f: f.read_bytes() for f in files}
    tmp = tempfile.mkdtemp(prefix="ekf-fuzz-")
    baseline = {}
    for f in files:   # each seed file undamaged: the reference for "a damaged log costs no more"
        res = run_case(str(f), max(timeout_s, 60.0), mem_mb)
        baseline[f.name] = dict(res, size=len(blobs[f]))
    results: list[Case] = []
    t_start = time.perf_counter()
    signal.signal(signal.SIGTERM, _interrupt)
    path = os.path.join(tmp, "none")
    try:
        for i in range(first, first + cases):
            src, kind, data = make_case(seed, i, files, blobs)
            path = os.path.join(tmp, f"case{i}{src.suffix}")
            with open(path, "wb") as fh:
                fh.write(data)
            res = run_case(path, timeout_s, mem_mb)
            c = Case(index=i, seed_file=src.name, mutation=kind, size=len(data),
                     outcome=res["outcome"], message=res.get("message", "").replace(path, "<case>"),
                     where=res.get("where", ""), wall_s=round(res["wall_s"], 3),
                     cpu_s=round(res.get("cpu_s", 0.0), 3),
                     rss_growth_mb=round(max(0, res.get("rss_peak_kb", 0) - res.get("rss_base_kb", 0)) / 1024, 1))
            results.append(c)
            if c.outcome not in PASS and write_failures:
                os.makedirs(write_failures, exist_ok=True)
                name = f"case{i:06d}_{kind.replace('+', '-')}_{src.name}"
                with open(os.path.join(write_failures, name), "wb") as fh:
                    fh.write(data)
                with open(os.path.join(write_failures, "failures.jsonl"), "a") as fh:
                    fh.write(json.dumps(dict(asdict(c), file=name, seed=seed)) + "\n")
            os.unlink(path)
            if progress and (i - first + 1) % progress == 0:
                bad = sum(r.outcome not in PASS for r in results)
                print(f"  {i - first + 1} cases, {bad} failing, {time.perf_counter() - t_start:.0f} s",
                      file=sys.stderr, flush=True)
                if json_path:
                    write_json(json_path, summarise(results, baseline, seed, time.perf_counter() - t_start))
    except KeyboardInterrupt:
        print(f"  interrupted after {len(results)} cases", file=sys.stderr, flush=True)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
    finally:
        os.rmdir(tmp)
    summary = summarise(results, baseline, seed, time.perf_counter() - t_start)
    if json_path:
        write_json(json_path, summary)
    return summary


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def write_json(path: str, summary: dict) -> None:
    from auditor.atomic import atomic_write
    with atomic_write(path) as fh:
        json.dump(summary, fh, indent=1)


def summarise(results: list[Case], baseline: dict, seed: int, elapsed: float) -> dict:
    def count(key):
        out: dict = {}
        for r in results:
            k = key(r)
            out.setdefault(k, {})
            out[k][r.outcome] = out[k].get(r.outcome, 0) + 1
        return dict(sorted(out.items()))

    outcomes: dict = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    signatures: dict = {}
    for r in results:
        if r.outcome not in PASS:
            signatures.setdefault(r.signature, []).append(r.index)
    for r in results:
        # CPU against the undamaged seed file's, scaled up where the damage made the file bigger
        # (a splice, an appended log): a damaged log should cost no more than the log undamaged
        base = baseline.get(r.seed_file, {})
        base_cpu = base.get("cpu_s") or 0.0
        grown = max(1.0, r.size / max(base.get("size", 1), 1))
        r.extra["cpu_vs_undamaged"] = round(r.cpu_s / (base_cpu * grown), 2) if base_cpu > 0.05 else None
        r.extra["rss_growth_per_file_byte"] = round(r.rss_growth_mb * (1 << 20) / max(r.size, 1), 3)
    slowest = sorted(results, key=lambda r: r.wall_s, reverse=True)[:5]
    ratio = [r for r in results if r.extra["cpu_vs_undamaged"] is not None]
    worst_ratio = sorted(ratio, key=lambda r: r.extra["cpu_vs_undamaged"], reverse=True)[:5]
    big = [r for r in results if r.size >= 1 << 20]   # memory relative to small files is start-up noise
    worst_mem = sorted(big, key=lambda r: r.extra["rss_growth_per_file_byte"], reverse=True)[:5]
    brief = lambda r: {"case": r.index, "seed_file": r.seed_file, "mutation": r.mutation,  # noqa: E731
                       "size": r.size, "outcome": r.outcome, "wall_s": r.wall_s, "cpu_s": r.cpu_s,
                       "rss_growth_mb": r.rss_growth_mb, **r.extra}
    return {
        "seed": seed, "cases": len(results), "elapsed_s": round(elapsed, 1),
        "outcomes": dict(sorted(outcomes.items())),
        "failing": sum(v for k, v in outcomes.items() if k not in PASS),
        "over_10_s": sum(r.wall_s > 10 for r in results),
        "by_seed_file": count(lambda r: r.seed_file),
        "by_mutation": count(lambda r: r.mutation.split("+")[0]),
        "undamaged": {k: {"outcome": v["outcome"], "cpu_s": round(v.get("cpu_s", 0), 3),
                          "rss_growth_mb": round(max(0, v.get("rss_peak_kb", 0) - v.get("rss_base_kb", 0)) / 1024, 1)}
                      for k, v in baseline.items()},
        "slowest": [brief(r) for r in slowest],
        "most_cpu_vs_undamaged": [brief(r) for r in worst_ratio],
        "most_memory_per_file_byte": [brief(r) for r in worst_mem],
        "failure_signatures": {k: {"count": len(v), "cases": v[:10]} for k, v in
                               sorted(signatures.items(), key=lambda kv: -len(kv[1]))},
    }


def print_summary(s: dict) -> None:
    print(f"seed {s['seed']}: {s['cases']} cases in {s['elapsed_s']:.0f} s; outcomes "
          + ", ".join(f"{k} {v}" for k, v in s["outcomes"].items())
          + f"; failing {s['failing']}; over 10 s {s['over_10_s']}")
    print("by seed file:")
    for k, v in s["by_seed_file"].items():
        print(f"  {k:70s} " + ", ".join(f"{o} {n}" for o, n in v.items()))
    print("by mutation:")
    for k, v in s["by_mutation"].items():
        print(f"  {k:20s} " + ", ".join(f"{o} {n}" for o, n in v.items()))
    print("slowest (wall):")
    for r in s["slowest"]:
        print(f"  case {r['case']} {r['mutation']} on {r['seed_file']} ({r['size']} B): {r['wall_s']:.2f} s wall, "
              f"{r['cpu_s']:.2f} s CPU, x{r['cpu_vs_undamaged']} the undamaged log's CPU, {r['outcome']}")
    print("most CPU relative to the undamaged log (scaled by growth):")
    for r in s["most_cpu_vs_undamaged"][:3]:
        print(f"  case {r['case']} {r['mutation']} on {r['seed_file']}: x{r['cpu_vs_undamaged']} "
              f"({r['cpu_s']:.2f} s CPU)")
    print("largest peak-RSS growth per file byte (files >= 1 MiB):")
    for r in s["most_memory_per_file_byte"][:3]:
        print(f"  case {r['case']} {r['mutation']} on {r['seed_file']} ({r['size'] / 1e6:.1f} MB): "
              f"+{r['rss_growth_mb']} MB = {r['rss_growth_per_file_byte']} x the file size")
    if s["failure_signatures"]:
        print("failure signatures:")
        for k, v in s["failure_signatures"].items():
            print(f"  {v['count']:5d}  {k}  (cases {v['cases']})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--case", type=int, help="run only this case index (to reproduce one)")
    ap.add_argument("--first", type=int, default=0, help="first case index")
    ap.add_argument("--logs", nargs="*", help="seed files (default: the shared real logs)")
    ap.add_argument("--timeout", type=float, default=10.0, help="per-case wall-clock limit, s")
    ap.add_argument("--mem-mb", type=int, default=2048, help="per-case address-space growth cap, MiB")
    ap.add_argument("--write-failures", metavar="DIR", help="write each failing case's bytes here")
    ap.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    ap.add_argument("--progress", type=int, default=500, help="print progress every N cases")
    args = ap.parse_args(argv)
    files = [Path(p) for pat in args.logs for p in sorted(glob.glob(pat))] if args.logs else default_logs()
    first, cases = (args.case, 1) if args.case is not None else (args.first, args.cases)
    s = fuzz(files, cases, args.seed, timeout_s=args.timeout, mem_mb=args.mem_mb, first=first,
             write_failures=args.write_failures, progress=args.progress, json_path=args.json)
    print_summary(s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
