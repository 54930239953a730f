"""The ``ekf-audit`` command: a thin layer over the library API.

Each subcommand lives in its own module, which exposes ``register(subparsers)``; that adds an
argparse sub-parser with ``set_defaults(func=run)`` where ``run(args, out=None, err=None)`` returns
the :class:`~auditor.commands.ExitCode` and writes to the given streams (stdout/stderr by default).
Modules import their heavy dependencies (rerun, dask) inside ``run`` so start-up stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .commands import ExitCode

#: subcommand -> the module that registers it, in help order
SUBCOMMANDS = {"check": "auditor.commands.check", "simulate": "auditor.sim.command",
               "nees": "auditor.commands.nees", "view": "auditor.timeline.command",
               "explain": "auditor.commands.explain", "diff": "auditor.commands.diff",
               "report": "auditor.commands.report", "serve": "auditor.commands.serve",
               "fleet": "auditor.commands.fleet"}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; ``only``: register just that subcommand (start-up: building all five,
    and importing the simulator's scenarios for `simulate`'s options, costs ~15 ms)."""
    parser = argparse.ArgumentParser(
        prog="ekf-audit",
        description="Audit whether a PX4 or ArduPilot EKF was honest: NIS consistency, whiteness, "
                    "bias, delays, gating and NEES, with the parameter to change.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command, module in SUBCOMMANDS.items():
        if only is None or only == command:
            importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None, out=None, err=None) -> int:
    """Run ``ekf-audit`` with ``argv`` (default: the process's), writing to ``out`` / ``err``."""
    args_in = sys.argv[1:] if argv is None else argv
    first = args_in[0] if args_in else None
    parser = build_parser(first if first in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(out or sys.stdout)
        return ExitCode.BAD_INPUT
    try:
        return int(args.func(args, out=out, err=err))
    except KeyboardInterrupt:
        (err or sys.stderr).write("ekf-audit: interrupted\n")
        return ExitCode.INTERRUPTED
    except BrokenPipeError:
        return ExitCode.OK
    except Exception as exc:
        if not _interrupted_query(exc):
            raise
        (err or sys.stderr).write("ekf-audit: interrupted\n")
        return ExitCode.INTERRUPTED


def _interrupted_query(exc: Exception) -> bool:
    """Ctrl-C inside a DuckDB query: DuckDB turns the signal into its own exception (an
    ``InterruptException``, or a ``RuntimeError('Query interrupted')`` from some calls)."""
    duckdb = sys.modules.get("duckdb")
    if duckdb is not None and isinstance(exc, getattr(duckdb, "InterruptException", ())):
        return True
    return isinstance(exc, RuntimeError) and str(exc).startswith("Query interrupted")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
