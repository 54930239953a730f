"""``ekf-audit simulate``: write a simulated PX4 ULog or ArduPilot DataFlash log with a known fault."""

from __future__ import annotations

from ..commands import ExitCode, say, streams


def register(subparsers) -> None:
    from .scenarios import ALL_KNOBS
    p = subparsers.add_parser(
        "simulate", help="write a simulated PX4/ArduPilot log with a known, injected EKF fault",
        description="Simulate a multicopter flight, run a real EKF on its sensors and write the result "
                    "as a PX4 ULog or ArduPilot DataFlash log (plus <out>.truth.json with the label).")
    p.add_argument("out", nargs="?", help="output log path (.ulg or .bin)")
    p.add_argument("--list", action="store_true", help="list scenarios and their knobs, then exit")
    p.add_argument("--scenario", default="healthy", help="scenario name (see --list)")
    p.add_argument("--format", dest="fmt", choices=("ulog", "dataflash"), default=None,
                   help="log format (default: from the extension, .bin -> dataflash, else ulog)")
    p.add_argument("--rate", default=None,
                   help="logging rate: ulog full (SITL, default) or 2hz (hardware); dataflash 10hz (default) "
                        "or 25hz (ATTITUDE_FAST)")
    p.add_argument("--duration", type=float, default=300.0, help="flight length, s (>= 60; default 300)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same flight)")
    p.add_argument("--no-truth", action="store_true", help="do not write the <out>.truth.json label")
    for name, knob in ALL_KNOBS.items():
        p.add_argument("--" + name.replace("_", "-"), dest="knob_" + name, type=knob.type, default=None,
                       metavar=knob.type.__name__.upper(), help=knob.help)
    p.set_defaults(func=run)


def _list() -> str:
    from .scenarios import SCENARIOS
    lines = []
    for sc in SCENARIOS.values():
        lines.append(f"{sc.name:20s} {sc.description}")
        for n, k in sc.knobs.items():
            lines.append(f"{'':22s}--{n.replace('_', '-')} (default {k.default}): {k.help}")
    return "\n".join(lines)


def run(args, out=None, err=None) -> ExitCode:
    out, err = streams(out, err)
    if args.list:
        say(out, _list())
        return ExitCode.OK
    if not args.out:
        say(err, "ekf-audit simulate: an output path is required (or --list)")
        return ExitCode.BAD_INPUT
    from . import simulate
    fmt = args.fmt or ("dataflash" if args.out.lower().endswith((".bin", ".log")) else "ulog")
    knobs = {k[5:]: v for k, v in vars(args).items() if k.startswith("knob_") and v is not None}
    try:
        lab = simulate(args.scenario, args.out, fmt=fmt, rate=args.rate, duration=args.duration,
                       seed=args.seed, truth_json=not args.no_truth, **knobs)
    except ValueError as exc:
        say(err, f"ekf-audit simulate: {exc}")
        return ExitCode.BAD_INPUT
    faults = ", ".join(f"{f['sensor']}: {'/'.join(f['diagnoses'])}" for f in lab["faults"]) or "none (healthy)"
    say(out, f"wrote {args.out} ({lab['format']}, {lab['rate']}, {lab['duration_s']:.0f} s, seed {lab['seed']}); "
             f"scenario {lab['scenario']}; injected: {faults}")
    return ExitCode.OK
