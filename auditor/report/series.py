"""Plot series for the result view (web page and HTML report): decimated, JSON-ready.

``plot_series(log, result)`` returns, per stream of the log, the innovation per axis with its
sigma (the page draws +-sigma and +-gate*sigma from it), the audit's window-mean NIS with each
window's chi-square band, the autopilot's test ratio with the rejected samples, plus the in-air
phases and the primary-instance changes. The numbers are the engine's own evaluation of the
stream (:func:`_evaluations` is the one place that reaches into the engine), never recomputed.

Decimation keeps a min/max envelope per pixel bucket and every rejected sample, so a spike or a
rejected fix stays visible at any zoom level and a ~100 MB log's series stays a few MB.
"""

from __future__ import annotations

import math

import numpy as np

from parsers.model import FlightLog, InnovationStream

from .result import AuditResult

#: buckets across the flight: about one per horizontal pixel of a wide plot
BUCKETS = 1000
#: log events (console messages, resets, lane switches) listed beside the plots, at most
MAX_EVENTS = 500


def _evaluation(log: FlightLog, source) -> "Evaluation":
    """The engine's :class:`~auditor.engine.Evaluation` (per-stream used rows, windows and each
    window's band): ``source`` itself, or, for a result, the log evaluated again under the
    configuration that result was made with. The one place this module reaches the engine."""
    from dataclasses import fields

    from auditor import AuditConfig, evaluate
    from auditor.engine import Evaluation

    if isinstance(source, Evaluation):
        return source
    result = AuditResult.from_dict(source) if isinstance(source, dict) else source
    known = {f.name for f in fields(AuditConfig)}
    return evaluate(log, AuditConfig(**{k: v for k, v in (result.config or {}).items() if k in known}))


def envelope_indices(t: np.ndarray, y: np.ndarray, t0: float, t1: float, buckets: int = BUCKETS,
                     keep: np.ndarray | None = None) -> np.ndarray:
    """Sorted row indices that keep the min and max of ``y`` in each of ``buckets`` equal time
    buckets over [t0, t1], plus every row where ``keep`` is true. Non-finite ``y`` rows are
    dropped unless kept. With no more rows than 2 x buckets every row is kept."""
    n = len(t)
    finite = np.isfinite(y)
    if n <= 2 * buckets:
        idx = np.flatnonzero(finite | (keep if keep is not None else False))
        return idx
    span = max(t1 - t0, 1e-9)
    b = np.clip(((t - t0) / span * buckets).astype(np.int64), 0, buckets - 1)
    rows = np.flatnonzero(finite)
    picked = [np.zeros(0, np.int64)]
    if len(rows):
        bb, yy = b[rows], y[rows]
        order = np.lexsort((yy, bb))      # by bucket, then value: a bucket's first is its min
        sb = bb[order]
        first = np.flatnonzero(np.concatenate([[True], sb[1:] != sb[:-1]]))
        last = np.concatenate([first[1:] - 1, [len(sb) - 1]])
        picked += [rows[order[first]], rows[order[last]]]
    if keep is not None:
        picked.append(np.flatnonzero(keep))
    return np.unique(np.concatenate(picked))


def _num(a: np.ndarray, digits: int = 5) -> list:
    """Floats rounded to ``digits`` significant digits, NaN/inf as None (strict JSON)."""
    a = np.asarray(a, dtype=float)
    out = []
    for v in a.tolist():
        if not math.isfinite(v):
            out.append(None)
        elif v == 0:
            out.append(0.0)
        else:
            out.append(float(f"{v:.{digits}g}"))
    return out


def _times(t_s: np.ndarray) -> list:
    return [round(v, 4) for v in np.asarray(t_s, float).tolist()]


def _worst_ratio(stream: InnovationStream) -> np.ndarray:
    tr = np.asarray(stream.test_ratio, float).reshape(stream.n, -1)
    if not tr.size:
        return np.full(stream.n, np.nan)
    finite = np.isfinite(tr)
    out = np.where(finite, tr, -np.inf).max(axis=1)
    out[~finite.any(axis=1)] = np.nan
    return out


def _stream_series(stream: InnovationStream, ev, t0: float, t1: float, buckets: int) -> dict:
    t = stream.time_us * 1e-6
    rejected = np.asarray(stream.rejected, bool)
    innov = np.asarray(stream.innovation, float).reshape(stream.n, -1)
    var = np.asarray(stream.innovation_variance, float).reshape(stream.n, -1)
    axes = []
    for j in range(innov.shape[1]):
        name = stream.axes[j] if j < len(stream.axes) else f"axis{j}"
        idx = envelope_indices(t, innov[:, j], t0, t1, buckets, keep=rejected & np.isfinite(innov[:, j]))
        with np.errstate(invalid="ignore"):
            sd = np.where(var[idx, j] > 0, np.sqrt(np.abs(var[idx, j])), np.nan)
        axes.append({"axis": name, "t": _times(t[idx]), "innovation": _num(innov[idx, j]),
                     "sigma": _num(sd) if np.isfinite(sd).any() else None,
                     "rejected": [int(i) for i in np.flatnonzero(rejected[idx])]})

    out: dict = {"instance": stream.instance, "sensor": stream.sensor, "units": stream.units,
                 "gate": float(stream.gate) if stream.gate else None, "axes": axes,
                 "samples": stream.n, "rejected_count": int(rejected.sum())}

    # the autopilot's own (squared) test ratio: decimated on its worst axis, rejected rows kept
    tr = np.asarray(stream.test_ratio, float).reshape(stream.n, -1)
    worst = _worst_ratio(stream)
    cols = [j for j in range(tr.shape[1]) if np.isfinite(tr[:, j]).any()]
    if cols or rejected.any():
        idx = envelope_indices(t, worst, t0, t1, buckets, keep=rejected)
        names = [stream.axes[j] if stream.test_ratio_kind == "per_axis" and j < len(stream.axes)
                 else ("max" if stream.test_ratio_kind == "max_over_axes" else "pooled") for j in cols]
        out["test_ratio"] = {"t": _times(t[idx]), "columns": names,
                             "values": [_num(tr[idx, j]) for j in cols],
                             "rejected": [int(i) for i in np.flatnonzero(rejected[idx])]}

    # the audit's windows: mean NIS against each window's own chi-square band
    if ev is not None and len(ev.win_mean):
        te = stream.time_us[ev.mask] * 1e-6
        a, b = te[ev.win_start], te[ev.win_stop - 1]
        mean = np.asarray(ev.win_mean, float)
        outside = (mean > ev.win_high) | (mean < ev.win_low)
        keep = outside
        if len(mean) > 2 * buckets:  # envelope over window starts; every out-of-band window kept
            w_idx = envelope_indices(a, mean, t0, t1, buckets, keep=keep)
        else:
            w_idx = np.arange(len(mean))
        out["nis"] = {"dof": int(ev.record.dof or stream.dim), "window": int(ev.window),
                      "t_start": _times(a[w_idx]), "t_end": _times(b[w_idx]), "mean": _num(mean[w_idx]),
                      "low": _num(ev.win_low[w_idx]), "high": _num(ev.win_high[w_idx]),
                      "windows": int(len(mean)), "outside": int(outside.sum())}
    return out


def plot_series(log: FlightLog, audited, buckets: int = BUCKETS) -> dict:
    """The plot payload of one audited log (see module docstring); JSON-ready. ``audited``: the
    engine's Evaluation of ``log`` (preferred: nothing is recomputed), or its AuditResult / dict."""
    evals = {(e.stream.instance, e.stream.sensor): e for e in _evaluation(log, audited).streams}
    t0, t1 = log.start_us * 1e-6, log.end_us * 1e-6
    streams = [_stream_series(s, evals.get((s.instance, s.sensor)), t0, t1, buckets)
               for s in log.streams if s.n]
    primary = sorted((int(t), int(i)) for t, i in log.primary)
    return {
        "t_start": round(t0, 4), "t_end": round(t1, 4), "buckets": buckets,
        "in_air": [[round(a * 1e-6, 4), round(b * 1e-6, 4)] for a, b in log.in_air],
        "in_air_source": log.in_air_source,
        "primary": [[round(max(t, log.start_us) * 1e-6, 4), i] for t, i in primary],
        "streams": streams,
        # the log's own messages, as logged (strings from the log: the page shows them as text)
        "events": [{"t": round(e.time_us * 1e-6, 4), "kind": e.kind, "instance": e.instance, "text": e.text}
                   for e in sorted(log.events, key=lambda e: e.time_us)[:MAX_EVENTS]],
        "events_total": len(log.events),
    }
