"""Flight-to-flight comparison: "I changed these parameters; is the filter more honest now?"

``diff_logs(a, b)`` audits two logs and compares them:

* the parameters that differ, EKF parameters first (those the streams name as gate, noise or
  delay, then every ``EKF2_`` / ``EK3_`` / ``EK2_`` one), learned or calibration values apart
  (sensor offsets, compass and IMU calibration, learned biases, counters and statistics: they
  change between flights without anyone tuning anything), then the rest;
* per EKF instance and sensor: the verdict, the effect (median NIS over the chi-square median:
  1 is honest), the delay estimate and the rejected fraction, before and after, and whether the
  stream moved towards honesty (``|log effect|`` smaller by at least 10 %);
* the findings that appeared and the ones that went away (by code, sensor and instance), each
  saying whether the other log could have shown it (a telemetry log cannot show a whiteness
  finding: its absence there is no improvement).

The result is plain JSON-ready data; :func:`render` prints it for the terminal.
"""

from __future__ import annotations

import math
import re

from .report.result import AuditResult

EKF_PREFIXES = ("EKF2_", "EK3_", "EK2_", "AHRS_EKF_TYPE")
#: Values the vehicle learns or is calibrated to, and counters: they differ between any two flights.
LEARNED = re.compile(
    r"^(CAL_|TC_[AGBM]\d|EKF2_MAGBIAS_|EKF2_(ABIAS|GBIAS)_INIT|SENS_BOARD_[XYZ]_OFF|SENS_.*_OFF\d?$|"
    r"COMPASS_(OFS|DIA|ODI|MOT|SCALE|DEC|ORIENT|DEV_ID|PRIO)|INS_(ACC|GYR)\d?_?(OFFS|SCAL|ID)|INS_(ACC|GYR)OFFS|"
    r"INS_TCAL|INS_GYR_CAL|BARO\d?_GND_PRESS|BARO_GND_TEMP|ARSPD\d?_(OFFSET|RATIO)|AHRS_TRIM_|STAT_|"
    r"LND_FLIGHT_T_|COM_FLIGHT_UUID|SYS_RESTART_TYPE|MIS_TOTAL|FORMAT_VERSION|SYSID_SW_|GND_ABS_PRESS|"
    r"RC\d+_(MIN|MAX|TRIM)$|SERVO_AUTO_TRIM|INS_ACC\d?ID|INS_GYR\d?ID|BARO\d?_DEVID|LOG_LASTFILE)")
HONESTY_STEP = 0.1     # inconsistent in both: |log effect| must shrink (grow) by this fraction


def _value(v):
    if v is None:
        return None
    return round(float(v), 6)


def parameter_changes(pa: dict[str, float], pb: dict[str, float], stream_params: set[str]) -> dict:
    """Parameters that differ between two logs, grouped (see the module docstring)."""
    groups: dict[str, list] = {"ekf": [], "learned": [], "other": []}
    for name in sorted(set(pa) | set(pb)):
        a, b = pa.get(name), pb.get(name)
        if a is not None and b is not None and (a == b or (math.isnan(a) and math.isnan(b))):
            continue
        row = {"param": name, "a": _value(a), "b": _value(b)}
        if name in stream_params or name.startswith(EKF_PREFIXES):
            if LEARNED.match(name):
                groups["learned"].append(row)
            else:
                row["used_by_streams"] = name in stream_params
                groups["ekf"].append(row)
        elif LEARNED.match(name):
            groups["learned"].append(row)
        else:
            groups["other"].append(row)
    # the parameters a stream names (gate, noise, delay) lead: they are what the question is about
    groups["ekf"].sort(key=lambda r: (not r["used_by_streams"], r["param"]))
    return groups


def _delay_ms(s) -> float | None:
    motion = s.evidence.get("motion") if s else None
    if not motion or motion.get("delay_s") is None:
        return None
    return round(1000.0 * motion["delay_s"], 1)


def _honesty(a, b) -> str:
    """From the verdicts (which carry the statistics' false-alarm control): consistent in both is
    unchanged whatever the effects do (their difference is sampling noise); a verdict reached or
    lost decides; inconsistent in both compares ``|log effect|``."""
    if not (a and b and a.evaluated and b.evaluated):
        return "not comparable"
    ok_a, ok_b = a.verdict == "consistent", b.verdict == "consistent"
    if ok_a and ok_b:
        return "unchanged"
    if ok_b:
        return "more honest"
    if ok_a:
        return "less honest"
    if not (a.effect and b.effect and a.effect > 0 and b.effect > 0):
        return "not comparable"
    da, db = abs(math.log(a.effect)), abs(math.log(b.effect))
    if db < da * (1 - HONESTY_STEP):
        return "more honest"
    if db > da * (1 + HONESTY_STEP):
        return "less honest"
    return "unchanged"


def stream_changes(ra: AuditResult, rb: AuditResult) -> list[dict]:
    keys = sorted({(s.instance, s.sensor) for s in ra.sensors} | {(s.instance, s.sensor) for s in rb.sensors})
    out = []
    for inst, sensor in keys:
        a, b = ra.sensor(sensor, inst), rb.sensor(sensor, inst)
        ea = a.effect if a else None
        eb = b.effect if b else None
        out.append({
            "instance": inst, "sensor": sensor,
            "verdict": [a.verdict if a else None, b.verdict if b else None],
            "effect": [ea, eb],
            "honesty": _honesty(a, b),
            "delay_ms": [_delay_ms(a), _delay_ms(b)],
            "rejected_fraction": [a.rejected.get("fraction") if a else None, b.rejected.get("fraction") if b else None],
            "reason": [a.reason if a else "not in this log", b.reason if b else "not in this log"],
        })
    return out


def finding_changes(ra: AuditResult, rb: AuditResult) -> dict:
    def key(f):
        # the message's subject ("gnss_pos (EKF 0)", "velocity NEES (EKF 0, ...)") tells apart the
        # several findings one code can make about one log
        return (f.code, f.sensor, f.instance, f.message.split(":")[0] if f.sensor is None else "")
    ka = {key(f): f for f in ra.findings}
    kb = {key(f): f for f in rb.findings}

    def rows(keys, src, other):
        return [{"code": k[0], "sensor": k[1], "instance": k[2], "severity": src[k].severity,
                 "message": src[k].message, "other_log": _can_show(other, k[0], k[1], k[2])}
                for k in sorted(keys, key=lambda k: tuple(map(str, k)))]
    return {"appeared": rows(kb.keys() - ka.keys(), kb, ra), "gone": rows(ka.keys() - kb.keys(), ka, rb)}


#: finding families that need the signed innovation per axis (whiteness, bias, timing)
NEEDS_INNOVATIONS = ("EKF2", "EKF3", "EKF5")


def _can_show(r: AuditResult, code: str, sensor: str | None, instance: int | None) -> str:
    """Whether the other log could have made this finding: a finding missing from a log that cannot
    show it is no change."""
    if sensor is None:
        return "can show it"
    rec = r.sensor(sensor, instance if instance is not None else 0)
    if rec is None:
        return "no such stream"
    if not rec.evaluated:
        return "not evaluated there"
    if code.startswith(NEEDS_INNOVATIONS) and rec.evidence.get("ratios_only"):
        return "cannot show it (test ratios only)"
    return "can show it"


def diff_logs(path_a: str, path_b: str, config=None) -> dict:
    """Audit both logs and compare them (raises :class:`parsers.LogError` for an unreadable log)."""
    from parsers import open_log

    from . import audit

    la, lb = open_log(path_a), open_log(path_b)
    ra, rb = audit(la, config), audit(lb, config)
    named = {p for log in (la, lb) for s in log.streams for p in (s.gate_param, s.noise_param, s.delay_param) if p}
    streams = stream_changes(ra, rb)
    notes = []
    if la.autopilot != lb.autopilot:
        notes.append(f"A is {la.autopilot}, B is {lb.autopilot}: their parameters do not correspond one to one")
    if {la.format, lb.format} & {"tlog"} and la.format != lb.format:
        notes.append("one log is a telemetry log: its streams hold only the primary instance's test ratios")
    better = sum(s["honesty"] == "more honest" for s in streams)
    worse = sum(s["honesty"] == "less honest" for s in streams)
    return {
        "a": {"path": ra.log.path, "firmware": ra.log.firmware, "status": ra.status, "sha256": ra.log.sha256},
        "b": {"path": rb.log.path, "firmware": rb.log.firmware, "status": rb.status, "sha256": rb.log.sha256},
        "parameters": parameter_changes(la.parameters, lb.parameters, named),
        "streams": streams,
        "findings": finding_changes(ra, rb),
        "summary": {"more_honest": better, "less_honest": worse,
                    "unchanged": sum(s["honesty"] == "unchanged" for s in streams),
                    "not_comparable": sum(s["honesty"] == "not comparable" for s in streams),
                    "status": [ra.status, rb.status]},
        "notes": notes,
    }


def _fmt(v, spec="{:.3g}") -> str:
    return "-" if v is None else spec.format(v) if isinstance(v, (int, float)) else str(v)


def render(d: dict) -> str:
    """The diff as terminal text (plain; the CLI prints it)."""
    lines = [f"A: {d['a']['path']} ({d['a']['firmware']}, {d['a']['status']})",
             f"B: {d['b']['path']} ({d['b']['firmware']}, {d['b']['status']})", ""]
    p = d["parameters"]
    titles = (("ekf", "EKF parameters that differ"), ("other", "other parameters that differ"),
              ("learned", "learned / calibration values that differ (not tuning)"))
    for key, title in titles:
        rows = p[key]
        lines.append(f"{title}: {len(rows) if rows else 'none'}")
        for r in rows[:40 if key != "learned" else 15]:
            lines.append(f"  {r['param']:<22} {_fmt(r['a'], '{:g}'):>12} -> {_fmt(r['b'], '{:g}')}")
        if len(rows) > (40 if key != "learned" else 15):
            lines.append(f"  ... {len(rows) - (40 if key != 'learned' else 15)} more (--json for all)")
    lines += ["", "per EKF instance and sensor (effect: median NIS / chi-square median, 1 = honest):",
              f"  {'EKF':>3} {'sensor':<10} {'verdict A -> B':<32} {'effect A -> B':<16} {'delay ms':<14} "
              f"{'rejected':<16} change"]
    for s in d["streams"]:
        va, vb = s["verdict"]
        lines.append(f"  {s['instance']:>3} {s['sensor']:<10} {str(va) + ' -> ' + str(vb):<32} "
                     f"{_fmt(s['effect'][0]) + ' -> ' + _fmt(s['effect'][1]):<16} "
                     f"{_fmt(s['delay_ms'][0], '{:g}') + ' -> ' + _fmt(s['delay_ms'][1], '{:g}'):<14} "
                     f"{_fmt(s['rejected_fraction'][0], '{:.2%}') + ' -> ' + _fmt(s['rejected_fraction'][1], '{:.2%}'):<16} "
                     f"{s['honesty']}")
    f = d["findings"]
    for key, title in (("appeared", "findings that appeared in B"), ("gone", "findings gone in B")):
        lines.append("")
        lines.append(f"{title}: {len(f[key]) if f[key] else 'none'}")
        for x in f[key][:30]:
            other = "" if x["other_log"] == "can show it" else f"  [{'A' if key == 'appeared' else 'B'}: {x['other_log']}]"
            lines.append(f"  {x['code']} {x['severity']:<4} {x['message'][:140]}{other}")
    sm = d["summary"]
    lines += [f"note: {n}" for n in d.get("notes", [])]
    lines += ["", f"summary: {sm['more_honest']} stream(s) more honest, {sm['less_honest']} less honest, "
                  f"{sm['unchanged']} unchanged, {sm['not_comparable']} not comparable; status "
                  f"{sm['status'][0]} -> {sm['status'][1]}"]
    return "\n".join(lines)
