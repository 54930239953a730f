"""Getting a recording somewhere: an .rrd file, the native viewer, or the local web viewer.

Rules kept here:

* writing an .rrd never needs a display;
* a viewer that cannot start (no display, no binary, it dies at once) is reported and the data
  goes to a file instead, never silently dropped (the SDK's own ``spawn`` drops it);
* ``RERUN=off`` is lifted for an explicit file, and is a clear error for the viewers;
* servers bind 127.0.0.1 only.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

from auditor.engine import Evaluation
from parsers.model import FlightLog

from ..atomic import atomic_path
from .recording import TimelineError, build_recording, rerun_disabled_by_env

#: How long a freshly started viewer must stay alive before we trust it with the data.
SURVIVE_S = 2.0
STARTUP_TIMEOUT_S = 30.0


def write_rrd(log: FlightLog, evaluation: Evaluation | None, path: str | os.PathLike, *,
              application_id: str = "ekf-audit") -> Path:
    """Write the recording (blueprint included) to ``path`` headlessly and atomically; return the path.

    An explicit file is an explicit request for data, so ``RERUN=off`` is lifted for it.
    Raises :class:`TimelineError` (naming ``path``) if the file could not be written or came out empty;
    the file appears under ``path`` only once complete.
    """
    path = Path(path)
    if path.parent and not path.parent.is_dir():
        raise TimelineError(f"{path}: cannot write the recording: directory {path.parent} does not exist")
    rec = build_recording(log, evaluation, application_id=application_id, force_enable=True)
    try:
        with atomic_path(path) as tmp:     # a run killed mid-write leaves no half recording under the name
            try:
                rec.save(str(tmp))
                rec.flush(timeout_sec=120)
            except RuntimeError as exc:    # rerun's own I/O errors ("Failed to create file: ...")
                raise TimelineError(f"{path}: cannot write the recording ({exc})") from None
            finally:
                rec.disconnect()
            if tmp.stat().st_size == 0:
                raise TimelineError(f"{path}: cannot write the recording: rerun wrote no data")
    except OSError as exc:                 # the temporary file beside it could not be made or renamed
        raise TimelineError(f"{path}: cannot write the recording ({exc.strerror or exc})") from None
    return path


def default_rrd_path(log_path: str | os.PathLike) -> Path:
    """``flight.ulg`` → ``flight.rrd`` beside it."""
    return Path(log_path).with_suffix(".rrd")


def find_viewer() -> str | None:
    """The rerun viewer binary itself, not the ``venv/bin/rerun`` Python wrapper.

    The wrapper runs the binary as a child, so stopping the wrapper would orphan a server.
    Order: ``RERUN_CLI_PATH``, the binary inside the installed ``rerun_cli`` package, then
    ``rerun`` on PATH or beside this interpreter (unactivated venv).
    """
    import importlib.util

    override = os.environ.get("RERUN_CLI_PATH")
    if override and os.access(override, os.X_OK):
        return override
    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.origin:
        pkg = Path(spec.origin).parent
        for candidate in (pkg / "rerun", pkg / "rerun.exe", pkg / "Rerun.app" / "Contents" / "MacOS" / "Rerun"):
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return str(candidate)
    exe = shutil.which("rerun")
    if exe:
        return exe
    for candidate in (Path(sys.executable).parent / "rerun", Path(sys.executable).parent / "rerun.exe"):
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return None


def display_problem() -> str | None:
    """Why a native window cannot open here, or None if it might."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _tail(path: Path, lines: int = 1) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    useful = [x for x in text if "Error" in x or "error" in x] or text
    return " | ".join(x.strip() for x in useful[-lines:])[:300]


def _wait_ready(proc: subprocess.Popen, ports: list[int], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if all(_listening(p) for p in ports):
            return True
        time.sleep(0.1)
    return False


def _survives(proc: subprocess.Popen, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        time.sleep(0.1)
    return proc.poll() is None


@dataclass
class ViewResult:
    """What :func:`view` did: ``mode`` is "native", "web" or "file" (the fallback)."""

    mode: str
    rrd: Path | None = None
    url: str | None = None      # web: the page to open; native: the viewer's gRPC URL
    message: str = ""
    pid: int | None = None      # native: the viewer process (left running for the user)


def _fallback(log, evaluation, rrd, reason, application_id) -> ViewResult:
    target = Path(rrd) if rrd else default_rrd_path(log.path)
    write_rrd(log, evaluation, target, application_id=application_id)
    return ViewResult("file", rrd=target,
                      message=f"cannot start the rerun viewer: {reason}; wrote {target} instead "
                              f"(open it later with `rerun {target}`)")


def open_native(log: FlightLog, evaluation: Evaluation | None, *, rrd: str | os.PathLike | None = None,
                application_id: str = "ekf-audit") -> ViewResult:
    """Start the native viewer and stream the recording to it; fall back to a file."""
    if rerun_disabled_by_env():
        raise TimelineError("RERUN=off is set in the environment, so rerun would show nothing; "
                            "unset it, or pass --rrd PATH to write a file regardless")
    problem = display_problem()
    exe = find_viewer()
    if problem is None and exe is None:
        problem = "the rerun viewer binary was not found (install rerun-sdk, or put it on PATH)"
    if problem:
        return _fallback(log, evaluation, rrd, problem, application_id)
    port = free_port()
    err = Path(tempfile.mkstemp(prefix="ekf-audit-viewer-", suffix=".log")[1])
    with open(err, "wb") as fh:
        proc = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(port), "--expect-data-soon",
                                 "--memory-limit", "75%"], stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    if not _wait_ready(proc, [port], STARTUP_TIMEOUT_S) or not _survives(proc, SURVIVE_S):
        reason = _tail(err) or f"the viewer exited with status {proc.poll()}"
        if proc.poll() is None:
            proc.terminate()
        return _fallback(log, evaluation, rrd, reason, application_id)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    rec = build_recording(log, evaluation, application_id=application_id)
    rec.connect_grpc(url)
    rec.flush(timeout_sec=120)
    rec.disconnect()
    if proc.poll() is not None:  # it died while receiving: keep the data anyway
        return _fallback(log, evaluation, rrd, _tail(err) or "the viewer exited", application_id)
    err.unlink(missing_ok=True)
    result = ViewResult("native", url=url, pid=proc.pid,
                        message=f"opened the rerun viewer (pid {proc.pid}) on {log.path}")
    if rrd:
        result.rrd = write_rrd(log, evaluation, rrd, application_id=application_id)
    return result


class WebServer:
    """rerun's bundled web viewer serving one .rrd, bound to 127.0.0.1 (offline)."""

    def __init__(self, rrd: Path, *, web_port: int | None = None, grpc_port: int | None = None):
        self.rrd = Path(rrd)
        self.web_port = web_port or free_port()
        self.grpc_port = grpc_port or free_port()
        self.proc: subprocess.Popen | None = None
        self.log_file: Path | None = None

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    def start(self) -> "WebServer":
        exe = find_viewer()
        if exe is None:
            raise TimelineError("the rerun binary (which serves the web viewer) was not found")
        self.log_file = Path(tempfile.mkstemp(prefix="ekf-audit-web-", suffix=".log")[1])
        with open(self.log_file, "wb") as fh:
            self.proc = subprocess.Popen(
                [exe, str(self.rrd), "--serve-web", "--bind", "127.0.0.1",
                 "--web-viewer-port", str(self.web_port), "--port", str(self.grpc_port)],
                stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        if not _wait_ready(self.proc, [self.web_port, self.grpc_port], STARTUP_TIMEOUT_S):
            reason = _tail(self.log_file) or f"exited with status {self.proc.poll()}"
            self.stop()
            raise TimelineError(f"the rerun web viewer did not start: {reason}")
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def _signal(self, sig) -> None:
        try:  # the server runs in its own session: stop the whole group, children included
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError, AttributeError, OSError):
            self.proc.send_signal(sig)

    def stop(self) -> None:
        import signal

        if self.proc is not None and self.proc.poll() is None:
            self._signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._signal(getattr(signal, "SIGKILL", signal.SIGTERM))
                self.proc.wait(timeout=10)
        if self.log_file is not None:
            self.log_file.unlink(missing_ok=True)
            self.log_file = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def serve_web(log: FlightLog, evaluation: Evaluation | None, *, rrd: str | os.PathLike | None = None,
              serve_seconds: float | None = None, web_port: int | None = None,
              grpc_port: int | None = None, application_id: str = "ekf-audit",
              on_ready=None) -> ViewResult:
    """Serve the recording in rerun's web viewer on localhost until Ctrl-C (or ``serve_seconds``).

    The recording is written to ``rrd`` (or a temporary file, removed afterwards) and served by
    the viewer binary that ships with rerun-sdk, which can bind 127.0.0.1 (the SDK's own
    ``serve_grpc``/``serve_web_viewer`` listen on every interface). ``on_ready(url)`` is called
    once both ports accept connections.
    """
    if rerun_disabled_by_env() and rrd is None:
        raise TimelineError("RERUN=off is set in the environment, so rerun would serve nothing; "
                            "unset it, or pass --rrd PATH to write a file regardless")
    tmpdir = None
    if rrd is None:
        tmpdir = tempfile.mkdtemp(prefix="ekf-audit-web-")
        target = Path(tmpdir) / (Path(log.path).stem + ".rrd")
    else:
        target = Path(rrd)
    try:
        write_rrd(log, evaluation, target, application_id=application_id)
        server = WebServer(target, web_port=web_port, grpc_port=grpc_port)
        with server:
            if on_ready:
                on_ready(server.url)
            deadline = None if serve_seconds is None else time.monotonic() + serve_seconds
            try:
                while server.alive() and (deadline is None or time.monotonic() < deadline):
                    time.sleep(0.2)
            except KeyboardInterrupt:
                pass
            if not server.alive() and (deadline is None or time.monotonic() < deadline):
                raise TimelineError(f"the rerun web viewer stopped: {_tail(server.log_file) or 'exited'}")
            return ViewResult("web", rrd=None if tmpdir else target, url=server.url)
    finally:
        if tmpdir:
            shutil.rmtree(tmpdir, ignore_errors=True)


def view(log: FlightLog, evaluation: Evaluation | None = None, *, web: bool = False,
         rrd: str | os.PathLike | None = None, serve_seconds: float | None = None,
         application_id: str = "ekf-audit", on_ready=None) -> ViewResult:
    """Show the recording: native viewer (default) or local web viewer (``web=True``).

    Where no native viewer can start, writes ``rrd`` (default: beside the log) instead and says
    so in ``ViewResult.message``.
    """
    if web:
        return serve_web(log, evaluation, rrd=rrd, serve_seconds=serve_seconds,
                         application_id=application_id, on_ready=on_ready)
    return open_native(log, evaluation, rrd=rrd, application_id=application_id)
