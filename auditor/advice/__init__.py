"""Advice a vehicle can take: every suggested parameter value checked against the autopilot's documentation.

A check's suggestion is a statistical estimate (the noise scaled by sqrt(effect), the delay plus the measured
lag). Before it reaches the user it goes through :func:`advise`:

1. **The receiver's own accuracy.** PX4 EKF2 fuses max(``EKF2_GPS_P_NOISE``, eph) and max(``EKF2_GPS_V_NOISE``,
   speed accuracy); ArduPilot documents ``EK3_VELNE_M_NSE`` as a lower limit on the receiver-reported speed
   accuracy and fuses max(``EK3_POSNE_M_NSE``, reported horizontal accuracy). Where the logged receiver accuracy
   (or, on PX4 v1.14+, the fused observation variance itself) was above the parameter, the parameter did not set
   the noise: lowering it changes nothing (the suggestion is withheld and the note says what would help), raising
   it must start from the noise actually fused. A suggestion is never below the receiver's reported accuracy.
2. **The documented range** (``parameters.csv``: range, default, unit, meaning and source per autopilot and
   firmware line): a suggestion outside it is clamped, and the note says so.
3. **Simulated flights** (ArduPilot ``SIM_*`` parameters or SIM records, PX4 SITL board): the advice is marked
   ``real_vehicle = False``.

ArduPilot gates are percent of a standard deviation; the checks compute them in standard deviations, so the
table's ``scale`` (100) turns current and suggested values into the parameter's own unit.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parsers.model import FlightLog, InnovationStream

from ..report.result import Finding, Fix

TABLE = Path(__file__).with_name("parameters.csv")

#: noise parameters the EKF floors with the receiver's own accuracy: (parameter, stream) -> (ReceiverAccuracy
#: field or None where only the fused observation variance tells, multiplier m: the EKF fuses max(accuracy, m x param))
RECEIVER_FLOORED = {
    ("EKF2_GPS_P_NOISE", "gnss_pos"): ("horizontal_m", 1.0), ("EKF2_GPS_V_NOISE", "gnss_vel"): ("speed_m_s", 1.0),
    ("EKF2_GPS_P_NOISE", "gnss_hgt"): (None, 1.5),      # PX4: max(vacc, 1.5 EKF2_GPS_P_NOISE)
    ("EK3_POSNE_M_NSE", "gnss_pos"): ("horizontal_m", 1.0), ("EK3_VELNE_M_NSE", "gnss_vel"): ("speed_m_s", 1.0),
    ("EK2_POSNE_M_NSE", "gnss_pos"): ("horizontal_m", 1.0), ("EK2_VELNE_M_NSE", "gnss_vel"): ("speed_m_s", 1.0),
}
NOT_REAL = "a simulated (SITL) flight: the sensors are simulated, so this is no advice for a real vehicle"


@dataclass(frozen=True)
class ParamSpec:
    """One row of ``parameters.csv``: a parameter as the autopilot documents it."""

    autopilot: str
    firmware: str           # "all", or "<1.18": the firmware versions the row holds for
    param: str
    min: float | None
    max: float | None
    default: float | None
    unit: str
    scale: float            # parameter value = scale x the value the checks compute
    meaning: str
    source: str

    def applies_to(self, version: tuple[int, int] | None) -> bool:
        if self.firmware == "all" or version is None:
            return True
        below = re.fullmatch(r"<(\d+)\.(\d+)", self.firmware)
        return bool(below) and version < (int(below[1]), int(below[2]))


def _number(text: str) -> float | None:
    return float(text) if text.strip() else None


@functools.cache
def table() -> tuple[ParamSpec, ...]:
    """Every parameter the auditor may recommend (read once)."""
    with TABLE.open(newline="", encoding="utf-8") as f:
        return tuple(ParamSpec(r["autopilot"], r["firmware"], r["param"], _number(r["min"]), _number(r["max"]),
                               _number(r["default"]), r["unit"], float(r["scale"]), r["meaning"], r["source"])
                     for r in csv.DictReader(f))


def firmware_version(firmware: str) -> tuple[int, int] | None:
    """(major, minor) from 'PX4 v1.15.0 (...)' or 'ArduCopter V4.4.4 (...)'."""
    m = re.search(r"[vV](\d+)\.(\d+)", firmware or "")
    return (int(m[1]), int(m[2])) if m else None


def spec(log: FlightLog, param: str) -> ParamSpec | None:
    version = firmware_version(log.firmware)
    return next((p for p in table() if p.param == param and p.autopilot == log.autopilot and p.applies_to(version)),
                None)


def is_sitl(log: FlightLog) -> bool:
    """A simulated flight: ArduPilot SITL sets SIM_* parameters and logs SIM records; PX4 names its SITL board."""
    if log.autopilot == "ArduPilot":
        return any(k.startswith("SIM_") for k in log.parameters) or bool(log.truth and
                                                                         log.truth.source.startswith("SIM"))
    return "SITL" in log.metadata.get("ver_hw", "") or "SITL" in log.vehicle


def clamp(value: float, p: ParamSpec) -> tuple[float, str | None]:
    """``value`` inside p's documented range, and a note when it had to be moved."""
    if p.min is not None and value < p.min:
        return p.min, f"{value:.4g} is below the documented minimum of {p.param} ({p.min:g} {p.unit}): clamped"
    if p.max is not None and value > p.max:
        return p.max, f"{value:.4g} is above the documented maximum of {p.param} ({p.max:g} {p.unit}): clamped"
    return value, None


def fused_noise(log: FlightLog, stream: InnovationStream | None, param: str) -> tuple[float, str] | None:
    """The receiver-side noise floor under ``param`` in flight, in the parameter's unit: the median fused
    observation sigma where the log has it (PX4 v1.14+ ``observation_variance``), else the median
    receiver-reported accuracy; divided by the EKF's multiplier; with its source."""
    if stream is None or (param, stream.sensor) not in RECEIVER_FLOORED:
        return None
    field, m = RECEIVER_FLOORED[param, stream.sensor]
    if stream.observation_variance is not None:
        r = stream.observation_variance[:, 0]
        ok = np.isfinite(r) & (r > 0) & log.in_air_mask(stream.time_us)
        if ok.any():
            return float(np.sqrt(np.median(r[ok]))) / m, "the fused observation noise" + (f" / {m:g}" if m != 1 else "")
    rx = log.receiver
    if rx is None or field is None:
        return None
    values = np.asarray(getattr(rx, field), dtype=float)
    ok = np.isfinite(values) & (values > 0) & log.in_air_mask(rx.time_us)
    if not ok.any():
        return None
    return float(np.median(values[ok])) / m, "the receiver-reported accuracy"


def advise(log: FlightLog, fix: Fix, stream: InnovationStream | None = None) -> Fix:
    """``fix`` as advice a vehicle can take (see the module docstring); unchanged without a parameter."""
    if fix is None or not fix.param:
        return fix
    notes = []
    p = spec(log, fix.param)
    scale = p.scale if p else 1.0
    current = fix.current * scale if fix.current is not None else None
    suggested = fix.suggested * scale if fix.suggested is not None else None
    clamped = False
    floor = fused_noise(log, stream, fix.param) if suggested is not None else None
    if floor is not None and current:
        level, what = floor
        if level > current * 1.05:
            factor = suggested / current
            if factor <= 1:
                notes.append(f"{what} (median {level:.3g}) was above {fix.param} = {current:g} and set the noise "
                             f"the EKF fused: lowering {fix.param} changes nothing. The receiver's accuracy estimate "
                             "is what the filter trusted; a receiver that over-states its error needs its "
                             "configuration (or, in SITL, the simulated GPS accuracy) checked")
                suggested = None
            else:
                suggested = level * factor
                notes.append(f"{what} (median {level:.3g}) set the fused noise, not {fix.param} = {current:g}: "
                             f"the suggestion scales {level:.3g} by {factor:.3g}")
        elif suggested < level:
            notes.append(f"{suggested:.4g} is below {what} (median {level:.3g}); the EKF fuses the larger of the "
                         f"two, so {fix.param} below {level:.3g} would change nothing: raised to it")
            suggested, clamped = level, True
    if p is None and suggested is not None:
        notes.append(f"{fix.param} is not in the auditor's parameter table: its documented range is unchecked")
    elif p is not None and suggested is not None:
        suggested, note = clamp(suggested, p)
        if note:
            notes.append(note)
            clamped = True
    if is_sitl(log):
        notes.append(NOT_REAL)
    return dataclasses.replace(
        fix, current=current, suggested=None if suggested is None else round(suggested, 4), clamped=clamped,
        unit=p.unit if p else None, documented_range=[p.min, p.max] if p else None,
        note="; ".join(notes) or None, real_vehicle=not is_sitl(log))


def advise_findings(log: FlightLog, findings: list[Finding]) -> None:
    """Replace every finding's fix with :func:`advise`'s (in place)."""
    for f in findings:
        if f.fix is not None:
            f.fix = advise(log, f.fix, log.stream(f.sensor, f.instance or 0) if f.sensor else None)
