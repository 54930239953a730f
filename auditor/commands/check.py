"""``ekf-audit check LOG...``: audit logs, print a table, optionally write JSON and a recording."""

from __future__ import annotations

import sys

EXIT_OK, EXIT_FINDINGS, EXIT_BAD_INPUT = 0, 1, 2
RANK = {"pass": 0, "warn": 1, "fail": 2}


def register(sub) -> None:
    p = sub.add_parser("check", help="audit one or more logs (PX4 .ulg, ArduPilot .bin)",
                       description="Audit EKF consistency of PX4 ULog and ArduPilot DataFlash logs.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files (format detected from content)")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE ('-' for stdout: "
                                                  "then stdout holds the JSON alone)")
    p.add_argument("--fail-on", choices=["warn", "fail"], help="exit 1 when a log's status reaches this level")
    p.add_argument("--rrd", metavar="FILE", help="also write a rerun recording (one log only)")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.add_argument("--alpha", type=float, default=0.05, help="two-sided alpha of each window's band")
    p.add_argument("--min-effect", type=float, default=1.5,
                   help="NIS mean / dim beyond which a significant excess is a verdict (default 1.5)")
    p.add_argument("-q", "--quiet", action="store_true", help="no terminal table")
    p.set_defaults(func=run)


def _console(to_stderr: bool):
    from rich.console import Console

    console = Console(stderr=to_stderr, highlight=False)
    if not console.is_terminal:
        console.width = 200  # a redirected table keeps its columns instead of wrapping at 80
    return console


def run(args) -> int:
    from parsers import LogError, open_log

    from .. import AuditConfig, audit
    from ..report.result import AuditResult
    from ..report import render_terminal, to_json

    json_to_stdout = args.json == "-"
    console = None
    if args.rrd and len(args.logs) > 1:
        print("ekf-audit: --rrd takes one log at a time", file=sys.stderr)
        return EXIT_BAD_INPUT
    cfg = AuditConfig(alpha=args.alpha, min_effect=args.min_effect, include_ground=args.include_ground)
    reports, bad, worst = [], False, 0
    for path in args.logs:
        try:
            log = open_log(path)
        except LogError as exc:
            print(f"error: {exc}", file=sys.stderr)  # one line, whatever the terminal width
            reports.append(AuditResult.failed(path, str(exc)).to_dict())
            bad = True
            continue
        report = audit(log, cfg).to_dict()
        reports.append(report)
        worst = max(worst, RANK.get(report["status"], 0))
        if not args.quiet:
            # with --json - the table goes to stderr so stdout is the JSON alone
            console = console or _console(to_stderr=json_to_stdout)
            render_terminal(report, console)
        if args.rrd:
            from ..timeline import TimelineError, write_rrd
            try:
                write_rrd(log, report, args.rrd)
                print(f"wrote {args.rrd}", file=sys.stderr)
            except (TimelineError, OSError) as exc:
                print(f"error: {args.rrd}: cannot write the recording ({exc})", file=sys.stderr)
                bad = True
    if args.json:
        text = to_json(reports[0] if len(reports) == 1 else reports)
        if json_to_stdout:
            sys.stdout.write(text + "\n")
        else:
            from ..atomic import atomic_write
            with atomic_write(args.json) as fh:
                fh.write(text + "\n")
    if bad:
        return EXIT_BAD_INPUT
    if args.fail_on and worst >= RANK[args.fail_on]:
        return EXIT_FINDINGS
    return EXIT_OK
