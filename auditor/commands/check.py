"""``ekf-audit check LOG...``: audit logs, print a table, optionally write JSON and a recording."""

from __future__ import annotations

from . import ExitCode, open_or_report, say, streams

RANK = {"pass": 0, "warn": 1, "fail": 2}


def register(sub) -> None:
    p = sub.add_parser("check", help="audit one or more logs (PX4 .ulg, ArduPilot .bin, MAVLink .tlog)",
                       description="Audit EKF consistency of PX4 ULog, ArduPilot DataFlash and MAVLink telemetry logs.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files (format detected from content)")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE ('-' for stdout: "
                                                  "then stdout holds the JSON alone)")
    p.add_argument("--fail-on", choices=["warn", "fail"], help="exit 1 when a log's status reaches this level")
    p.add_argument("--rrd", metavar="FILE", help="also write a rerun recording (one log only)")
    p.add_argument("--html", metavar="FILE", help="also write the self-contained HTML report (one log only)")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.add_argument("--alpha", type=float, default=0.05, help="two-sided alpha of each window's band")
    p.add_argument("--min-effect", type=float, default=1.5,
                   help="effect (median NIS / median of chi2(dof), the factor S is off by) beyond which a "
                        "significant excess is a verdict (default 1.5)")
    p.add_argument("-q", "--quiet", action="store_true", help="no terminal table")
    p.set_defaults(func=run)


def _console(stream):
    from rich.console import Console

    console = Console(file=stream, highlight=False)
    if not console.is_terminal:
        console.width = 200  # a redirected table keeps its columns instead of wrapping at 80
    return console


def run(args, out=None, err=None) -> ExitCode:
    from .. import AuditConfig, evaluate, internal_error
    from ..report import AuditResult, render_terminal, to_json

    out, err = streams(out, err)
    json_to_stdout = args.json == "-"
    console = None
    for option in ("rrd", "html"):
        if getattr(args, option) and len(args.logs) > 1:
            say(err, f"ekf-audit: --{option} takes one log at a time")
            return ExitCode.BAD_INPUT
    cfg = AuditConfig(alpha=args.alpha, min_effect=args.min_effect, include_ground=args.include_ground)
    results, bad, worst = [], False, 0
    for path in args.logs:
        log, problem = open_or_report(path, err, prefix="error")   # one line, whatever the terminal width
        if log is None:
            results.append(AuditResult.failed(path, problem))
            bad = True
            continue
        try:
            evaluation = evaluate(log, cfg)
        except Exception as exc:  # noqa: BLE001 - an audit bug on one log: one line, the others go on
            problem = internal_error(path, exc)
            say(err, f"error: {problem}")
            results.append(AuditResult.failed(path, problem))
            bad = True
            continue
        result = evaluation.result
        results.append(result)
        worst = max(worst, RANK.get(result.status, 0))
        if not args.quiet:
            # with --json - the table goes to stderr so stdout is the JSON alone
            console = console or _console(err if json_to_stdout else out)
            render_terminal(result, console)
        if args.rrd:
            from ..timeline import TimelineError, write_rrd
            try:
                write_rrd(log, evaluation, args.rrd)
                say(err, f"wrote {args.rrd}")
            except TimelineError as exc:   # names the file and the problem
                say(err, f"error: {exc}")
                bad = True
            except OSError as exc:
                say(err, f"error: {args.rrd}: cannot write the recording ({exc.strerror or exc})")
                bad = True
        if args.html:
            from ..report.html import write_report
            try:
                write_report(log, evaluation, args.html)
                say(err, f"wrote {args.html}")
            except OSError as exc:
                say(err, f"error: {args.html}: cannot write the report ({exc.strerror or exc})")
                bad = True
    if args.json:
        text = to_json(results[0] if len(results) == 1 else results)
        if json_to_stdout:
            out.write(text + "\n")
        else:
            from ..atomic import atomic_write
            try:
                with atomic_write(args.json) as fh:
                    fh.write(text + "\n")
            except OSError as exc:
                say(err, f"error: {args.json}: cannot write the report ({exc.strerror or exc})")
                bad = True
    if bad:
        return ExitCode.BAD_INPUT
    if args.fail_on and worst >= RANK[args.fail_on]:
        return ExitCode.FINDINGS
    return ExitCode.OK
