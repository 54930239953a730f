"""Turn a :class:`~parsers.model.FlightLog` (and its audit, an :class:`~auditor.engine.Evaluation`)
into one rerun recording.

The NIS windows and bands drawn are the engine's own (``StreamEvaluation``): the timeline never
re-derives which samples the audit used.

Everything bulk goes through ``send_columns`` (one call per entity), so the cost is a few
milliseconds per 100k samples; only styles are logged row-wise, once, as static data.
rerun is imported inside functions so importing this module stays cheap.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from auditor.engine import AuditConfig, Evaluation, StreamEvaluation, stream_nis
from auditor.report.result import Finding, Fix, SensorRecord
from auditor.stats.consistency import chi2_band
from parsers.model import FlightLog, InnovationStream

from . import paths as P

AXIS_COLORS = {
    "N": (230, 60, 60), "E": (40, 170, 60), "D": (50, 90, 230),
    "x": (230, 60, 60), "y": (40, 170, 60), "z": (50, 90, 230),
}
FALLBACK_COLORS = [(230, 60, 60), (40, 170, 60), (50, 90, 230), (200, 120, 0), (150, 60, 200)]
SIGMA_COLOR = (150, 150, 150)
GATE_COLOR = (230, 140, 0)
BAND_COLOR = (230, 140, 0)
NIS_SAMPLE_COLOR = (120, 160, 220)
NIS_MEAN_COLOR = (20, 60, 160)
REJECT_COLOR = (220, 0, 0)


class TimelineError(Exception):
    """The recording cannot be made (rerun disabled, viewer unavailable…); one line."""


@dataclass
class StreamLayout:
    """What was logged for one stream, so the blueprint only shows views that have data."""

    instance: int
    sensor: str
    units: str
    axes: tuple[str, ...]
    innovation: list[tuple[str, str | None]] = field(default_factory=list)  # (innov, sigma|None)
    nis: list[str] = field(default_factory=list)
    test_ratio: list[str] = field(default_factory=list)
    rejected: str | None = None
    rejected_count: int = 0
    flagged: bool = False
    verdict: str | None = None
    primary: bool = False
    worst_severity: int = 0
    dim: int = 1
    window: int = P.DEFAULT_WINDOW
    diagnoses: list[str] = field(default_factory=list)
    nis_ymax: float | None = None   # y range of the NIS view: the windows and band, not the spikes


@dataclass
class Layout:
    """Everything the blueprint needs to know about a recording."""

    streams: list[StreamLayout]
    has_motion_speed: bool = False
    has_turn_rate: bool = False
    has_phases: bool = False
    has_events: bool = False


@contextmanager
def rerun_enabled(force: bool):
    """Create streams with ``RERUN=off`` lifted when ``force`` (an explicit request for data)."""
    saved = os.environ.get("RERUN")
    lifted = force and saved is not None and saved.strip().lower() in ("off", "0", "false", "no")
    if lifted:
        del os.environ["RERUN"]
    try:
        yield
    finally:
        if lifted:
            os.environ["RERUN"] = saved


def rerun_disabled_by_env() -> bool:
    """True when the environment would make rerun silently drop everything."""
    return (os.environ.get("RERUN") or "").strip().lower() in ("off", "0", "false", "no")


def _ns(time_us: np.ndarray) -> np.ndarray:
    return np.asarray(time_us, dtype=np.int64) * 1000


def _seconds_to_ns(t: float) -> int:
    return int(round(float(t) * 1e9))


class _Writer:
    """Thin helper over one RecordingStream: typed, bulk, NaN-free columns."""

    def __init__(self, rec):
        import rerun as rr

        self.rr = rr
        self.rec = rec

    def index(self, t_ns: np.ndarray):
        return [self.rr.TimeColumn(P.TIMELINE, duration=np.asarray(t_ns, np.int64).astype("timedelta64[ns]"))]

    def style_lines(self, path, names, colors, widths=None, policy="MinMax", interpolation=None):
        kwargs = dict(names=names, colors=colors, aggregation_policy=policy)
        if widths is not None:
            kwargs["widths"] = widths
        if interpolation is not None:
            kwargs["interpolation_mode"] = interpolation
        self.rec.log(path, self.rr.SeriesLines(**kwargs), static=True)

    def scalars(self, path, t_ns, values) -> int:
        """Log ``values`` (n,) or (n, m) at ``t_ns``, dropping rows with any non-finite value."""
        values = np.asarray(values, dtype=np.float64)
        finite = np.isfinite(values) if values.ndim == 1 else np.isfinite(values).all(axis=1)
        if not finite.any():
            return 0
        if not finite.all():
            t_ns, values = np.asarray(t_ns)[finite], values[finite]
        self.rec.send_columns(path, indexes=self.index(t_ns), columns=self.rr.Scalars.columns(scalars=values))
        return int(finite.sum())

    def constant(self, path, t0_ns, t1_ns, values) -> None:
        """A horizontal line (or several): the same values at the first and last time."""
        row = np.asarray(values, dtype=np.float64).reshape(1, -1)
        data = np.vstack([row, row])
        self.rec.send_columns(path, indexes=self.index(np.array([t0_ns, t1_ns])),
                              columns=self.rr.Scalars.columns(scalars=data if data.shape[1] > 1 else data[:, 0]))

    def text(self, path, t_ns, texts, levels) -> None:
        if not len(texts):
            return
        self.rec.send_columns(path, indexes=self.index(np.asarray(t_ns, np.int64)),
                              columns=self.rr.TextLog.columns(text=list(texts), level=list(levels)))


def _axis_color(axis: str, j: int):
    return AXIS_COLORS.get(axis, FALLBACK_COLORS[j % len(FALLBACK_COLORS)])


def rejection_ratio(stream: InnovationStream) -> np.ndarray:
    """The test ratio shown at a rejected sample: the worst axis, NaN when not logged."""
    tr = np.asarray(stream.test_ratio, float)
    if tr.ndim == 1:
        tr = tr[:, None]
    out = np.full(stream.n, np.nan)
    if tr.size:
        finite = np.isfinite(tr)
        any_finite = finite.any(axis=1)
        out[any_finite] = np.where(finite, tr, -np.inf).max(axis=1)[any_finite]
    return out


def _test_ratio_columns(stream: InnovationStream) -> list[tuple[int, str]]:
    kind = stream.test_ratio_kind
    tr = np.asarray(stream.test_ratio, float)
    if tr.ndim == 1:
        tr = tr[:, None]
    if kind == "none" or not tr.size:
        return []
    if kind in ("max_over_axes", "pooled"):
        name = "max" if kind == "max_over_axes" else "pooled"
        return [(0, name)] if np.isfinite(tr[:, 0]).any() else []
    cols = []
    for j in range(tr.shape[1]):
        if np.isfinite(tr[:, j]).any():
            cols.append((j, stream.axes[j] if j < len(stream.axes) else f"axis{j}"))
    return cols


def _log_stream(w: _Writer, stream: InnovationStream, ev: StreamEvaluation | None, primary: bool,
                alpha: float) -> StreamLayout:
    rr = w.rr
    inst, sensor = stream.instance, stream.sensor
    t_ns = _ns(stream.time_us)
    rec = ev.record if ev is not None else None
    lay = StreamLayout(instance=inst, sensor=sensor, units=stream.units, axes=tuple(stream.axes),
                       flagged=P.is_flagged(rec), verdict=rec.verdict if rec else None,
                       primary=rec.primary if rec else primary, dim=stream.dim,
                       window=(ev.window or rec.window or P.DEFAULT_WINDOW) if ev else P.DEFAULT_WINDOW,
                       diagnoses=list(rec.diagnoses) if rec else [])
    if stream.n == 0:
        return lay
    t0, t1 = int(t_ns.min()), int(t_ns.max())
    gate = float(stream.gate) if stream.gate else None

    # innovations and their sigma bands, one entity per axis
    innov = np.asarray(stream.innovation, float).reshape(stream.n, -1)
    var = np.asarray(stream.innovation_variance, float).reshape(stream.n, -1)
    for j in range(innov.shape[1]):
        axis = stream.axes[j] if j < len(stream.axes) else f"axis{j}"
        ipath = P.innovation_path(inst, sensor, axis)
        w.style_lines(ipath, names=f"{axis} innovation [{stream.units}]", colors=_axis_color(axis, j),
                      widths=1.5)
        if not w.scalars(ipath, t_ns, innov[:, j]):
            continue
        spath = None
        with np.errstate(invalid="ignore"):
            sd = np.where(var[:, j] > 0, np.sqrt(np.where(var[:, j] > 0, var[:, j], np.nan)), np.nan)
        if np.isfinite(sd).any():
            spath = P.sigma_path(inst, sensor, axis)
            if gate:
                cols = np.column_stack([sd, -sd, gate * sd, -gate * sd])
                names = ["+1σ (√S)", "−1σ (√S)", f"+gate·σ ({gate:g}σ)", f"−gate·σ ({gate:g}σ)"]
                colors = [SIGMA_COLOR, SIGMA_COLOR, GATE_COLOR, GATE_COLOR]
            else:
                cols = np.column_stack([sd, -sd])
                names, colors = ["+1σ (√S)", "−1σ (√S)"], [SIGMA_COLOR, SIGMA_COLOR]
            w.style_lines(spath, names=names, colors=colors, widths=[1.0] * len(names), policy="MinMax")
            w.scalars(spath, t_ns, cols)
        lay.innovation.append((ipath, spath))

    _log_nis(w, stream, ev, lay, alpha, t_ns, t0, t1)

    # the autopilot's own test ratio, the gate at 1, and rejected samples as crosses
    tr = np.asarray(stream.test_ratio, float).reshape(stream.n, -1)
    for j, name in _test_ratio_columns(stream):
        path = P.test_ratio_path(inst, sensor, name)
        color = (60, 100, 200) if name in ("max", "pooled") else _axis_color(name, j)
        w.style_lines(path, names=f"test ratio {name}", colors=color, widths=1.5, policy="MinMax")
        if w.scalars(path, t_ns, tr[:, j]):
            lay.test_ratio.append(path)
    rejected = np.asarray(stream.rejected, bool)
    if lay.test_ratio or rejected.any():
        gpath = P.test_ratio_path(inst, sensor, "gate")
        w.style_lines(gpath, names="gate (test ratio = 1)", colors=GATE_COLOR, widths=2.0, policy="Off")
        w.constant(gpath, t0, t1, [1.0])
        lay.test_ratio.append(gpath)
    if rejected.any():
        rpath = P.rejected_path(inst, sensor)
        ratio = rejection_ratio(stream)[rejected]
        shown = np.where(np.isfinite(ratio), ratio, 1.0)
        gate_txt = f", gate {gate:g}σ" if gate else ""
        texts = [f"ekf{inst} {sensor} rejected: test ratio {r:.3g}{gate_txt}" if np.isfinite(r)
                 else f"ekf{inst} {sensor} rejected: test ratio not logged (marker drawn at the gate)"
                 for r in ratio]
        rec = w.rec
        rec.log(rpath, rr.SeriesPoints(names="rejected (y = test ratio)", colors=REJECT_COLOR,
                                       markers="cross", marker_sizes=5.0), static=True)
        rec.send_columns(rpath, indexes=w.index(t_ns[rejected]),
                         columns=[*rr.Scalars.columns(scalars=shown),
                                  *rr.TextLog.columns(text=texts, level=["WARN"] * len(texts))])
        lay.rejected = rpath
        lay.rejected_count = int(rejected.sum())
    return lay


def _window_rows(ev: StreamEvaluation, te: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row times and window index for step lines: two rows per window, at its first and its
    last sample, so each window is drawn over exactly the samples it averaged."""
    times = np.column_stack([te[ev.win_start], te[ev.win_stop - 1]]).ravel()
    return times.astype(np.int64), np.repeat(np.arange(len(ev.win_start)), 2)


def _log_nis(w: _Writer, stream: InnovationStream, ev: StreamEvaluation | None, lay: StreamLayout,
             alpha: float, t_ns: np.ndarray, t0: int, t1: int) -> None:
    """NIS per sample, the audit's window means, and each window's chi-square band."""
    eps, k = (ev.sample_nis, ev.record.dof) if ev is not None else stream_nis(stream)
    finite = np.isfinite(eps)
    if not finite.any():
        return
    inst, sensor = stream.instance, stream.sensor
    window = lay.window
    sample = P.nis_path(inst, sensor, "sample")
    w.style_lines(sample, names=f"NIS per sample (k={k})", colors=NIS_SAMPLE_COLOR, widths=1.0)
    w.scalars(sample, t_ns[finite], eps[finite])
    lay.nis.append(sample)

    bpath = P.nis_path(inst, sensor, "band")
    band_names = [f"χ² band low ({100 * (1 - alpha):g} %, N≈{window}, k={k})", "χ² band high", f"E[NIS] = {k}"]
    band_style = dict(colors=[BAND_COLOR, BAND_COLOR, (100, 100, 100)], widths=[1.5, 1.5, 1.0])
    if ev is not None and len(ev.win_start):
        rows, which = _window_rows(ev, t_ns[ev.mask])
        mean = P.nis_path(inst, sensor, "window_mean")
        w.style_lines(mean, names=f"mean NIS per window (≈{window} samples)", colors=NIS_MEAN_COLOR,
                      widths=2.5, policy="MinMax", interpolation="StepAfter")
        w.scalars(mean, rows, ev.win_mean[which])
        lay.nis.append(mean)
        w.style_lines(bpath, names=band_names, policy="Off", interpolation="StepAfter", **band_style)
        w.scalars(bpath, rows, np.column_stack([ev.win_low[which], ev.win_high[which], np.full(len(which), float(k))]))
        finite_means = ev.win_mean[np.isfinite(ev.win_mean)]
        lay.nis_ymax = 1.2 * float(max(np.max(ev.win_high), finite_means.max() if len(finite_means) else 0.0, k))
    else:  # not audited, or the audit evaluated no windows: the nominal band for N samples, as a reference
        b = chi2_band(window, k, alpha)
        w.style_lines(bpath, names=band_names, policy="Off", **band_style)
        w.constant(bpath, t0, t1, [b.low, b.high, float(k)])
        if np.isfinite(b.high):
            lay.nis_ymax = 1.2 * float(max(b.high, np.nanpercentile(eps[finite], 95), k))
    lay.nis.append(bpath)


def _log_motion(w: _Writer, log: FlightLog, lay: Layout) -> None:
    m = log.motion
    if m is None:
        return
    if m.velocity_ned is not None and len(m.time_us):
        v = np.asarray(m.velocity_ned, float).reshape(len(m.time_us), -1)
        if v.shape[1] >= 3:
            t_ns = _ns(m.time_us)
            speeds = {
                "speed": (np.linalg.norm(v[:, :3], axis=1), "speed |v| [m/s]", (30, 30, 30)),
                "horizontal_speed": (np.linalg.norm(v[:, :2], axis=1), "horizontal speed [m/s]", (40, 120, 200)),
                "vertical_speed": (-v[:, 2], "climb rate −v_D [m/s]", (40, 170, 60)),
            }
            for name, (values, label, color) in speeds.items():
                path = f"{P.MOTION}/{name}"
                w.style_lines(path, names=label, colors=color, widths=1.5)
                if w.scalars(path, t_ns, values):
                    lay.has_motion_speed = True
    if m.angular_rate is not None and m.angular_rate_time_us is not None and len(m.angular_rate_time_us):
        rate = np.asarray(m.angular_rate, float).reshape(len(m.angular_rate_time_us), -1)
        if rate.shape[1] >= 3:
            t_ns = _ns(m.angular_rate_time_us)
            path = f"{P.MOTION}/turn_rate"
            w.style_lines(path, names="yaw rate (body z) [deg/s]", colors=(200, 80, 0), widths=1.5)
            ok = w.scalars(path, t_ns, np.degrees(rate[:, 2]))
            path2 = f"{P.MOTION}/angular_rate_norm"
            w.style_lines(path2, names="|ω| [deg/s]", colors=(120, 120, 120), widths=1.0)
            ok2 = w.scalars(path2, t_ns, np.degrees(np.linalg.norm(rate[:, :3], axis=1)))
            lay.has_turn_rate = bool(ok or ok2)


def _log_phases(w: _Writer, log: FlightLog, lay: Layout) -> None:
    rr = w.rr
    start = int(log.start_us) * 1000
    state_api = hasattr(rr, "StateChange") and hasattr(rr, "StateConfiguration")

    def lane(path, times_ns, states, values, colors):
        if state_api:
            w.rec.log(path, rr.StateConfiguration(values=values, colors=colors), static=True)
            w.rec.send_columns(path, indexes=w.index(np.asarray(times_ns, np.int64)),
                               columns=rr.StateChange.columns(state=list(states)))
        else:  # pragma: no cover - older/newer SDK without state lanes
            w.text(path, times_ns, [f"→ {s}" for s in states], ["INFO"] * len(states))
        lay.has_phases = True

    if log.in_air:
        times, states = [], []
        intervals = sorted((int(a), int(b)) for a, b in log.in_air)
        if intervals[0][0] > log.start_us:
            times.append(start); states.append("on ground")
        for a, b in intervals:
            times.append(a * 1000); states.append("in air")
            times.append(b * 1000); states.append("on ground")
        lane(f"{P.PHASES}/in_air", times, states, ["in air", "on ground"], [(40, 170, 60), (150, 150, 150)])
    else:
        lane(f"{P.PHASES}/in_air", [start], ["unknown"], ["unknown"], [(200, 200, 200)])

    if log.primary:
        prim = sorted((int(t), int(i)) for t, i in log.primary)
        names = [f"ekf{i}" for _, i in prim]
        values = sorted(set(names))
        colors = [FALLBACK_COLORS[k % len(FALLBACK_COLORS)] for k in range(len(values))]
        lane(f"{P.PHASES}/primary", [max(t, log.start_us) * 1000 for t, _ in prim], names, values, colors)

    if log.events:
        ev = sorted(log.events, key=lambda e: e.time_us)
        levels = ["WARN" if e.kind in ("lane_switch", "primary_change", "reset") else "INFO" for e in ev]
        texts = [f"[{e.kind}]" + (f" ekf{e.instance}" if e.instance is not None else "") + f" {e.text}"
                 for e in ev]
        w.text(f"{P.PHASES}/events", [int(e.time_us) * 1000 for e in ev], texts, levels)
        lay.has_events = True


def _log_findings(w: _Writer, log: FlightLog, findings: list[Finding]) -> None:
    groups: dict[str, tuple[list[int], list[str], list[str]]] = {}
    for f in findings:
        t_ns = _seconds_to_ns(f.t_start) if f.t_start is not None else int(log.start_us) * 1000
        where = ""
        if f.sensor and f.sensor not in f.message:  # audit messages name it already
            where = (f"ekf{f.instance} " if f.instance is not None else "") + f"{f.sensor}: "
        span = f" (t = {f.t_start:.1f}–{f.t_end:.1f} s)" if f.t_start is not None and f.t_end is not None else ""
        text = f"[{f.code}] {where}{f.message}{span}{_fix_text(f.fix)}"
        times, texts, levels = groups.setdefault(P.finding_path(f), ([], [], []))
        times.append(t_ns); texts.append(text); levels.append(P.LEVELS.get(f.severity, "INFO"))
    for path, (times, texts, levels) in groups.items():
        order = np.argsort(np.asarray(times), kind="stable")
        w.text(path, np.asarray(times)[order], [texts[i] for i in order], [levels[i] for i in order])


def _fix_text(repair: Fix | None) -> str:
    """`` — fix: PARAM 0.5 → 0.3`` from a finding's repair advice (empty when it names no parameter)."""
    if repair is None or not repair.param:
        return ""

    def num(v):
        return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else None

    current, suggested = num(repair.current), num(repair.suggested)
    if current and suggested:
        return f" — fix: {repair.param} {current} → {suggested}"
    return f" — see {repair.param}" + (f" (now {current})" if current else "")


def _summary_markdown(log: FlightLog, evaluation: Evaluation | None, lay: Layout) -> str:
    status = evaluation.result.status if evaluation is not None else "not audited (no report)"
    lines = [f"## {Path(log.path).name}",
             f"{log.autopilot} {log.firmware} · {log.vehicle} · {log.estimator or log.format} · "
             f"{log.duration_s:.0f} s",
             "", f"**Status:** {status}", ""]
    if lay.streams:
        lines += ["| stream | verdict | NIS mean | band | rejected |", "|---|---|---|---|---|"]
        records = _records(evaluation)
        for s in lay.streams:
            rec = records.get((s.instance, s.sensor))
            band_txt = f"{rec.nis_band[0]:.2f}–{rec.nis_band[1]:.2f}" if rec and rec.nis_band else ""
            mean_txt = f"{rec.nis_mean:.2f}" if rec and rec.nis_mean is not None else ""
            flag = " ⚠" if s.flagged else ""
            lines.append(f"| ekf{s.instance} {s.sensor}{flag} | {rec.verdict if rec else ''} | {mean_txt} | "
                         f"{band_txt} | {s.rejected_count} |")
    if log.warnings:
        lines += ["", "**Parser notes:**"] + [f"- {x}" for x in log.warnings]
    lines += ["", f"in-air: {log.in_air_source or 'unknown'}"]
    return "\n".join(lines)


def _records(evaluation: Evaluation | None) -> dict[tuple[int, str], SensorRecord]:
    if evaluation is None:
        return {}
    return {(r.instance, r.sensor): r for r in evaluation.result.sensors}


def _primary_instances(log: FlightLog) -> set[int]:
    if not log.primary:
        return {0}
    return {int(i) for _, i in log.primary}


def _order(streams: list[StreamLayout]) -> list[StreamLayout]:
    from parsers.model import SENSORS

    def key(s: StreamLayout):
        rank = SENSORS.index(s.sensor) if s.sensor in SENSORS else len(SENSORS)
        return (not s.flagged, -s.worst_severity, not s.primary, s.instance, rank, s.sensor)

    return sorted(streams, key=key)


def build_recording(log: FlightLog, evaluation: Evaluation | None = None, *, application_id: str = "ekf-audit",
                    recording_id: str | None = None, force_enable: bool = False):
    """Log ``log`` (and its audit: findings, flags, NIS windows) into a new, sink-less RecordingStream.

    ``evaluation`` is :func:`auditor.evaluate`'s result (None: the raw streams only).

    The data is buffered in the stream; attach a sink afterwards (``rec.save(path)``,
    ``rec.connect_grpc(url)``, ``rec.memory_recording()``) and it is flushed there, blueprint
    included. Raises :class:`TimelineError` when rerun is disabled (``RERUN=off``) unless
    ``force_enable`` lifts that for this stream.
    """
    return record(log, evaluation, application_id=application_id, recording_id=recording_id,
                  force_enable=force_enable)[0]


def record(log: FlightLog, evaluation: Evaluation | None = None, *, application_id: str = "ekf-audit",
           recording_id: str | None = None, force_enable: bool = False):
    """:func:`build_recording`, also returning the :class:`Layout` of what was logged."""
    import rerun as rr

    if recording_id is None:
        recording_id = (log.sha256 or "")[:32] or None
    with rerun_enabled(force_enable):  # the blueprint makes its own stream: keep it lifted throughout
        return _record(rr, log, evaluation, application_id, recording_id)


def _record(rr, log, evaluation, application_id, recording_id):
    from .layout import blueprint

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if not rec.is_enabled():
        raise TimelineError("rerun is disabled by RERUN=off in the environment; unset it "
                            "(or write an explicit .rrd) to get a recording")
    if hasattr(rec, "send_recording_name"):
        rec.send_recording_name(Path(log.path).name or "flight")
    w = _Writer(rec)
    prim = _primary_instances(log)
    lay = Layout(streams=[])
    findings = evaluation.result.findings if evaluation is not None else []
    worst: dict[tuple[int, str], int] = {}
    for f in findings:
        if f.instance is not None and f.sensor:
            key = (f.instance, f.sensor)
            worst[key] = max(worst.get(key, 0), P.SEVERITY_RANK.get(f.severity, 0))
    config = (evaluation.result.config or {}) if evaluation is not None else {}
    alpha = float(config.get("alpha", AuditConfig.alpha))
    evaluated: dict[tuple[int, str], StreamEvaluation] = {}
    for e in (evaluation.streams if evaluation is not None else []):
        evaluated.setdefault((e.stream.instance, e.stream.sensor), e)
    for stream in log.streams:
        ev = evaluated.get((stream.instance, stream.sensor))
        if ev is not None and len(ev.mask) != stream.n:
            ev = None   # an evaluation of another log: its rows do not index this stream
        s_lay = _log_stream(w, stream, ev, stream.instance in prim, alpha)
        s_lay.worst_severity = worst.get((stream.instance, stream.sensor), 0)
        if s_lay.innovation or s_lay.nis or s_lay.test_ratio:
            lay.streams.append(s_lay)
    lay.streams = _order(lay.streams)
    _log_motion(w, log, lay)
    _log_phases(w, log, lay)
    _log_findings(w, log, findings)
    rec.log(P.SUMMARY, rr.TextDocument(_summary_markdown(log, evaluation, lay), media_type="text/markdown"),
            static=True)
    rec.send_blueprint(blueprint(lay), make_active=True, make_default=True)
    return rec, lay
