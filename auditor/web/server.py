"""``ekf-audit serve``: the drag-in page and its JSON API (FastAPI on uvicorn).

API (every response is JSON unless it is a file):

* ``POST /api/audits`` (multipart, field ``file``: one log) -> ``{"id", "filename", "phase",
  "report", "error", "links"}``. ``?wait=1`` (the default, for scripts) answers once the audit is
  done: 200 with the ``check --json`` object as ``report``; 422 with the CLI's one-line error
  for a log that cannot be parsed. ``?wait=0`` (the page) answers 202 at once; poll
  ``GET /api/audits/{id}`` until ``phase`` is ``done`` or ``error``. 413: larger than
  ``--max-upload-mb``; 415: no known log format (magic bytes).
* ``GET /api/audits`` the list; ``GET /api/audits/{id}`` one (with the status code of its POST);
  ``GET /api/audits/{id}/phase`` just ``{"id", "phase", "error"}``, always 200 (for polling);
  ``DELETE /api/audits/{id}`` removes it and every file kept for it.
* ``GET /api/audits/{id}/report.json | report.html | recording.rrd | params | series``.
* ``GET /viewer/?url=...``: rerun's web viewer (served from this origin, see
  :mod:`auditor.web.viewer`) on ``/api/audits/{id}/recording.rrd``.

The upload is a temporary file removed as soon as the audit has read it (and on every error or
disconnect); what is kept per audit is its JSON result in memory and, in a private temporary
directory, its plot series and .rrd, all removed by DELETE or when the server stops.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import tempfile
import time
import urllib.parse
import uuid
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response

from .. import __version__
from ..report.html import STATIC, environment, render_report, report_csp, view_payload
from ..report.params import params_file
from .pool import AuditPool, read_series
from .upload import UploadError, receive_upload

WEB = Path(__file__).resolve().parent

#: the page and the API: this origin only, no inline script or style, no framing
PAGE_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
            "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


@dataclass
class Audit:
    id: str
    filename: str
    directory: Path
    phase: str = "uploaded"
    report: dict | None = None
    error: str | None = None
    status_code: int = 200
    rrd: bool = False
    created: float = field(default_factory=time.time)
    done: asyncio.Event = field(default_factory=asyncio.Event)       # report or error known
    finished: asyncio.Event = field(default_factory=asyncio.Event)   # the worker is done (.rrd too)

    def links(self, origin: str = "") -> dict:
        """Download links; the timeline link gives rerun's viewer the absolute .rrd URL it needs."""
        base = f"/api/audits/{self.id}"
        if self.report is None:
            return {}
        links = {"self": base, "json": f"{base}/report.json", "html": f"{base}/report.html",
                 "series": f"{base}/series", "params": f"{base}/params"}
        if self.rrd or not self.finished.is_set():    # being written: the download waits for it
            links["rrd"] = f"{base}/recording.rrd"
            links["timeline"] = "/viewer/?url=" + urllib.parse.quote(f"{origin}{base}/recording.rrd", safe="")
        return links


def _attachment(name: str) -> dict:
    """Content-Disposition for a download named after the client's file (ASCII fallback)."""
    ascii_name = "".join(c if c.isalnum() or c in "._-" else "_" for c in name)[:120] or "download"
    return {"Content-Disposition": f"attachment; filename=\"{ascii_name}\"; "
                                   f"filename*=UTF-8''{urllib.parse.quote(name, safe='')}"}


def create_app(*, max_upload_mb: float = 2048, workers: int = 2, data_dir: str | None = None) -> FastAPI:
    """The ASGI application. ``data_dir``: where uploads and kept files go (a fresh temporary
    directory by default, removed at shutdown)."""
    state: dict = {}
    limit = int(max_upload_mb * 2**20)

    @asynccontextmanager
    async def lifespan(app):
        own_dir = data_dir is None
        root = Path(tempfile.mkdtemp(prefix="ekf-audit-serve-")) if own_dir else Path(data_dir)
        (root / "uploads").mkdir(parents=True, exist_ok=True)
        state.update(root=root, pool=AuditPool(workers), audits={}, viewer=None)
        try:
            yield
        finally:
            if state.get("viewer") is not None:
                state["viewer"].stop()
            state["pool"].shutdown()
            for a in list(state["audits"].values()):
                shutil.rmtree(a.directory, ignore_errors=True)
            if own_dir:
                shutil.rmtree(root, ignore_errors=True)

    app = FastAPI(title="ekf-audit", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url=None)
    app.state.ekf = state

    @app.middleware("http")
    async def security_headers(request: Request, call_next):
        response = await call_next(request)
        response.headers.setdefault("Content-Security-Policy", PAGE_CSP)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "no-referrer")
        response.headers.setdefault("Cross-Origin-Resource-Policy", "same-origin")
        return response

    def audit_or_404(audit_id: str) -> Audit | JSONResponse:
        a = state["audits"].get(audit_id)
        return a if a is not None else JSONResponse({"error": f"no audit {audit_id}"}, status_code=404)

    def body(a: Audit, request: Request) -> dict:
        phase = state["pool"].phases.get(a.id, a.phase) if a.phase == "running" else a.phase
        return {"id": a.id, "filename": a.filename, "phase": phase, "report": a.report, "error": a.error,
                "links": a.links(str(request.base_url).rstrip("/")), "params": params_file(a.report) if a.report else None}

    async def run(a: Audit, path: str) -> None:
        def early(report: dict) -> None:   # the report before the recording: the page can draw
            if a.report is None and a.id in state["audits"]:
                a.report, a.phase = report, "done"
                a.done.set()

        try:
            out = await state["pool"].audit(a.id, path, str(a.directory), a.filename, on_result=early)
        except Exception as exc:  # an engine bug: one line, the server keeps serving
            out = {"error": f"{a.filename}: internal error while auditing ({type(exc).__name__}: {exc})",
                   "crash": True}
        finally:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
        if a.id not in state["audits"]:       # deleted while running
            shutil.rmtree(a.directory, ignore_errors=True)
        elif "report" in out:
            a.report, a.rrd, a.phase = a.report or out["report"], out["rrd"], "done"
        elif a.report is not None:            # the worker died writing the recording: keep the report
            a.rrd = False
        else:
            a.error, a.phase = out["error"], "error"
            a.status_code = 500 if out.get("crash") else 422
            shutil.rmtree(a.directory, ignore_errors=True)
        a.finished.set()
        a.done.set()

    @app.post("/api/audits")
    async def post_audit(request: Request, wait: int = 1):
        try:
            path, filename, _size = await receive_upload(request, str(state["root"] / "uploads"), limit)
        except UploadError as exc:
            return JSONResponse({"error": exc.message}, status_code=exc.status)
        audit_id = uuid.uuid4().hex
        directory = state["root"] / audit_id
        directory.mkdir()
        a = Audit(id=audit_id, filename=filename, directory=directory, phase="running")
        state["audits"][audit_id] = a
        task = asyncio.create_task(run(a, path))
        state.setdefault("tasks", set()).add(task)
        task.add_done_callback(state["tasks"].discard)
        if not wait:
            return JSONResponse(body(a, request), status_code=202)
        await a.done.wait()
        return JSONResponse(body(a, request), status_code=a.status_code)

    @app.get("/api/audits")
    async def list_audits(request: Request):
        return [body(a, request) for a in state["audits"].values()]

    @app.get("/api/audits/{audit_id}")
    async def get_audit(audit_id: str, request: Request):
        a = audit_or_404(audit_id)
        if isinstance(a, JSONResponse):
            return a
        return JSONResponse(body(a, request), status_code=a.status_code if a.phase == "error" else 200)

    @app.get("/api/audits/{audit_id}/phase")
    async def get_phase(audit_id: str, request: Request):
        """Only the phase (and error): always 200 while the audit exists, for polling."""
        a = audit_or_404(audit_id)
        if isinstance(a, JSONResponse):
            return a
        b = body(a, request)
        return {"id": a.id, "phase": b["phase"], "error": a.error}

    @app.delete("/api/audits/{audit_id}")
    async def delete_audit(audit_id: str):
        a = state["audits"].pop(audit_id, None)
        if a is None:
            return JSONResponse({"error": f"no audit {audit_id}"}, status_code=404)
        if a.finished.is_set():
            shutil.rmtree(a.directory, ignore_errors=True)
        # a running audit's directory is removed when its worker finishes (see run)
        return Response(status_code=204)

    def finished(audit_id: str) -> Audit | JSONResponse:
        a = audit_or_404(audit_id)
        if isinstance(a, JSONResponse):
            return a
        if a.report is None:
            return JSONResponse({"error": a.error or f"audit {audit_id} is {a.phase}"},
                                status_code=a.status_code if a.phase == "error" else 409)
        return a

    @app.get("/api/audits/{audit_id}/report.json")
    async def report_json(audit_id: str):
        a = finished(audit_id)
        if isinstance(a, JSONResponse):
            return a
        return JSONResponse(a.report, headers=_attachment(Path(a.filename).stem + ".json"))

    @app.get("/api/audits/{audit_id}/series")
    async def series(audit_id: str):
        a = finished(audit_id)
        if isinstance(a, JSONResponse):
            return a
        return FileResponse(a.directory / "series.json", media_type="application/json")

    @app.get("/api/audits/{audit_id}/report.html")
    async def report_html(audit_id: str):
        a = finished(audit_id)
        if isinstance(a, JSONResponse):
            return a
        html = render_report(view_payload(a.report, read_series(a.directory), filename=a.filename))
        headers = {"Content-Security-Policy": report_csp(html), **_attachment(Path(a.filename).stem + ".html")}
        return HTMLResponse(html, headers=headers)

    @app.get("/api/audits/{audit_id}/params")
    async def params(audit_id: str):
        a = finished(audit_id)
        if isinstance(a, JSONResponse):
            return a
        pf = params_file(a.report)
        if pf is None:
            return JSONResponse({"error": f"{a.filename}: the audit suggests no parameter change"}, status_code=404)
        return Response(pf["text"], media_type="text/plain; charset=utf-8", headers=_attachment(pf["filename"]))

    @app.get("/api/audits/{audit_id}/recording.rrd")
    async def recording(audit_id: str):
        a = finished(audit_id)
        if isinstance(a, JSONResponse):
            return a
        await a.finished.wait()               # the worker may still be writing it
        if not a.rrd:
            return JSONResponse({"error": f"{a.filename}: no recording could be written"}, status_code=404)
        return FileResponse(a.directory / "recording.rrd", media_type="application/octet-stream",
                            headers=_attachment(Path(a.filename).stem + ".rrd"))

    @app.get("/")
    async def index():
        html = environment(str(WEB / "templates")).get_template("index.html.j2").render(version=__version__)
        return HTMLResponse(html)

    static_files = {"uPlot.iife.min.js": STATIC, "uPlot.min.css": STATIC, "result.js": STATIC,
                    "result.css": STATIC, "app.js": WEB / "static", "app.css": WEB / "static"}

    @app.get("/static/{name}")
    async def static(name: str):
        where = static_files.get(name)       # a fixed list: no path from the request reaches the disk
        if where is None:
            return JSONResponse({"error": "not found"}, status_code=404)
        media = "text/javascript" if name.endswith(".js") else "text/css"
        return FileResponse(where / name, media_type=media)

    @app.get("/favicon.ico")
    async def favicon():
        return Response(status_code=204)

    from .viewer import mount_viewer
    mount_viewer(app, state)
    return app
