"""``ekf-audit report LOG -o FILE.html``: the result view as one self-contained HTML file."""

from __future__ import annotations

from . import ExitCode, open_or_report, say, streams


def register(sub) -> None:
    p = sub.add_parser("report", help="write the self-contained HTML report of one log",
                       description="Audit one log and write the result view (table, findings, parameter "
                                   "changes, plots) as one HTML file that opens with no network.")
    p.add_argument("log", metavar="LOG", help="log file (PX4 .ulg, ArduPilot .bin)")
    p.add_argument("-o", "--output", metavar="FILE", help="HTML file to write (default: LOG with .html)")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.set_defaults(func=run)


def run(args, out=None, err=None) -> ExitCode:
    from pathlib import Path

    from .. import AuditConfig, evaluate
    from ..report.html import write_report

    out, err = streams(out, err)
    target = args.output or str(Path(args.log).with_suffix(".html"))
    log, _problem = open_or_report(args.log, err, prefix="error")
    if log is None:
        return ExitCode.BAD_INPUT
    evaluation = evaluate(log, AuditConfig(include_ground=args.include_ground))
    try:
        size = write_report(log, evaluation, target)
    except OSError as exc:
        say(err, f"error: {target}: cannot write the report ({exc.strerror or exc})")
        return ExitCode.BAD_INPUT
    say(err, f"wrote {target} ({size / 1e6:.2f} MB)")
    return ExitCode.OK
