"""``ekf-audit report LOG -o FILE.html``: the result view as one self-contained HTML file."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("report", help="write the self-contained HTML report of one log",
                       description="Audit one log and write the result view (table, findings, parameter "
                                   "changes, plots) as one HTML file that opens with no network.")
    p.add_argument("log", metavar="LOG", help="log file (PX4 .ulg, ArduPilot .bin)")
    p.add_argument("-o", "--output", metavar="FILE", help="HTML file to write (default: LOG with .html)")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from parsers import LogError, open_log

    from .. import AuditConfig, audit
    from ..report.html import write_report

    out = args.output or str(Path(args.log).with_suffix(".html"))
    try:
        log = open_log(args.log)
    except LogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = audit(log, AuditConfig(include_ground=args.include_ground))
    try:
        size = write_report(log, result, out)
    except OSError as exc:
        print(f"error: {out}: cannot write the report ({exc.strerror or exc})", file=sys.stderr)
        return 2
    print(f"wrote {out} ({size / 1e6:.2f} MB)", file=sys.stderr)
    return 0
