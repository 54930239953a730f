"""Vocabulary shared by the check families: diagnoses, alphas, parameters, sensor groups."""

from __future__ import annotations

import numpy as np

from parsers.model import FlightLog

from ..report.result import SensorRecord
from .thresholds import FAMILIES

#: the words a stream's ``diagnoses`` list may hold
DIAGNOSES = ("overconfident", "underconfident", "biased", "drifting", "non_white", "time_delay", "glitches")

#: heading sensors, in the order a heading bias is looked for
ANGLE_SENSORS = ("heading", "ev_yaw", "gnss_yaw")
HEIGHT_SOURCES = ("baro_hgt", "rng_hgt", "ev_hgt")


def diagnose(rec: SensorRecord, label: str) -> None:
    """Add ``label`` (one of :data:`DIAGNOSES`) to the stream's diagnoses, once."""
    assert label in DIAGNOSES
    if label not in rec.diagnoses:
        rec.diagnoses.append(label)


def family_alpha(ctx) -> float:
    """The stream's alpha split over the test families (Bonferroni)."""
    return ctx.stream_alpha / FAMILIES


def axis_alpha(ctx) -> float:
    """The stream's alpha split over the test families and the stream's axes (Bonferroni)."""
    return ctx.stream_alpha / FAMILIES / max(1, ctx.stream.dim)


def param(log: FlightLog, name: str | None) -> float | None:
    """The value of parameter ``name`` in the log, or None (also for no name)."""
    return log.parameters.get(name) if name else None


def is_px4(log: FlightLog) -> bool:
    """PX4 by the autopilot field or by its parameters (a simulated log names no autopilot)."""
    return log.autopilot == "PX4" or any(k.startswith("EKF2_") for k in log.parameters)


def process_noise_param(log: FlightLog, sensor: str) -> str:
    """The process-noise parameter that drives the states ``sensor`` observes (gyro noise for
    heading and magnetometer, accelerometer noise for the rest)."""
    rot = sensor in ANGLE_SENSORS or sensor == "mag"
    if is_px4(log):
        return "EKF2_GYR_NOISE" if rot else "EKF2_ACC_NOISE"
    prefix = "EK2_" if log.estimator == "EKF2" else "EK3_"
    return prefix + ("GYRO_P_NSE" if rot else "ACC_P_NSE")


def rounded(x, digits: int):
    """``round(float(x), digits)``, None for None and non-finite values (JSON)."""
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


def fmt_axes(values, axes, unit="", digits=3) -> str:
    return ", ".join(f"{a} {v:+.{digits}g}{unit}" for a, v in zip(axes, values))
