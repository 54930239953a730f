"""The page and the HTML report in real headless Chromium (Selenium, Debian's chromium).

Each test checks what a user sees against the JSON the CLI/API wrote: the table's verdicts, the
plots drawn (canvases with pixels), no error in the browser console, and no request to any host
but the server (or, for the report, none but file://). Screenshots go to tests/artifacts/.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import urllib.parse
import urllib.request

from .conftest import ARTIFACTS, REPO, SAMPLES, XSS_NAME, XSS_SCENARIO, cli_json

PX4_LOG = SAMPLES / "sim_overconfident_gnss.ulg"
AP_LOG = SAMPLES / "sim_glitches.bin"


def wait_for(driver, script: str, timeout: float = 60):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.1).until(lambda d: d.execute_script(script))


def table_verdicts(driver) -> dict:
    rows = driver.execute_script("""
        return [...document.querySelectorAll('#ekf-result tr[data-sensor]')].map(
            r => [r.dataset.instance, r.dataset.sensor, r.querySelector('td.verdict').textContent]);""")
    return {(int(i), s): v for i, s, v in rows}


def drawn_canvases(driver) -> tuple[int, int]:
    """(canvases, canvases with at least one non-transparent pixel)."""
    return tuple(driver.execute_script("""
        const cs = [...document.querySelectorAll('#ekf-result canvas')];
        const drawn = cs.filter(c => {
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            for (let i = 3; i < d.length; i += 4) if (d[i] !== 0) return true;
            return false; });
        return [cs.length, drawn.length];"""))


def console_errors(driver) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def requested_urls(driver) -> list[str]:
    urls = []
    for entry in driver.get_log("performance"):
        msg = json.loads(entry["message"])["message"]
        if msg["method"] == "Network.requestWillBeSent":
            urls.append(msg["params"]["request"]["url"])
    return urls


def non_local(urls: list[str], allowed_netloc: str | None) -> list[str]:
    bad = []
    for u in urls:
        p = urllib.parse.urlsplit(u)
        if p.scheme in ("data", "blob", "about", "chrome", "chrome-untrusted", "devtools"):
            continue     # in-browser, no network (the new-tab page before the first navigation)
        if allowed_netloc is None and p.scheme == "file":
            continue
        if allowed_netloc is not None and p.scheme == "http" and p.netloc == allowed_netloc:
            continue
        bad.append(u)
    return bad


def api_audits(server) -> list[dict]:
    with urllib.request.urlopen(server.url + "api/audits", timeout=60) as r:
        return json.loads(r.read())


def test_page_upload_table_plots_and_errors(server, browser, tmp_path):
    from selenium.webdriver.common.by import By

    bad = tmp_path / "cut.bin"
    bad.write_bytes(b"\xa3\x95" + bytes(range(256)))
    browser.get(server.url)
    browser.find_element(By.ID, "file-input").send_keys("\n".join(str(p) for p in (PX4_LOG, AP_LOG, bad)))
    wait_for(browser, "return document.querySelectorAll('#uploads li[data-phase]').length === 3")
    wait_for(browser, "return document.getElementById('ekf-result').dataset.rendered === '1'")
    netloc = urllib.parse.urlsplit(server.url).netloc
    audits = {a["filename"]: a for a in api_audits(server)}

    # the failed log shows its one-line error (the API's, i.e. the CLI's); the others are audited
    failed = browser.find_element(By.CSS_SELECTOR, "#uploads li[data-phase=error]")
    assert failed.find_element(By.CSS_SELECTOR, ".phase").text == audits["cut.bin"]["error"]

    for name in (PX4_LOG.name, AP_LOG.name):
        audit = audits[name]
        assert audit["report"] == {**cli_json(SAMPLES / name), "log": {**cli_json(SAMPLES / name)["log"], "path": name}}
        browser.find_element(By.CSS_SELECTOR, f"#uploads li[data-id='{audit['id']}']").click()
        wait_for(browser, f"return document.getElementById('ekf-result').dataset.audit === '{audit['id']}' && "
                          "document.getElementById('ekf-result').dataset.rendered === '1'")
        expected = {(s["instance"], s["sensor"]): s["verdict"] for s in audit["report"]["sensors"]}
        assert table_verdicts(browser) == expected
        total, drawn = drawn_canvases(browser)
        streams = sum(1 for s in audit["report"]["sensors"] if s["samples"] or s["logged_samples"])
        assert total >= streams and drawn == total, (total, drawn)
        assert browser.find_element(By.CSS_SELECTOR, ".ekf-filename").text == name
        if name == PX4_LOG.name:
            browser.save_screenshot(str(_artifact("web_page.png")))
            browser.execute_script("document.querySelector('.ekf-stream[data-sensor=gnss_pos]').scrollIntoView()")
            browser.save_screenshot(str(_artifact("web_plots.png")))
            pre = browser.execute_script("return document.querySelector('.ekf-paramfile').textContent")
            assert pre == audit["params"]["text"]
            assert all(r["param"] in pre for r in audit["report"]["recommendations"])

    assert console_errors(browser) == []
    assert non_local(requested_urls(browser), netloc) == []


def test_html_in_log_strings_renders_as_text(server, browser, crafted_log):
    from selenium.webdriver.common.by import By

    browser.get(server.url)
    browser.find_element(By.ID, "file-input").send_keys(str(crafted_log))
    wait_for(browser, "return document.getElementById('ekf-result').dataset.rendered === '1'")
    assert browser.execute_script("return window.__xss === undefined")
    assert browser.find_element(By.CSS_SELECTOR, ".ekf-filename").text == XSS_NAME
    assert browser.find_element(By.CSS_SELECTOR, "#uploads .name").text == XSS_NAME
    texts = browser.execute_script(
        "return [...document.querySelectorAll('.ekf-events td')].map(td => td.textContent)")
    assert any(XSS_SCENARIO in t for t in texts)
    assert browser.execute_script("return document.querySelectorAll('#ekf-result img, #ekf-result script').length") == 0
    assert console_errors(browser) == []


def test_html_report_from_file_url(browser, tmp_path):
    out = tmp_path / "flight report.html"
    proc = subprocess.run([sys.executable, "-m", "auditor", "report", str(PX4_LOG), "-o", str(out)], cwd=str(REPO),
                          env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    browser.get(out.as_uri())
    wait_for(browser, "return document.getElementById('ekf-result').dataset.rendered === '1'")
    report = cli_json(PX4_LOG)
    assert table_verdicts(browser) == {(s["instance"], s["sensor"]): s["verdict"] for s in report["sensors"]}
    total, drawn = drawn_canvases(browser)
    assert total > 0 and drawn == total
    headline = browser.execute_script("return document.querySelector('.ekf-headline').textContent")
    assert "EKF 0 GNSS position overconfident" in headline
    browser.save_screenshot(str(_artifact("html_report.png")))
    assert console_errors(browser) == []
    assert non_local(requested_urls(browser), None) == []


def test_check_html_writes_the_same_view(browser, tmp_path):
    out = tmp_path / "ap.html"
    proc = subprocess.run([sys.executable, "-m", "auditor", "check", str(AP_LOG), "--html", str(out), "-q"],
                          cwd=str(REPO), env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode in (0, 1), proc.stderr
    browser.get(out.as_uri())
    wait_for(browser, "return document.getElementById('ekf-result').dataset.rendered === '1'")
    report = cli_json(AP_LOG)
    assert table_verdicts(browser) == {(s["instance"], s["sensor"]): s["verdict"] for s in report["sensors"]}
    assert console_errors(browser) == []
    assert non_local(requested_urls(browser), None) == []


def test_open_timeline_loads_the_recording_from_this_origin(server, browser):
    from selenium.webdriver.common.by import By

    browser.get(server.url)
    browser.find_element(By.ID, "file-input").send_keys(str(PX4_LOG))
    wait_for(browser, "return document.getElementById('ekf-result').dataset.rendered === '1'")
    href = browser.execute_script(
        "return [...document.querySelectorAll('a')].find(a => a.textContent === 'Open timeline').href")
    netloc = urllib.parse.urlsplit(server.url).netloc
    assert urllib.parse.urlsplit(href).netloc == netloc
    browser.get(href)
    # the viewer (43 MB of WebAssembly) starts, then fetches the .rrd from this server
    wait_for(browser, "return performance.getEntriesByType('resource').some("
                      "e => e.name.endsWith('/recording.rrd') && e.responseEnd > 0)", timeout=180)
    urls = requested_urls(browser)
    assert any(u.endswith("/recording.rrd") for u in urls)
    assert non_local(urls, netloc) == []
    assert console_errors(browser) == []


def _artifact(name: str):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS / name
