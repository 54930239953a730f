"""``ekf-audit serve``: the drag-in web page and JSON API on a local port (see auditor/web)."""

from __future__ import annotations

import ipaddress
import os
import socket

from . import ExitCode, say, streams


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 2))


def register(sub) -> None:
    p = sub.add_parser("serve", help="serve the drag-in web page and JSON API on this machine",
                       description="Serve a page where logs are dropped and audited locally, and its JSON API. "
                                   "The first line on stdout is the URL.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (0: a free one; default 8765)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.add_argument("--max-upload-mb", type=float, default=2048, help="largest upload accepted (default 2048)")
    p.add_argument("--workers", type=int, default=_default_workers(),
                   help=f"audits run at once, each in its own process (default {_default_workers()})")
    p.set_defaults(func=run)


def host_warning(host: str) -> str | None:
    """The warning printed when ``host`` is not a loopback address (None when it is)."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if loopback:
        return None
    return (f"warning: serving on {host}, reachable from other machines: flight logs are sensitive and "
            "this server has no authentication")


def run(args, out=None, err=None) -> ExitCode:
    out, err = streams(out, err)
    if args.workers < 1 or args.max_upload_mb <= 0:
        say(err, "ekf-audit serve: --workers must be >= 1 and --max-upload-mb > 0")
        return ExitCode.BAD_INPUT
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        say(err, f"ekf-audit serve: cannot listen on {args.host}:{args.port} ({exc.strerror or exc})")
        return ExitCode.BAD_INPUT
    sock.listen(128)
    port = sock.getsockname()[1]
    shown = f"[{args.host}]" if family == socket.AF_INET6 else args.host
    url = f"http://{shown}:{port}/"
    say(out, url)            # the first line on stdout: scripts and tests read it
    out.flush()
    warning = host_warning(args.host)
    if warning:
        say(err, warning)

    import uvicorn

    from ..web.server import create_app

    app = create_app(max_upload_mb=args.max_upload_mb, workers=args.workers)
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="on")
    server = uvicorn.Server(config)
    if args.open:
        import threading
        import webbrowser
        threading.Timer(1.0, webbrowser.open, args=(url,)).start()
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    return ExitCode.OK
