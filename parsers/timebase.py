"""Time that goes wrong inside a log: found, handled and reported once, for every format.

A damaged or unusual log can hold time stamps that repeat, run backwards or jump: a block the
logger (or an SD card) wrote twice, a clock reset or reboot inside one file, two recordings in one
file, a flipped bit in one time stamp.  Every statistic downstream (windows, whiteness, delays,
bootstrap blocks) assumes each series' time increases strictly, so :func:`enforce_increasing`
makes it so on the finished :class:`FlightLog`, and says what it dropped:

* a single sample far ahead of both neighbours (a corrupt time stamp) is dropped alone;
* every other sample is kept only if its time is after every sample kept before it: a repeated
  time, a duplicated or overlapping block, and everything recorded after a clock reset until the
  clock passes its old value again, are dropped (a reset is told apart from a duplicated block by
  going back more than :data:`RESET_S` or to before the series' first sample);
* forward jumps of the vehicle-motion series (logged continuously, unlike a sensor that may pause)
  longer than :data:`JUMP_S` and 100 times its median step are kept (the engine's windows never
  cross a gap) and reported.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from .model import FlightLog

RESET_S = 60.0     # going back more than this (or before the first sample): a clock reset / reboot
JUMP_S = 60.0      # a forward step longer than this is reported as a time jump

__all__ = ["increasing", "enforce_increasing", "RESET_S", "JUMP_S"]


def increasing(t: np.ndarray, strict: bool = True) -> np.ndarray:
    """Mask of the samples of ``t`` to keep so that ``t[mask]`` increases strictly (``strict``)
    or never decreases (see the module docstring for the rule)."""
    t = np.asarray(t, dtype=np.int64)
    n = len(t)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    after = np.greater if strict else np.greater_equal
    if after(t[1:], t[:-1]).all():
        return keep
    # one-sample spikes: later than the next sample, while the next one follows the previous
    spike = np.zeros(n, dtype=bool)
    spike[0] = t[0] > t[1] and (n < 3 or bool(after(t[2], t[1])))
    if n >= 3:
        spike[1:-1] = (t[1:-1] > t[2:]) & after(t[2:], t[:-2])
    keep &= ~spike
    run_max = np.maximum.accumulate(np.where(spike, np.iinfo(np.int64).min, t))
    keep[1:] &= after(t[1:], run_max[:-1])
    return keep


def _describe(name: str, t: np.ndarray, keep: np.ndarray, t0_us: int, clock: bool) -> str | None:
    """One clause about what was dropped from (and, for a ``clock`` series, found in) series
    ``name``; None if nothing."""
    dropped = ~keep
    jumps = np.zeros(0, dtype=np.int64)
    if clock:
        steps = np.diff(t[keep])
        # long in absolute terms and against the series' own rate
        typical = float(np.sort(steps)[len(steps) // 2]) if len(steps) else 0.0
        jumps = np.flatnonzero((steps > JUMP_S * 1e6) & (steps > 100 * typical))
    if not dropped.any() and not len(jumps):
        return None
    parts = []
    if t.min() == t.max():
        return (f"{name}: its time stamp never changes (t = {int(t[0])} in all {len(t)} samples); "
                "only the first sample is kept")
    if dropped.any():
        i = int(np.flatnonzero(dropped)[0])
        prev = int(np.max(t[:i][keep[:i]])) if keep[:i].any() else int(t[0])
        back = (prev - int(t[i])) * 1e-6
        if back < 0:
            kind = "a corrupt time stamp"
        elif back == 0:
            kind = "a repeated time stamp"
        elif back > RESET_S or t[i] < t[0]:
            kind = f"the clock went back {back:.1f} s (a clock reset, reboot or second recording)"
        else:
            kind = f"time went back {back:.3g} s (a duplicated or overlapping block)"
        parts.append(f"{int(dropped.sum())} of {len(t)} samples dropped, the first at sample {i} "
                     f"(t = {(int(t[i]) - t0_us) * 1e-6:.3f} s: {kind})")
    if len(jumps):
        tk = t[keep]
        j = int(jumps[0])
        parts.append(f"{len(jumps)} forward jump(s) over {JUMP_S:g} s, the first by "
                     f"{(int(tk[j + 1]) - int(tk[j])) * 1e-6:.1f} s at t = {(int(tk[j]) - t0_us) * 1e-6:.3f} s")
    return f"{name}: " + "; ".join(parts)


def _select_rows(obj, time_field: str, keep: np.ndarray, skip: tuple[str, ...] = ()) -> None:
    """Index in place every array field of ``obj`` with one row per ``time_field`` sample."""
    n = len(keep)
    for f in fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == n:
            setattr(obj, f.name, v[keep])


def enforce_increasing(log: FlightLog) -> FlightLog:
    """Make every time series of ``log`` strictly increasing, in place; add one warning saying
    what was dropped or found per series.  Returns ``log``."""
    notes: list[str] = []
    t0 = int(log.start_us)

    def check(name, t, clock=False):
        if t is None or len(t) < 2:
            return None
        t = np.asarray(t, dtype=np.int64)
        keep = increasing(t)
        note = _describe(name, t, keep, t0, clock)
        if note:
            notes.append(note)
        return None if keep.all() else keep

    kept = []
    for s in log.streams:
        keep = check(f"{s.sensor} (EKF {s.instance})", s.time_us)
        if keep is not None:
            s = s.select(keep)
        if s.n:
            kept.append(s)
    log.streams = kept
    for inst, st in log.states.items():
        keep = check(f"states (EKF {inst})", st.time_us)
        if keep is not None:
            _select_rows(st, "time_us", keep)
    if log.motion is not None:
        m = log.motion
        keep = check("motion", m.time_us, clock=True)
        if keep is not None:
            _select_rows(m, "time_us", keep, skip=("angular_rate", "angular_rate_time_us"))
        keep = check("angular rate", m.angular_rate_time_us)
        if keep is not None:
            m.angular_rate, m.angular_rate_time_us = m.angular_rate[keep], m.angular_rate_time_us[keep]
    if log.truth is not None:
        keep = check("truth", log.truth.time_us)
        if keep is not None:
            _select_rows(log.truth, "time_us", keep)
    if log.primary:
        t = np.array([p[0] for p in log.primary], dtype=np.int64)
        keep = increasing(t)
        log.primary = [p for p, k in zip(log.primary, keep) if k]
    log.in_air = _clean_intervals(log.in_air)
    if notes:
        log.warnings.append("time stamps that repeat, go backwards or jump: " + "; ".join(notes[:6])
                            + (f"; and {len(notes) - 6} more series" if len(notes) > 6 else ""))
    return log


def _clean_intervals(iv: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Intervals with start <= end, sorted, overlapping ones merged (unchanged when already so)."""
    good = sorted((a, b) for a, b in iv if a <= b)
    out: list[tuple[int, int]] = []
    for a, b in good:
        if out and a < out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out
