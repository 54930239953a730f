"""rerun's web viewer, served from the page's own origin under ``/viewer/``.

The viewer's files (index.html, re_viewer.js, the .wasm) are compiled into the ``rerun`` binary
that ships with rerun-sdk; there is no directory of assets to mount. So on the first
``/viewer/`` request the server starts that binary's web-viewer server on 127.0.0.1 (a free
port, analytics disabled in a private config directory, see :func:`_private_env`) and relays
its files, caching each once; the viewer then loads the audit's ``.rrd`` from this same
origin (``/viewer/?url=/api/audits/<id>/recording.rrd``). The binary stops with the server.

Three edits keep the page local. The viewer's index.html links Google Fonts: dropped (the viewer
draws its own text). The 0.41 web viewer posts usage events to rerun's telemetry host from the
browser and has no switch to turn that off (its analytics config in localStorage holds only an
id; only the native server has ``rerun analytics disable``): a small script put first in the page
makes ``fetch`` refuse every other origin, so the request is never made. And the response carries
a CSP allowing this origin only (the viewer needs inline scripts and ``'wasm-unsafe-eval'``).
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import subprocess
import tempfile
import urllib.error
import urllib.request
from pathlib import Path

from fastapi import Request
from fastapi.responses import JSONResponse, Response

VIEWER_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'; "
              "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self'; "
              "worker-src 'self' blob:; font-src 'self' data:; base-uri 'none'; form-action 'none'")
_FONT_LINKS = re.compile(r"<link\b[^>]*?(fonts\.googleapis\.com|fonts\.gstatic\.com)[^>]*>", re.S)
_SAFE_PATH = re.compile(r"^[A-Za-z0-9._-]*$")
_SAME_ORIGIN_FETCH = """<script>
(function () {  // ekf-audit: this viewer talks to its own origin only (no telemetry, no CDN)
  var real = window.fetch.bind(window);
  window.fetch = function (input, init) {
    var url = new URL(typeof input === "string" || input instanceof URL ? input : input.url, location.href);
    // another origin gets an empty 403 without any request being made
    if (url.origin !== location.origin) return Promise.resolve(new Response(null, {status: 403}));
    return real(input, init);
  };
})();
</script>"""


def _private_env(config_dir: Path, exe: str) -> dict:
    """Environment for the viewer binary with rerun's analytics turned off, without touching
    the user's own rerun configuration: XDG dirs point at ``config_dir`` where
    ``rerun analytics disable`` has written ``analytics_enabled: false``."""
    env = {k: v for k, v in os.environ.items() if k != "FORCE_RERUN_ANALYTICS"}
    env.update(XDG_CONFIG_HOME=str(config_dir), XDG_DATA_HOME=str(config_dir), XDG_CACHE_HOME=str(config_dir))
    subprocess.run([exe, "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False)
    return env


class ViewerAssets:
    """The rerun binary's web-viewer server on 127.0.0.1 and a cache of the files it serves."""

    def __init__(self):
        self.proc: subprocess.Popen | None = None
        self.port: int | None = None
        self.dir: Path | None = None
        self.cache: dict[str, tuple[bytes, str]] = {}
        self.lock = asyncio.Lock()

    def _start(self) -> None:
        from ..timeline.recording import TimelineError
        from ..timeline.viewer import _wait_ready, find_viewer, free_port

        exe = find_viewer()
        if exe is None:
            raise TimelineError("the rerun binary (which holds the web viewer) was not found")
        self.dir = Path(tempfile.mkdtemp(prefix="ekf-audit-webviewer-"))
        env = _private_env(self.dir, exe)
        self.port, grpc = free_port(), free_port()
        self.proc = subprocess.Popen(
            [exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(self.port), "--port", str(grpc)],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)
        if not _wait_ready(self.proc, [self.port], 30.0):
            self.stop()
            raise TimelineError("the rerun web viewer did not start")

    def _get(self, name: str) -> tuple[bytes, str]:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/{name}", timeout=60) as r:
            data, ctype = r.read(), r.headers.get("Content-Type", "application/octet-stream")
        if name in ("", "index.html"):
            text = _FONT_LINKS.sub("", data.decode("utf-8"))
            text = text.replace("<head>", "<head>\n" + _SAME_ORIGIN_FETCH, 1)
            # no update check against api.github.com (an AppOptions field of the 0.41 viewer)
            text = text.replace("enable_history: true,", "enable_history: true, check_for_updates_on_startup: false,", 1)
            data = text.encode("utf-8")
        return data, ctype

    async def get(self, name: str) -> tuple[bytes, str]:
        async with self.lock:
            if name not in self.cache:
                self.cache[name] = await asyncio.to_thread(self._get, name)
            return self.cache[name]

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            import signal
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
            except OSError:
                self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc = None
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir = None


def mount_viewer(app, state: dict) -> None:
    """Routes ``/viewer/`` and ``/viewer/<file>`` on ``app``; the assets live in ``state``."""

    async def serve(name: str):
        if not _SAFE_PATH.match(name) or name.startswith("."):
            return JSONResponse({"error": "not found"}, status_code=404)
        if state.get("viewer") is None:
            state["viewer"] = ViewerAssets()
        try:
            data, ctype = await state["viewer"].get(name)
        except urllib.error.HTTPError as exc:
            return JSONResponse({"error": f"viewer file {name}: {exc.code}"}, status_code=exc.code)
        except Exception as exc:  # no binary, did not start: say so, keep serving the rest
            return JSONResponse({"error": f"the rerun web viewer is unavailable: {exc}"}, status_code=503)
        return Response(data, media_type=ctype, headers={"Content-Security-Policy": VIEWER_CSP,
                                                          "Cache-Control": "max-age=3600"})

    @app.get("/viewer/")
    async def viewer_index(request: Request):
        return await serve("index.html")

    @app.get("/viewer/{name}")
    async def viewer_file(name: str):
        return await serve(name)
