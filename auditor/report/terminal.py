"""The rich terminal rendering of an :class:`~auditor.report.result.AuditResult`."""

from __future__ import annotations

from .result import AuditResult


VERDICT_STYLE = {"consistent": "green", "overconfident": "bold red", "underconfident": "yellow",
                 "not_evaluated": "dim"}
SEVERITY_STYLE = {"fail": "bold red", "warn": "yellow", "info": "cyan"}
STATUS_STYLE = {"pass": "bold green", "warn": "bold yellow", "fail": "bold red", "error": "bold red"}


def _fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def render_terminal(result: AuditResult, console) -> None:
    """Print one result to a rich ``console``: header, per-sensor table, findings, parameter changes."""
    from rich.table import Table

    log = result.log
    status = result.status
    if status == "error":
        console.print(f"[bold red]error[/] {result.error or log.path}")
        return
    console.print(f"[bold]{log.path}[/]  {log.firmware} · {log.vehicle} · "
                  f"{log.estimator} · {log.duration_s:.1f} s · status "
                  f"[{STATUS_STYLE.get(status, '')}]{status}[/]")
    if log.format == "tlog":
        console.print("[yellow]MAVLink telemetry log[/]: the primary EKF instance's test ratios at the telemetry "
                      "rate only (see LOG005 for what it cannot show)")
    console.print(f"[dim]in air: {len(result.in_air.intervals_s)} phase(s) from "
                  f"{result.in_air.source}[/]")
    sel = result.selection
    if sel and sel["switch_count"]:
        times = ", ".join(f"{sw['t_s']:.1f} s {sw['from']}->{sw['to']}" for sw in sel["switches"][:8])
        more = f" (+{sel['switch_count'] - 8} more)" if sel["switch_count"] > 8 else ""
        console.print(f"primary EKF instance: {sel['switch_count']} switch(es): {times}{more}"
                      + (" · [yellow]whipsaw[/] (EKF702)" if sel["whipsaw"] else ""))
    table = Table(show_lines=False, header_style="bold")
    for col in ("EKF", "sensor", "dim", "samples", "rate Hz", "NIS mean", "effect", "band", "windows",
                "high", "low", "verdict", "diagnoses / reason"):
        table.add_column(col, justify="right" if col in ("dim", "samples", "rate Hz", "NIS mean", "effect",
                                                         "windows", "high", "low") else "left")
    for s in result.sensors:
        band = "-" if not s.nis_band else f"[{s.nis_band[0]:.3f}, {s.nis_band[1]:.3f}]"
        ekf = f"{s.instance}{'*' if s.primary else ''}"
        extra = ", ".join(s.diagnoses) if s.verdict != "not_evaluated" else (s.reason or "")
        table.add_row(ekf, s.sensor, str(s.dim), str(s.samples), _fmt(s.rate_hz, 1),
                      _fmt(s.nis_mean, 3), _fmt(s.effect, 2), band,
                      str(s.windows), str(s.windows_high), str(s.windows_low),
                      f"[{VERDICT_STYLE.get(s.verdict, '')}]{s.verdict}[/]", extra)
    console.print(table)
    console.print("[dim]* primary EKF instance · effect: median NIS / median of chi2(dof), the factor S is off by (1 = honest) · band: "
                  "two-sided 95 % chi-square band for the mean NIS of one window[/]")
    if not result.findings:
        console.print("No findings.")
    for f in result.findings:
        where = f" [{f.sensor}/EKF {f.instance}]" if f.sensor else ""
        console.print(f"[{SEVERITY_STYLE.get(f.severity, '')}]{f.severity:>4}[/] {f.code}{where} "
                      f"{f.message}", highlight=False)
        repair = f.fix
        if repair and repair.param and repair.suggested is not None:
            cur = _fmt(repair.current, 3)
            sug = _fmt(repair.suggested, 3)
            console.print(f"       fix: set {repair.param} {cur} -> {sug}  ({repair.why})", highlight=False)
        elif repair and repair.param:
            console.print(f"       fix: {repair.param} (now {_fmt(repair.current, 3)}): {repair.why}",
                          highlight=False)
        elif repair:
            console.print(f"       fix: {repair.why}", highlight=False)
        if repair and repair.note:
            console.print(f"       [dim]advice: {repair.note}[/]", highlight=False)
    if result.recommendations:
        console.print("[bold]Parameter changes[/] (one value per parameter, from the findings above)")
        for r in result.recommendations:
            sources = ", ".join(f"{x['code']} {x['sensor']}/EKF {x['instance']}" for x in r.sources[:4])
            sitl = "" if r.real_vehicle else " [bold]SITL only, not for a real vehicle[/]"
            console.print(f"  {r.param}: {_fmt(r.current, 4)} -> {_fmt(r.suggested, 4)}{sitl}  [dim]({sources}; "
                          f"{r.why})[/]", highlight=False)
    console.print()
