"""``ekf-audit view``: open a flight in rerun (native viewer, local web viewer, or an .rrd file)."""

from __future__ import annotations

import argparse

from ..commands import ExitCode, open_or_report, say, streams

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


def _evaluation(log, args, err):
    """The audit of ``log`` (an Evaluation), or None when it was declined or failed."""
    if args.no_audit:
        return None
    from auditor import evaluate

    try:
        return evaluate(log)
    except Exception as exc:  # the audit failing must not hide the data
        say(err, f"ekf-audit view: {args.log}: the audit failed ({type(exc).__name__}: {exc}); "
                 "showing streams without findings")
        return None


def run(args, out=None, err=None) -> ExitCode:
    from .recording import TimelineError, rerun_disabled_by_env
    from .viewer import open_native, serve_web, write_rrd

    out, err = streams(out, err)
    log, _ = open_or_report(args.log, err, prefix="ekf-audit view")
    if log is None:
        return ExitCode.BAD_INPUT
    evaluation = _evaluation(log, args, err)
    note_off = "ekf-audit view: note: RERUN=off ignored for the explicit --rrd file"
    try:
        if args.web:
            def ready(url):
                say(out, url)
                out.flush()
                say(err, "ekf-audit view: serving rerun's web viewer on 127.0.0.1; press Ctrl-C to stop")
            if args.rrd and rerun_disabled_by_env():
                say(err, note_off)
            serve_web(log, evaluation, rrd=args.rrd, serve_seconds=args.serve_seconds,
                      web_port=args.web_port, grpc_port=args.grpc_port, on_ready=ready)
            return ExitCode.OK
        if args.rrd and not args.viewer:
            if rerun_disabled_by_env():
                say(err, note_off)
            path = write_rrd(log, evaluation, args.rrd)
            say(out, f"wrote {path}")
            return ExitCode.OK
        result = open_native(log, evaluation, rrd=args.rrd)
        if result.mode == "file":
            say(err, f"ekf-audit view: {result.message}")
            say(out, f"wrote {result.rrd}")
        else:
            say(out, result.message)
            if result.rrd:
                say(out, f"wrote {result.rrd}")
        return ExitCode.OK
    except TimelineError as exc:
        say(err, f"ekf-audit view: {args.log}: {exc}")
        return ExitCode.BAD_INPUT
    except OSError as exc:
        say(err, f"ekf-audit view: {args.log}: {exc.strerror or exc}" + (f" ({exc.filename})" if exc.filename else ""))
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        return ExitCode.INTERRUPTED
