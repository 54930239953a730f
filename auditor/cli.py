"""The ``ekf-audit`` command: a thin layer over the library API.

Each subcommand lives in its own module, which exposes ``register(subparsers)``; that adds an
argparse sub-parser with ``set_defaults(func=run)`` where ``run(args) -> int`` is the exit status.
Modules import their heavy dependencies (rerun, dask) inside ``run`` so start-up stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules providing subcommands, in help order.
SUBCOMMAND_MODULES = (
    "auditor.commands.check",
    "auditor.sim.command",
    "auditor.commands.nees",
    "auditor.timeline.command",
    "auditor.commands.explain",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ekf-audit",
        description="Audit whether a PX4 or ArduPilot EKF was honest: NIS consistency, whiteness, "
                    "bias, delays, gating and NEES, with the parameter to change.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ekf-audit: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
