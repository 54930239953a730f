"""Benchmark of the web page and the HTML report (issue 11, "Benchmark line").

    python benchmarks/bench_web.py [--mb 100] [--repeat 3] [--keep]

For a sample log and for ~100 MB logs built in a temporary directory the way
benchmarks/bench_ulog.py (ULog: the real log's data section repeated with shifted timestamps) and
benchmarks/bench_dataflash.py (DataFlash: the same for TimeUS) build theirs, it prints

* **page**: the time from the end of the upload (the browser's ``xhr.upload`` load event) to the
  result view drawn (the frame after result.js rendered the table and every uPlot canvas) in
  headless Chromium against ``ekf-audit serve`` on 127.0.0.1, read from the page's
  ``performance.mark`` entries; best and median of --repeat uploads;
* **report**: the self-contained HTML report's size and the time to write it (plot series,
  rendering, atomic write) after the audit, plus the audit itself, in this process.

Nothing here asserts; it prints figures. Needs /usr/bin/chromium and /usr/bin/chromedriver.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
SAMPLE = REPO / "sample_logs" / "sim_overconfident_gnss.ulg"
# the real logs the other benchmarks repeat; the repository's sample_logs/ holds copies of both
ULOG_SOURCE = REPO / "sample_logs" / "flight-review-rs__ekf_failure.ulg"
DATAFLASH_SOURCE = REPO / "sample_logs" / "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"


def build_logs(tmp: Path, mb: float) -> list[Path]:
    import bench_dataflash
    import bench_ulog

    logs = [SAMPLE]
    if ULOG_SOURCE.exists():
        bench_ulog.WORK = tmp                     # its builder writes into WORK
        logs.append(bench_ulog.build_big_ulog(ULOG_SOURCE, mb))
    else:
        print(f"skipping the big ULog: {ULOG_SOURCE} not found")
    if DATAFLASH_SOURCE.exists():
        dst = tmp / f"big_{DATAFLASH_SOURCE.stem}.BIN"
        bench_dataflash.WORK = tmp
        bench_dataflash.build_big_log(DATAFLASH_SOURCE, dst, mb)
        logs.append(dst)
    else:
        print(f"skipping the big DataFlash log: {DATAFLASH_SOURCE} not found")
    return logs


def bench_report(path: Path, out_dir: Path, repeat: int) -> dict:
    from auditor import audit
    from auditor.report.html import write_report
    from parsers import open_log

    t = time.perf_counter()
    log = open_log(path)
    result = audit(log)
    audit_s = time.perf_counter() - t
    times, size = [], 0
    for _ in range(repeat):
        t = time.perf_counter()
        size = write_report(log, result, out_dir / (path.stem + ".html"))
        times.append(time.perf_counter() - t)
    return {"audit_s": audit_s, "write_s": min(times), "write_med_s": statistics.median(times), "bytes": size}


def start_server(tmp: Path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(tmp)}
    err = open(tmp / "server.err", "w")
    proc = subprocess.Popen([sys.executable, "-m", "auditor", "serve", "--port", "0", "--workers", "2"],
                            cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    return proc, proc.stdout.readline().strip()


def browser(tmp: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--window-size=1400,1000", f"--user-data-dir={tmp / 'profile'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)


def bench_page(driver, url: str, path: Path, repeat: int) -> dict:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    gaps, upload_s = [], []
    for _ in range(repeat):
        driver.get(url)
        t = time.perf_counter()
        driver.find_element(By.ID, "file-input").send_keys(str(path))
        name = path.name
        try:
            WebDriverWait(driver, 900, poll_frequency=0.05).until(lambda d: d.execute_script(
                "return performance.getEntriesByName(arguments[0]).length > 0", "ekf-drawn:" + name))
        except Exception:
            state = driver.execute_script("return document.getElementById('uploads').textContent")
            print(f"  {name}: not drawn after 900 s; the page shows: {state!r}; console: "
                  f"{[e['message'] for e in driver.get_log('browser')][:5]}")
            raise
        wall = time.perf_counter() - t
        marks = driver.execute_script(
            "return [performance.getEntriesByName(arguments[0])[0].startTime,"
            " performance.getEntriesByName(arguments[1])[0].startTime]",
            "ekf-upload-end:" + name, "ekf-drawn:" + name)
        gaps.append((marks[1] - marks[0]) / 1000)
        upload_s.append(wall - gaps[-1])
        canvases = driver.execute_script("return document.querySelectorAll('#ekf-result canvas').length")
        for a in json.loads(driver.execute_script(
                "return JSON.stringify([...document.querySelectorAll('#uploads li')].map(li => li.dataset.id))")):
            if a:   # keep the server's memory flat between rounds
                driver.execute_script("fetch('/api/audits/' + arguments[0], {method: 'DELETE'})", a)
    return {"best_s": min(gaps), "median_s": statistics.median(gaps), "upload_and_select_s": min(upload_s),
            "canvases": canvases}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=100.0, help="size of the built logs (default 100)")
    ap.add_argument("--repeat", type=int, default=3, help="uploads / report writes per log (best is printed)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary directory (logs, reports)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ekf-audit-bench-web-"))
    proc = driver = None
    try:
        logs = build_logs(tmp, args.mb)
        print(f"{'log':52s} {'MB':>7s} {'audit s':>8s} {'report write s':>15s} {'report MB':>10s} "
              f"{'upload end -> drawn s':>22s} {'canvases':>9s}")
        proc, url = start_server(tmp)
        driver = browser(tmp)
        for path in logs:
            rep = bench_report(path, tmp, args.repeat)
            page = bench_page(driver, url, path, args.repeat if path == SAMPLE else max(1, args.repeat - 1))
            print(f"{path.name[:52]:52s} {path.stat().st_size / 1e6:7.1f} {rep['audit_s']:8.2f} "
                  f"{rep['write_s']:8.2f} (med {rep['write_med_s']:.2f}) {rep['bytes'] / 1e6:10.2f} "
                  f"{page['best_s']:10.2f} (med {page['median_s']:.2f}) {page['canvases']:9d}", flush=True)
    finally:
        if driver is not None:
            driver.quit()
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=60)
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
