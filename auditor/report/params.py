"""The suggested parameter changes as a file the autopilot's ground station loads.

* PX4: QGroundControl's ``.params`` format: ``#`` comment lines, then one tab-separated row per
  parameter ``vehicle-id  component-id  name  value  type`` where type is MAV_PARAM_TYPE
  (9 = REAL32). Every parameter the audit suggests (EKF2_*_NOISE, *_GATE, *_DELAY) is a PX4
  float parameter; integer-valued ones found in the log's parameters as integers are written 6
  (INT32).
* ArduPilot: a ``.parm`` file (Mission Planner / MAVProxy ``param load``): ``NAME,VALUE`` lines,
  ``#`` comments.

Only the changes are written: loading the file sets those parameters and leaves the rest.
"""

from __future__ import annotations

from pathlib import Path

from .result import AuditResult

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


def _value_text(v: float, integer: bool) -> str:
    return str(int(round(v))) if integer else f"{v:.6g}"


def params_file(result: AuditResult | dict, vehicle_id: int = 1, component_id: int = 1) -> dict | None:
    """``{"filename", "text", "format"}`` of the parameter file, or None without a suggestion."""
    if isinstance(result, dict):
        result = AuditResult.from_dict(result)
    recs = [r for r in result.recommendations if r.param and r.suggested is not None]
    if not recs or result.status == "error":
        return None
    stem = Path(result.log.path or "flight").stem or "flight"
    source = Path(result.log.path or "").name
    if result.log.autopilot == "ArduPilot":
        lines = [f"# ekf-audit suggested parameter changes for {source}",
                 f"# {result.log.firmware or 'ArduPilot'}; review before loading (MAVProxy: param load FILE)"]
        lines += [f"# {r.param}: {r.current} -> {r.suggested} ({r.why})" for r in recs]
        lines += [f"{r.param},{_value_text(r.suggested, False)}" for r in recs]
        return {"filename": f"{stem}-ekf-audit.parm", "text": "\n".join(lines) + "\n", "format": "parm"}
    lines = [f"# Onboard parameters for Vehicle {vehicle_id}", "#",
             f"# ekf-audit suggested parameter changes for {source}",
             f"# Stack: PX4; {result.log.firmware or ''}".rstrip(), "#",
             "# Vehicle-Id Component-Id Name Value Type"]
    for r in recs:
        integer = isinstance(r.current, int) and not isinstance(r.current, bool)
        ptype = MAV_PARAM_TYPE_INT32 if integer else MAV_PARAM_TYPE_REAL32
        lines.append(f"{vehicle_id}\t{component_id}\t{r.param}\t{_value_text(r.suggested, integer)}\t{ptype}")
    return {"filename": f"{stem}-ekf-audit.params", "text": "\n".join(lines) + "\n", "format": "qgc"}
