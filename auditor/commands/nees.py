"""``ekf-audit nees LOG...``: Monte-Carlo NEES over several runs with ground truth.

For each run (a log carrying truth: PX4 ``vehicle_local_position_groundtruth``, ArduPilot
SIM/SIM2, or the simulator), the NEES of the position and velocity states is computed against
truth with the logged covariance diagonal (:func:`auditor.engine.nees_series`), put on
a common grid of time since take-off (first in-air instant), and averaged across the M runs at
each grid step. A consistent filter's averaged NEES lies in the Monte-Carlo band
``[chi2_{a/2}(M n)/M, chi2_{1-a/2}(M n)/M]`` (Bar-Shalom 5.4.2) at a fraction 1 - alpha of the
steps; the command prints that fraction per state group.
"""

from __future__ import annotations

from . import ExitCode, open_or_report, say, streams


def register(sub) -> None:
    p = sub.add_parser("nees", help="Monte-Carlo NEES across runs with ground truth",
                       description="Average NEES across several runs (logs with ground truth) per time step since "
                                   "take-off and print the fraction of steps inside the Monte-Carlo band.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="logs with ground truth (same scenario, several seeds)")
    p.add_argument("--step", type=float, default=1.0, help="grid step in seconds (default 1)")
    p.add_argument("--alpha", type=float, default=0.05, help="two-sided alpha of the band (default 0.05)")
    p.add_argument("--instance", type=int, default=None, help="EKF instance (default: the primary)")
    p.add_argument("--json", metavar="FILE", help="also write the per-group summary as JSON ('-' for stdout)")
    p.set_defaults(func=run)


def monte_carlo_nees(runs: list[dict], step: float = 1.0, alpha: float = 0.05) -> dict:
    """Average per-run NEES series on a common grid and test each step against the MC band.

    ``runs``: one dict per run, ``{group: (t_since_takeoff_s, nees, dim)}``. At each grid step the
    runs covering it are averaged (the value of each run is its mean NEES over the step); the band
    uses the number of runs M_t present at that step. Returns per group ``{dim, runs, steps,
    inside, fraction_inside, above, below, mean_nees, band_M}``.

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> runs = [{"position": (np.arange(0, 100, 0.1), rng.chisquare(3, 1000), 3)} for _ in range(20)]
    >>> r = monte_carlo_nees(runs, step=0.1)["position"]; r["runs"], r["fraction_inside"] > 0.9
    (20, True)
    """
    import numpy as np

    from ..stats.consistency import nees_band

    out = {}
    groups = sorted({g for r in runs for g in r})
    for g in groups:
        series = [r[g] for r in runs if g in r]
        dims = {s[2] for s in series}
        if len(dims) != 1:
            raise ValueError(f"{g}: runs disagree on the number of states with logged covariance ({sorted(dims)})")
        dim = dims.pop()
        t_end = max(float(s[0][-1]) for s in series)
        t0 = min(float(s[0][0]) for s in series)
        edges = np.arange(np.floor(t0 / step) * step, t_end + step, step)
        nbin = len(edges) - 1
        sums = np.zeros((len(series), nbin))
        counts = np.zeros((len(series), nbin))
        for i, (t, e, _) in enumerate(series):
            b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, nbin - 1)
            sums[i] = np.bincount(b, weights=e, minlength=nbin)
            counts[i] = np.bincount(b, minlength=nbin)
        present = counts > 0
        per_run = np.where(present, sums / np.maximum(counts, 1), 0.0)
        m = present.sum(axis=0)
        ok = m >= 2
        avg = np.where(ok, per_run.sum(axis=0) / np.maximum(m, 1), np.nan)
        inside = above = below = 0
        for mt in np.unique(m[ok]):
            band = nees_band(int(mt), dim, alpha)
            sel = ok & (m == mt)
            inside += int(np.sum((avg[sel] >= band.low) & (avg[sel] <= band.high)))
            above += int(np.sum(avg[sel] > band.high))
            below += int(np.sum(avg[sel] < band.low))
        steps = int(ok.sum())
        full = nees_band(len(series), dim, alpha)
        out[g] = {"dim": dim, "runs": len(series), "steps": steps, "inside": inside, "above": above,
                  "below": below, "fraction_inside": (inside / steps) if steps else None,
                  "mean_nees": float(np.nanmean(avg)) if steps else None,
                  "band_M": [round(full.low, 4), round(full.high, 4)], "expected_inside": 1 - alpha}
    return out


def run(args, out=None, err=None) -> ExitCode:
    import json

    import numpy as np

    from ..engine import nees_series

    out, err = streams(out, err)
    if args.step <= 0 or not (0 < args.alpha < 1):
        say(err, "ekf-audit nees: --step must be > 0 and --alpha in (0, 1)")
        return ExitCode.BAD_INPUT
    runs, notes = [], set()
    for path in args.logs:
        log, _ = open_or_report(path, err, prefix="ekf-audit nees")
        if log is None:
            return ExitCode.BAD_INPUT
        if log.truth is None:
            say(err, f"ekf-audit nees: {path}: no ground truth in this log (needs *_groundtruth topics, SIM/SIM2 "
                     "or a simulated log)")
            return ExitCode.BAD_INPUT
        series = nees_series(log, args.instance)
        if not series:
            say(err, f"ekf-audit nees: {path}: no state covariance logged to compare with truth")
            return ExitCode.BAD_INPUT
        t_off = (log.in_air[0][0] if log.in_air else log.start_us) * 1e-6
        runs.append({g: (np.asarray(t) - t_off, np.asarray(e), dim) for g, (t, e, dim, note, inst) in series.items()})
        notes.update(note.split("; truth-frame offset")[0] for (_, _, _, note, _) in series.values())
    try:
        summary = monte_carlo_nees(runs, args.step, args.alpha)
    except ValueError as exc:
        say(err, f"ekf-audit nees: {exc}")
        return ExitCode.BAD_INPUT
    text = json.dumps(summary, indent=1) + "\n"
    if args.json == "-":
        out.write(text)
        return ExitCode.OK
    say(out, f"Monte-Carlo NEES over {len(runs)} run(s), {args.step:g} s steps since take-off, "
             f"band at alpha {args.alpha:g}")
    say(out, f"covariance: {' | '.join(sorted(notes))}; position: each run's constant truth-frame offset removed "
             "(median in-air error)")
    say(out, f"{'group':10s} {'dim':>3s} {'runs':>4s} {'steps':>6s} {'mean NEES':>9s} {'band (M runs)':>17s} "
             f"{'inside':>7s} {'above':>6s} {'below':>6s}")
    for g, r in summary.items():
        frac = "-" if r["fraction_inside"] is None else f"{100 * r['fraction_inside']:.1f} %"
        mean = "-" if r["mean_nees"] is None else f"{r['mean_nees']:.2f}"
        say(out, f"{g:10s} {r['dim']:3d} {r['runs']:4d} {r['steps']:6d} {mean:>9s} "
                 f"{str(r['band_M']):>17s} {frac:>7s} {r['above']:6d} {r['below']:6d}")
    if len(runs) < 2:
        say(out, "note: one run - the band needs M >= 2 runs per step; pass several seeds of the same scenario")
    if args.json:
        from ..atomic import atomic_write
        with atomic_write(args.json) as fh:
            fh.write(text)
    return ExitCode.OK
