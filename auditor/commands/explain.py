"""``ekf-audit explain CODE``: print a rule's documentation (from the check's docstring)."""

from __future__ import annotations

from . import ExitCode, say, streams


def register(sub) -> None:
    p = sub.add_parser("explain", help="show what a finding code means and how to fix it")
    p.add_argument("code", nargs="?", help="rule code (EKF101) or name (nis-overconfident); omit to list all")
    p.set_defaults(func=run)


def run(args, out=None, err=None) -> ExitCode:
    from ..checks import all_checks, explain

    out, err = streams(out, err)
    if not args.code:
        for c in all_checks():
            say(out, f"{c.code}  {c.name}")
        return ExitCode.OK
    text = explain(args.code)
    if text is None:
        say(err, f"ekf-audit: unknown rule {args.code!r} (see `ekf-audit explain` for the list)")
        return ExitCode.BAD_INPUT
    say(out, text)
    return ExitCode.OK
