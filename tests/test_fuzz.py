"""benchmarks/fuzz.py on the bundled sample logs: damaged logs never raise an uncaught exception,
never hang, never report a parser bug, and every error is one printable line naming the file.

A fixed seed and case range (the first 200 cases of seed 2026): the harness itself is
deterministic, so a failure here reproduces with ``python benchmarks/fuzz.py --seed 2026 --case N
--logs 'sample_logs/*.*' --write-failures DIR``.
"""

from __future__ import annotations

from conftest import REPO, fuzz_module


def test_cases_are_deterministic():
    fuzz = fuzz_module()
    files = sorted((REPO / "sample_logs").glob("*.bin"))[:2]
    blobs = {f: f.read_bytes() for f in files}
    a = [fuzz.make_case(5, i, files, blobs) for i in range(20)]
    b = [fuzz.make_case(5, i, files, blobs) for i in range(20)]
    assert a == b
    assert len({kind.split("+")[0] for _, kind, _ in a}) > 5      # the cases differ in kind
    assert any(data != blobs[src] for src, _, data in a)


def test_two_hundred_damaged_logs(tmp_path):
    fuzz = fuzz_module()
    files = sorted(p for p in (REPO / "sample_logs").iterdir() if p.suffix.lower() in (".ulg", ".bin"))
    assert len(files) >= 8
    summary = fuzz.fuzz(files, 200, 2026, timeout_s=30.0, mem_mb=2048,
                        write_failures=str(tmp_path / "failures"))
    assert summary["cases"] == 200
    bad = {k: v for k, v in summary["outcomes"].items() if k not in ("ok", "log_error")}
    assert bad == {}, summary["failure_signatures"]
    assert summary["outcomes"].get("ok", 0) > 100           # most damage costs only itself
    assert all(v["outcome"] == "ok" for v in summary["undamaged"].values())
