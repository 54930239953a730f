"""``ekf-audit view``: open a flight in rerun (native viewer, local web viewer, or an .rrd file)."""

from __future__ import annotations

import argparse
import sys

DESCRIPTION = """\
Open the flight in the rerun viewer: per-sensor innovations with their sigma and gate bands,
NIS against its chi-square band, test ratios with the gate, rejected samples, motion, phases
and the audit's findings, on the log's own clock.

  ekf-audit view flight.ulg                 native viewer (falls back to flight.rrd without a display)
  ekf-audit view flight.bin --rrd out.rrd   write a .rrd file only (headless)
  ekf-audit view flight.ulg --web           serve rerun's web viewer on 127.0.0.1 and print the URL
"""


def register(subparsers) -> None:
    p = subparsers.add_parser("view", help="open the flight's innovations and NIS in the rerun viewer",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="PX4 .ulg or ArduPilot .bin log")
    p.add_argument("--rrd", metavar="PATH",
                   help="write the recording to PATH (headless; no viewer is started unless --web "
                        "or --viewer is also given)")
    p.add_argument("--web", action="store_true",
                   help="serve rerun's bundled web viewer on 127.0.0.1 (offline) and print the URL; "
                        "runs until Ctrl-C")
    p.add_argument("--viewer", action="store_true",
                   help="with --rrd: also open the native viewer")
    p.add_argument("--web-port", type=int, default=None, help="HTTP port for --web (default: a free port)")
    p.add_argument("--grpc-port", type=int, default=None, help="gRPC port for --web (default: a free port)")
    p.add_argument("--no-audit", action="store_true",
                   help="show the raw streams only: do not run the audit (no findings, no flags)")
    p.add_argument("--serve-seconds", type=float, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def _err(msg: str) -> None:
    print(f"ekf-audit view: {msg}", file=sys.stderr)


def _report(log, args):
    """The audit report for ``log``, or None when the audit is unavailable or was declined."""
    if args.no_audit:
        return None
    from auditor import audit

    return audit(log).to_dict()


def run(args) -> int:
    from parsers import LogError, open_log

    from .recording import TimelineError, rerun_disabled_by_env
    from .viewer import open_native, serve_web, write_rrd

    try:
        log = open_log(args.log)
    except LogError as exc:
        _err(str(exc))
        return 2
    try:
        report = _report(log, args)
    except Exception as exc:  # the audit failing must not hide the data
        _err(f"{args.log}: the audit failed ({type(exc).__name__}: {exc}); showing streams without findings")
        report = None
    try:
        if args.web:
            def ready(url):
                print(url, flush=True)
                _err("serving rerun's web viewer on 127.0.0.1; press Ctrl-C to stop")
            if args.rrd and rerun_disabled_by_env():
                _err("note: RERUN=off ignored for the explicit --rrd file")
            serve_web(log, report, rrd=args.rrd, serve_seconds=args.serve_seconds,
                      web_port=args.web_port, grpc_port=args.grpc_port, on_ready=ready)
            return 0
        if args.rrd and not args.viewer:
            if rerun_disabled_by_env():
                _err("note: RERUN=off ignored for the explicit --rrd file")
            path = write_rrd(log, report, args.rrd)
            print(f"wrote {path}")
            return 0
        result = open_native(log, report, rrd=args.rrd)
        if result.mode == "file":
            _err(result.message)
            print(f"wrote {result.rrd}")
        else:
            print(result.message)
            if result.rrd:
                print(f"wrote {result.rrd}")
        return 0
    except TimelineError as exc:
        _err(f"{args.log}: {exc}")
        return 2
    except OSError as exc:
        _err(f"{args.log}: {exc.strerror or exc}" + (f" ({exc.filename})" if exc.filename else ""))
        return 2
    except KeyboardInterrupt:
        return 130
