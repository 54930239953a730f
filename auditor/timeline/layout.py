"""The blueprint: one tab per stream (flagged first), findings, phases and motion beside them."""

from __future__ import annotations

from . import paths as P
from .recording import Layout, StreamLayout


def _full_range(rrb):
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.infinite()))


def tab_name(s: StreamLayout) -> str:
    """``⚠ ekf1 gnss_vel (overconfident, non_white)`` for a flagged stream, else its verdict."""
    name = f"ekf{s.instance} {s.sensor}"
    words = [s.verdict] if s.verdict in P.FLAG_VERDICTS else []
    words += [d for d in s.diagnoses if d not in words]
    if s.flagged:
        shown = ", ".join(words[:3]) + (", …" if len(words) > 3 else "")
        return f"⚠ {name}" + (f" ({shown})" if shown else "")
    return name + (f" ({s.verdict})" if s.verdict else "")


def _stream_tab(rrb, s: StreamLayout):
    base = P.stream_path(s.instance, s.sensor)
    views = []
    for ipath, spath in s.innovation:
        axis = ipath.rsplit("/", 1)[-1]
        contents = [ipath] + ([spath] if spath else [])
        views.append(rrb.TimeSeriesView(
            origin=base, contents=contents, name=f"{s.sensor} {axis} innovation [{s.units}], ±σ, ±gate·σ",
            axis_x=_full_range(rrb), plot_legend=rrb.PlotLegend(visible=True)))
    if s.nis:
        axis_y = rrb.ScalarAxis(range=(0.0, s.nis_ymax), zoom_lock=False) if s.nis_ymax else None
        views.append(rrb.TimeSeriesView(
            origin=base, contents=list(s.nis),
            name=f"NIS (k={s.dim}): window means vs χ² band, N≈{s.window}",
            axis_x=_full_range(rrb), axis_y=axis_y, plot_legend=rrb.PlotLegend(visible=True)))
    if s.test_ratio or s.rejected:
        contents = list(s.test_ratio) + ([s.rejected] if s.rejected else [])
        views.append(rrb.TimeSeriesView(
            origin=base, contents=contents, name="test ratio (gate at 1) and rejected samples",
            axis_x=_full_range(rrb), plot_legend=rrb.PlotLegend(visible=True)))
    shares = [2.0] * len(views)
    if s.rejected:
        views.append(rrb.TextLogView(origin=base, contents=[s.rejected],
                                     name=f"rejected samples ({s.rejected_count})"))
        shares.append(1.0)
    return rrb.Vertical(*views, row_shares=shares, name=tab_name(s))


def blueprint(layout: Layout):
    """A blueprint for what :func:`~auditor.timeline.recording.record` logged."""
    import rerun.blueprint as rrb

    tabs = [_stream_tab(rrb, s) for s in layout.streams]
    side = [rrb.TextDocumentView(origin=P.SUMMARY, name="Audit summary")]
    log_contents = [f"{P.FINDINGS}/**"] + ([f"{P.PHASES}/events"] if layout.has_events else [])
    side.append(rrb.TextLogView(origin="/", contents=log_contents, name="Findings and events"))
    shares = [1.5, 2.0]
    if layout.has_phases:
        side.append(rrb.StateTimelineView(origin=P.PHASES, contents=[f"{P.PHASES}/in_air", f"{P.PHASES}/primary"],
                                          name="Phases: in air, primary instance", time_view=_full_range(rrb)))
        shares.append(0.8)
    motion = []
    if layout.has_motion_speed:
        motion.append(rrb.TimeSeriesView(
            origin=P.MOTION, contents=[f"{P.MOTION}/speed", f"{P.MOTION}/horizontal_speed",
                                       f"{P.MOTION}/vertical_speed"],
            name="Speed", axis_x=_full_range(rrb), plot_legend=rrb.PlotLegend(visible=True)))
    if layout.has_turn_rate:
        motion.append(rrb.TimeSeriesView(
            origin=P.MOTION, contents=[f"{P.MOTION}/turn_rate", f"{P.MOTION}/angular_rate_norm"],
            name="Turn rate", axis_x=_full_range(rrb), plot_legend=rrb.PlotLegend(visible=True)))
    if motion:
        side.append(rrb.Tabs(*motion, name="Motion", active_tab=0))
        shares.append(1.2)
    right = rrb.Vertical(*side, row_shares=shares, name="Audit")
    if tabs:
        root = rrb.Horizontal(rrb.Tabs(*tabs, active_tab=0, name="Sensors"), right,
                              column_shares=[3, 1.3], name="ekf-audit")
    else:
        root = right
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=P.TIMELINE, expanded=False, play_state="paused"),
        rrb.BlueprintPanel(expanded=False),
        rrb.SelectionPanel(expanded=False),
        auto_views=False,
        collapse_panels=False,
    )
