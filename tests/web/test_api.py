"""The JSON API against a real ``ekf-audit serve`` (uvicorn) on 127.0.0.1.

Expected results come from outside the server: the CLI's ``check --json`` of the same file,
the simulator's ground truth (``*.truth.json``: which sensor was made overconfident), and the
parsers' own error line for a bad file.
"""

from __future__ import annotations

import concurrent.futures
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from pathlib import Path

import pytest

from .conftest import MAX_UPLOAD_MB, REPO, SAMPLES, XSS_SCENARIO, cli_json

PX4_LOG = SAMPLES / "sim_overconfident_gnss.ulg"
AP_LOG = SAMPLES / "sim_glitches.bin"
VERDICT_OF_TRUTH = {"overconfident": "overconfident", "ok": "consistent"}


def multipart(filename: str, data: bytes, field: str = "file") -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{field}\"; filename=\"{filename}\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode()
    return head + data + f"\r\n--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def request(url: str, method: str = "GET", body: bytes | None = None, ctype: str | None = None,
            timeout: float = 180) -> tuple[int, dict, bytes]:
    req = urllib.request.Request(url, data=body, method=method)
    if ctype:
        req.add_header("Content-Type", ctype)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def upload(server, path: Path, filename: str | None = None, query: str = "") -> tuple[int, dict]:
    body, ctype = multipart(filename or path.name, path.read_bytes())
    status, _, data = request(server.url + "api/audits" + query, "POST", body, ctype)
    return status, json.loads(data)


def comparable(report: dict) -> dict:
    """The report without the log's path (the CLI names the file as given, the server by its name)."""
    return {**report, "log": {k: v for k, v in report["log"].items() if k != "path"}}


def wait_empty(directory: Path, timeout: float = 20.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        left = sorted(p.name for p in directory.iterdir())
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.1)


def test_upload_gives_the_cli_report_and_the_injected_fault(server):
    status, body = upload(server, PX4_LOG)
    assert status == 200, body
    assert set(body) >= {"id", "report"} and body["phase"] == "done" and body["error"] is None
    report = body["report"]
    assert comparable(report) == comparable(cli_json(PX4_LOG))
    assert report["log"]["path"] == PX4_LOG.name            # never the server's temporary path
    truth = json.loads(PX4_LOG.with_suffix(".ulg.truth.json").read_text())
    verdicts = {s["sensor"]: s["verdict"] for s in report["sensors"] if s["instance"] == 0}
    assert verdicts == {k: VERDICT_OF_TRUTH[v] for k, v in truth["expected_verdict"].items()}

    # GET gives the same; the downloads are what they say
    status, _, data = request(server.url + f"api/audits/{body['id']}")
    assert status == 200 and json.loads(data)["report"] == report
    status, headers, data = request(server.url + f"api/audits/{body['id']}/report.json")
    assert status == 200 and json.loads(data) == report and "attachment" in headers["content-disposition"]
    status, headers, data = request(server.url + f"api/audits/{body['id']}/recording.rrd")
    assert status == 200 and data[:3] == b"RRF" and len(data) > 10_000
    status, headers, html = request(server.url + f"api/audits/{body['id']}/report.html")
    assert status == 200 and headers["content-type"].startswith("text/html")
    assert "'unsafe-inline'" not in headers["content-security-policy"]
    assert headers["content-security-policy"].startswith("default-src 'none'")

    # the parameter file: QGroundControl rows with the recommended values, type 9 (REAL32)
    status, headers, data = request(server.url + f"api/audits/{body['id']}/params")
    assert status == 200 and 'filename="sim_overconfident_gnss-ekf-audit.params"' in headers["content-disposition"]
    rows = [line.split("\t") for line in data.decode().splitlines() if line and not line.startswith("#")]
    expected = {r["param"]: r["suggested"] for r in report["recommendations"]}
    assert {r[2]: float(r[3]) for r in rows} == expected and expected
    assert all(r[0] == "1" and r[1] == "1" and r[4] == "9" for r in rows)

    # DELETE removes the audit and every file kept for it
    kept = server.data_dir / body["id"]
    assert (kept / "recording.rrd").exists() and (kept / "series.json").exists()
    status, _, _ = request(server.url + f"api/audits/{body['id']}", "DELETE")
    assert status == 204
    assert not kept.exists()
    assert request(server.url + f"api/audits/{body['id']}")[0] == 404
    assert wait_empty(server.data_dir / "uploads") == []


def test_ardupilot_log_gives_a_parm_file(server):
    status, body = upload(server, AP_LOG)
    assert status == 200
    assert comparable(body["report"]) == comparable(cli_json(AP_LOG))
    status, headers, data = request(server.url + f"api/audits/{body['id']}/params")
    if not body["report"]["recommendations"]:
        assert status == 404
    else:
        assert status == 200 and ".parm" in headers["content-disposition"]
        rows = dict(line.split(",") for line in data.decode().splitlines() if line and not line.startswith("#"))
        assert {k: float(v) for k, v in rows.items()} == {r["param"]: r["suggested"]
                                                          for r in body["report"]["recommendations"]}
    request(server.url + f"api/audits/{body['id']}", "DELETE")


def test_report_with_non_finite_numbers_is_the_clis_strict_json(server):
    """This real ArduPilot log's drift evidence has NaN slopes: the CLI writes null, so must the API."""
    path = SAMPLES / "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"
    status, body = upload(server, path)
    assert status == 200, body
    assert comparable(body["report"]) == comparable(cli_json(path))
    assert request(server.url + f"api/audits/{body['id']}")[0] == 200
    request(server.url + f"api/audits/{body['id']}", "DELETE")


def test_unknown_magic_is_415_with_the_parsers_message(server, tmp_path):
    junk = tmp_path / "notes.ulg"
    junk.write_bytes(b"# not a flight log at all\n" * 10)
    status, body = upload(server, junk)
    assert status == 415
    cli = subprocess.run([sys.executable, "-m", "auditor", "check", junk.name, "-q"], cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
    assert cli.returncode == 2
    assert body["error"] == cli.stderr.strip().removeprefix("error: ")


@pytest.mark.parametrize("head", [b"\xa3\x95" + bytes(range(256)) * 2, b"ULog\x01\x12\x35"])
def test_unparseable_log_is_422_with_the_cli_line(server, tmp_path, head):
    bad = tmp_path / "broken.bin"
    bad.write_bytes(head)
    status, body = upload(server, bad)
    assert status == 422, body
    cli = subprocess.run([sys.executable, "-m", "auditor", "check", bad.name, "-q"], cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
    assert body["error"] == cli.stderr.strip().removeprefix("error: ")
    assert body["report"] is None and body["phase"] == "error"
    assert not (server.data_dir / body["id"]).exists()
    assert wait_empty(server.data_dir / "uploads") == []


def test_declared_oversize_upload_is_413_before_the_body(server):
    url = urllib.parse.urlsplit(server.url)
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
    conn.putrequest("POST", "/api/audits")
    conn.putheader("Content-Type", "multipart/form-data; boundary=xyz")
    conn.putheader("Content-Length", str((MAX_UPLOAD_MB + 2) * 2**20))
    conn.endheaders()       # no body sent: the answer must come from the header alone
    resp = conn.getresponse()
    assert resp.status == 413
    assert "--max-upload-mb" in json.loads(resp.read())["error"]
    conn.close()


def test_streamed_oversize_upload_is_413_and_not_kept(server):
    """Chunked, no Content-Length: refused once the bytes received pass the limit."""
    body, ctype = multipart("big.ulg", PX4_LOG.read_bytes()[:16] + b"\0" * ((MAX_UPLOAD_MB + 1) * 2**20))
    url = urllib.parse.urlsplit(server.url)
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=60)

    def chunks():
        for i in range(0, len(body), 1 << 16):
            yield body[i:i + (1 << 16)]

    conn.request("POST", "/api/audits", body=chunks(), headers={"Content-Type": ctype}, encode_chunked=True)
    resp = conn.getresponse()
    assert resp.status == 413
    assert "big.ulg" in json.loads(resp.read())["error"]
    conn.close()
    assert wait_empty(server.data_dir / "uploads") == []


def test_client_disconnect_mid_upload_leaves_no_file(server):
    body, ctype = multipart("cut.ulg", PX4_LOG.read_bytes())
    url = urllib.parse.urlsplit(server.url)
    with socket.create_connection((url.hostname, url.port), timeout=30) as s:
        s.sendall(f"POST /api/audits HTTP/1.1\r\nHost: {url.netloc}\r\nContent-Type: {ctype}\r\n"
                  f"Content-Length: {len(body)}\r\n\r\n".encode() + body[: len(body) // 2])
        deadline = time.monotonic() + 20     # wait until the server has stored part of it
        while not any((server.data_dir / "uploads").iterdir()) and time.monotonic() < deadline:
            time.sleep(0.05)
    assert wait_empty(server.data_dir / "uploads") == []


def test_client_file_name_is_never_a_path(server):
    status, body = upload(server, PX4_LOG, filename="../../../escape/evil.ulg")
    assert status == 200
    assert body["filename"] == "evil.ulg" and body["report"]["log"]["path"] == "evil.ulg"
    assert not (server.tmp.parent / "escape").exists() and not (server.data_dir.parent / "escape").exists()
    request(server.url + f"api/audits/{body['id']}", "DELETE")


def test_html_in_log_strings_is_escaped_in_the_report(server, crafted_log):
    status, body = upload(server, crafted_log)
    assert status == 200
    assert body["filename"] == crafted_log.name          # JSON carries the string as it is
    status, _, series = request(server.url + f"api/audits/{body['id']}/series")
    assert any(XSS_SCENARIO in e["text"] for e in json.loads(series)["events"])
    _, _, html = request(server.url + f"api/audits/{body['id']}/report.html")
    text = html.decode()
    assert "<script>window.__xss" not in text and "<img src=x" not in text
    assert "\\u003cscript\\u003ewindow.__xss=1" in text
    request(server.url + f"api/audits/{body['id']}", "DELETE")


def test_twenty_concurrent_uploads_all_correct(server):
    expected = {p.name: comparable(cli_json(p)) for p in (PX4_LOG, AP_LOG)}
    logs = [PX4_LOG, AP_LOG] * 10

    def one(path):
        return path.name, upload(server, path)

    with concurrent.futures.ThreadPoolExecutor(max_workers=20) as pool:
        results = list(pool.map(one, logs, timeout=600))
    assert len(results) == 20
    ids = set()
    for name, (status, body) in results:
        assert status == 200, body
        assert comparable(body["report"]) == expected[name]
        ids.add(body["id"])
    assert len(ids) == 20
    for audit_id in ids:
        assert request(server.url + f"api/audits/{audit_id}", "DELETE")[0] == 204
    assert wait_empty(server.data_dir / "uploads") == []


def _worker_pids(server_pid: int) -> list[int]:
    """The server's pool workers: its children started by multiprocessing's spawn (not the
    resource tracker)."""
    out = []
    for task in Path(f"/proc/{server_pid}/task").iterdir():
        for pid in (task / "children").read_text().split():
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
                out.append(int(pid))
    return out


def test_killed_workers_are_replaced_and_the_server_keeps_serving(server):
    assert upload(server, PX4_LOG)[0] == 200            # workers exist
    pids = _worker_pids(server.proc.pid)
    assert pids
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    status, body = upload(server, PX4_LOG)
    assert status == 200 and comparable(body["report"]) == comparable(cli_json(PX4_LOG))
    assert set(_worker_pids(server.proc.pid)).isdisjoint(pids)
    status, _, page = request(server.url)
    assert status == 200 and b"ekf-audit" in page


def test_wait_zero_returns_at_once_and_polls_to_done(server):
    status, body = upload(server, PX4_LOG, query="?wait=0")
    assert status == 202 and body["report"] is None
    assert body["phase"] in ("queued", "parsing", "auditing", "rendering", "done", "running")
    deadline = time.monotonic() + 120
    while body["phase"] != "done" and time.monotonic() < deadline:
        time.sleep(0.1)
        body = json.loads(request(server.url + f"api/audits/{body['id']}")[2])
    assert body["phase"] == "done" and comparable(body["report"]) == comparable(cli_json(PX4_LOG))
    request(server.url + f"api/audits/{body['id']}", "DELETE")


def test_page_and_api_send_a_strict_csp(server):
    _, headers, _ = request(server.url)
    csp = headers["content-security-policy"]
    assert "default-src 'none'" in csp and "script-src 'self'" in csp and "unsafe" not in csp
    assert headers["x-content-type-options"] == "nosniff"


def test_only_loopback_hosts_serve_without_a_warning():
    from auditor.commands.serve import host_warning

    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        assert host_warning(host) is None
    for host in ("0.0.0.0", "::", "192.168.1.10", "example.org"):
        assert "reachable from other machines" in host_warning(host)
