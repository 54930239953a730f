"""``ekf-audit diff A B``: compare two flights (parameters, verdicts, effects, delays, rejections, findings)."""

from __future__ import annotations

from . import ExitCode, say, streams


def register(sub) -> None:
    p = sub.add_parser("diff", help="compare two logs: is the filter more honest after a change?",
                       description="Audit two logs (e.g. before and after a tuning change) and show the "
                                   "parameters that differ, per EKF instance and sensor the verdict, effect, "
                                   "delay and rejected-fraction changes, and the findings that appeared or went.")
    p.add_argument("a", metavar="A", help="the first log (before)")
    p.add_argument("b", metavar="B", help="the second log (after)")
    p.add_argument("--json", metavar="FILE", help="write the comparison as JSON to FILE ('-' for stdout alone)")
    p.add_argument("--include-ground", action="store_true", help="evaluate on-ground samples too")
    p.set_defaults(func=run)


def run(args, out=None, err=None) -> ExitCode:
    from parsers import LogError

    from ..diff import diff_logs, render
    from ..engine import AuditConfig
    from ..report.result import to_json

    out, err = streams(out, err)
    try:
        d = diff_logs(args.a, args.b, AuditConfig(include_ground=args.include_ground))
    except LogError as exc:
        say(err, f"error: {exc}")
        return ExitCode.BAD_INPUT
    if args.json == "-":          # stdout holds the JSON alone; the text goes to stderr
        say(err, render(d))
        out.write(to_json(d) + "\n")
        return ExitCode.OK
    if args.json:   # written before the terminal text, which a closed pipe may cut short
        from ..atomic import atomic_write
        try:
            with atomic_write(args.json) as fh:
                fh.write(to_json(d) + "\n")
        except OSError as exc:
            say(err, f"error: {args.json}: cannot write the comparison ({exc.strerror or exc})")
            return ExitCode.BAD_INPUT
    say(out, render(d))
    return ExitCode.OK
