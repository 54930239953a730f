"""Run a scenario (truth -> sensors -> filter) and write it as a firmware-format log plus its label."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass

import numpy as np

from .ekf import FilterConfig, FilterRun, run_filter
from .scenarios import SCENARIOS, SIM_SENSORS, resolve_knobs
from .truth import BOOT_US, SensorModel, Sensors, Trajectory, make_sensors, make_trajectory

FORMATS = ("ulog", "dataflash")
RATES = {"ulog": ("full", "2hz"), "dataflash": ("10hz", "25hz")}
DEFAULT_RATE = {"ulog": "full", "dataflash": "10hz"}
AUTOPILOT = {"ulog": "px4", "dataflash": "ardupilot"}
GENERATOR = "ekf-auditor sim 1"


@dataclass
class SimResult:
    scenario: str
    knobs: dict
    seed: int
    duration: float
    traj: Trajectory
    sensors: Sensors
    run: FilterRun

    @property
    def autopilot(self) -> str:
        return self.run.config.autopilot


def run_scenario(scenario: str, autopilot: str = "px4", duration: float = 300.0, seed: int = 0,
                 **knobs) -> SimResult:
    """Simulate one flight: the same seed gives the same truth and sensors for either autopilot."""
    k = resolve_knobs(scenario, knobs)
    sc = SCENARIOS[scenario]
    model = SensorModel()
    fkw: dict = {}
    sc.apply(k, model, fkw)
    cfg = FilterConfig.for_autopilot(autopilot, **fkw)
    rng_traj = np.random.default_rng([seed, 1])
    rng_sens = np.random.default_rng([seed, 2])
    traj = make_trajectory(float(duration), rng_traj, aggressiveness=sc.aggressiveness(k))
    sens = make_sensors(traj, model, rng_sens)
    run = run_filter(traj, sens, cfg)
    return SimResult(scenario, k, int(seed), float(duration), traj, sens, run)


def label(res: SimResult, fmt: str, rate: str) -> dict:
    """Ground truth of a simulated log in the auditor's vocabulary (the ``.truth.json`` sidecar)."""
    sc = SCENARIOS[res.scenario]
    faults = sc.faults(res.knobs)
    faulty = sorted({f["sensor"] for f in faults})
    expected = {s: "ok" for s in SIM_SENSORS}
    for f in faults:
        if f["diagnoses"][0] in ("overconfident", "underconfident"):
            expected[f["sensor"]] = f["diagnoses"][0]
        elif expected[f["sensor"]] == "ok":
            expected[f["sensor"]] = "inconsistent"
    m = res.sensors.model
    return {
        "generator": GENERATOR,
        "scenario": res.scenario,
        "description": sc.description,
        "format": fmt,
        "rate": rate,
        "autopilot": res.autopilot,
        "duration_s": res.duration,
        "seed": res.seed,
        "knobs": res.knobs,
        "faults": [dict(instance=0, **f) for f in faults],
        "faulty_sensors": faulty,
        "healthy_sensors": [s for s in SIM_SENSORS if s not in faulty],
        "expected_verdict": expected,
        "in_air_us": _in_air_us(res.traj),          # log clock (time_us), first/last airborne instant
        # the injected GNSS glitch bursts (log clock, time_us of the fixes they corrupt; all while airborne)
        "glitch_bursts": [{"start_us": BOOT_US + int(round(a * 1e6)), "end_us": BOOT_US + int(round(b * 1e6)),
                           "jump_m": round(j, 3)} for a, b, j in res.sensors.glitch_bursts],
        "filter_assumed": asdict(res.run.config),
        "true_sensor_model": asdict(m),
        "true_imu_bias": {"accel": res.sensors.accel_bias.tolist(), "gyro": res.sensors.gyro_bias.tolist()},
    }


def _in_air_us(traj: Trajectory) -> list[int]:
    air = np.flatnonzero(traj.in_air)
    if not len(air):
        return []
    return [BOOT_US + int(round(traj.t[air[0]] * 1e6)), BOOT_US + int(round(traj.t[air[-1]] * 1e6))]


def write_log(res: SimResult, out_path: str, fmt: str = "ulog", rate: str | None = None,
              truth_json: bool = True) -> dict:
    """Write ``res`` in ``fmt`` at logging ``rate``; returns the label (also written as a sidecar)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}")
    rate = rate or DEFAULT_RATE[fmt]
    if rate == "full" and fmt == "dataflash":
        rate = "25hz"
    if rate == "2hz" and fmt == "dataflash":
        rate = "10hz"
    if rate not in RATES[fmt]:
        raise ValueError(f"rate for {fmt} must be one of {', '.join(RATES[fmt])}")
    if AUTOPILOT[fmt] != res.autopilot:
        raise ValueError(f"a {res.autopilot} filter run cannot be written as {fmt}")
    lab = label(res, fmt, rate)
    if fmt == "ulog":
        from .ulog_writer import write_ulog
        write_ulog(res, out_path, rate, lab)
    else:
        from .dataflash_writer import write_dataflash
        write_dataflash(res, out_path, rate, lab)
    if truth_json:
        with open(truth_path(out_path), "w") as fh:
            json.dump(lab, fh, indent=1, default=float)
            fh.write("\n")
    return lab


def truth_path(out_path: str) -> str:
    return os.fspath(out_path) + ".truth.json"


def simulate(scenario: str, out_path: str, fmt: str = "ulog", rate: str | None = None,
             duration: float = 300.0, seed: int = 0, truth_json: bool = True, **knobs) -> dict:
    """Simulate ``scenario`` and write a PX4 ULog (``fmt="ulog"``) or ArduPilot DataFlash log.

    Returns the label dict (scenario, faulty sensors, expected diagnoses, magnitude, seed, knobs).
    """
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}")
    res = run_scenario(scenario, AUTOPILOT[fmt], duration, seed, **knobs)
    return write_log(res, out_path, fmt, rate, truth_json)
