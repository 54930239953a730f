"""Fault scenarios: each maps its knobs onto the true sensors and/or the filter's assumptions.

A fault is always a *mismatch* between what the hardware does (``SensorModel``) and what the filter
is told (``FilterConfig``), because that is what an EKF consistency audit can see.  ``label()``
states the ground truth in the auditor's vocabulary (sensors: gnss_pos, gnss_vel, baro_hgt,
heading; diagnoses: overconfident, underconfident, biased, drifting, non_white, time_delay,
glitches).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from .ekf import FilterConfig
from .truth import SensorModel

SIM_SENSORS = ("gnss_pos", "gnss_vel", "baro_hgt", "heading")
_SIGMA_ATTR = {"gnss_pos": "gnss_pos_sigma", "gnss_vel": "gnss_vel_sigma", "baro_hgt": "baro_sigma",
               "heading": "heading_sigma"}


@dataclass
class Knob:
    default: Any
    help: str
    type: type = float


@dataclass
class Scenario:
    name: str
    description: str
    knobs: dict[str, Knob]
    apply: Callable[[dict, SensorModel, dict], None]    # (knobs, true sensor model, filter kwargs)
    faults: Callable[[dict], list[dict]]                # -> [{sensor, diagnoses, acceptable, magnitude}]
    aggressiveness: Callable[[dict], float] = field(default=lambda k: 1.0)


def _sensors_of(which: str) -> list[str]:
    if which == "gnss":
        return ["gnss_pos", "gnss_vel"]
    if which not in SIM_SENSORS:
        raise ValueError(f"sensor must be one of gnss, {', '.join(SIM_SENSORS)}; got {which!r}")
    return [which]


def _scale_noise(k, m: SensorModel, f: dict, up: bool):
    """True noise = claimed x factor (overconfident) or / factor (underconfident); claims unchanged."""
    fac = k["factor"] if up else 1.0 / k["factor"]
    for s in _sensors_of(k["sensor"]):
        attr = _SIGMA_ATTR[s]
        claimed = getattr(m, attr)
        if s == "gnss_pos":
            m.gnss_hacc_claim = claimed
        if s == "gnss_vel":
            m.gnss_sacc_claim = claimed
        setattr(m, attr, claimed * fac)


def _noop(k, m, f):
    return None


def _q_small(k, m, f):
    f["acc_noise"] = 0.35 / k["factor"]
    f["gyr_noise"] = 0.015 / k["factor"]


def _gnss_delay(k, m, f):
    m.gnss_lag_s = f.get("gnss_delay_s", 0.110) + k["delay"]


def _mag_delay(k, m, f):
    m.mag_lag_s = f.get("mag_delay_s", 0.0) + k["delay"]


def _heading_bias(k, m, f):
    import math
    m.heading_bias = math.radians(k["bias_deg"])


def _baro_drift(k, m, f):
    m.baro_drift_m_s = k["drift"]


def _glitches(k, m, f):
    m.glitch_rate_per_min = k["glitch_rate"]
    m.glitch_jump_m = k["glitch_jump"]
    m.glitch_len_s = k["glitch_len"]


def _colored(k, m, f):
    m.gnss_pos_corr_s = k["corr_time"]


def _cv(k, m, f):
    f["cv_model"] = True


def _lever(k, m, f):
    m.lever_arm = (k["lever_x"], k["lever_y"], k["lever_z"])


_SENSOR_KNOB = Knob("gnss", "faulty sensor: gnss (pos+vel), gnss_pos, gnss_vel, baro_hgt, heading", str)

SCENARIOS: dict[str, Scenario] = {s.name: s for s in [
    Scenario("healthy", "every sensor behaves as the filter assumes (false-alarm baseline)", {},
             _noop, lambda k: []),
    Scenario("overconfident", "true noise is `factor` x the sigma the filter is told (R under-claimed)",
             {"sensor": _SENSOR_KNOB, "factor": Knob(3.0, "true sigma / claimed sigma (> 1)")},
             lambda k, m, f: _scale_noise(k, m, f, True),
             lambda k: [dict(sensor=s, diagnoses=["overconfident"], acceptable=[],
                             magnitude={"sigma_ratio": k["factor"]}) for s in _sensors_of(k["sensor"])]),
    Scenario("underconfident", "true noise is 1/`factor` of the sigma the filter is told (R over-claimed)",
             {"sensor": _SENSOR_KNOB, "factor": Knob(3.0, "claimed sigma / true sigma (> 1)")},
             lambda k, m, f: _scale_noise(k, m, f, False),
             lambda k: [dict(sensor=s, diagnoses=["underconfident"], acceptable=[],
                             magnitude={"sigma_ratio": 1.0 / k["factor"]}) for s in _sensors_of(k["sensor"])]),
    Scenario("q_too_small", "filter process noise (accel, gyro) divided by `factor`: P too small, lags motion",
             {"factor": Knob(10.0, "nominal Q sigma / filter Q sigma")}, _q_small,
             lambda k: [dict(sensor=s, diagnoses=["overconfident"], acceptable=["non_white"],
                             magnitude={"q_sigma_ratio": 1.0 / k["factor"]}) for s in ("gnss_pos", "gnss_vel")]),
    Scenario("gnss_delay", "GNSS arrives `delay` s later than EKF2_GPS_DELAY / GPS_DELAY_MS says",
             {"delay": Knob(0.18, "uncompensated GNSS delay, s (0.05-0.3)")}, _gnss_delay,
             lambda k: [dict(sensor=s, diagnoses=["time_delay"], acceptable=["non_white"],
                             magnitude={"delay_s": k["delay"]}) for s in ("gnss_pos", "gnss_vel")]),
    Scenario("mag_delay", "magnetometer heading arrives `delay` s later than EKF2_MAG_DELAY says",
             {"delay": Knob(0.15, "uncompensated magnetometer delay, s")}, _mag_delay,
             lambda k: [dict(sensor="heading", diagnoses=["time_delay"], acceptable=["non_white"],
                             magnitude={"delay_s": k["delay"]})]),
    Scenario("heading_bias", "constant magnetometer heading bias (mis-calibration / declination error)",
             {"bias_deg": Knob(5.0, "heading bias, degrees")}, _heading_bias,
             lambda k: [dict(sensor="heading", diagnoses=["biased"], acceptable=["drifting", "non_white"],
                             magnitude={"bias_deg": k["bias_deg"]})]),
    Scenario("baro_drift", "barometer height drifts linearly (thermal drift); baro is the only height "
             "reference, so the estimate follows it and mainly GNSS vertical velocity disagrees",
             {"drift": Knob(0.05, "drift rate, m/s")}, _baro_drift,
             lambda k: [dict(sensor="baro_hgt", diagnoses=["drifting"], acceptable=["biased", "non_white"],
                             magnitude={"drift_m_s": k["drift"]})]),
    Scenario("glitches", "GNSS multipath bursts while airborne: position jumps the gate should reject "
             "(Poisson number, at least one per flight, each starting and ending 3 s or more clear of take-off "
             "and touch-down; the label's glitch_bursts lists them)",
             {"glitch_rate": Knob(1.0, "bursts per minute in the air (a flight carries at least one)"),
              "glitch_jump": Knob(20.0, "jump size, m"),
              "glitch_len": Knob(3.0, "burst length, s")}, _glitches,
             lambda k: [dict(sensor="gnss_pos", diagnoses=["glitches"], acceptable=[],
                             magnitude={"bursts_per_min": k["glitch_rate"], "jump_m": k["glitch_jump"],
                                        "burst_s": k["glitch_len"]})]),
    Scenario("gnss_colored", "GNSS position noise is time-correlated (multipath/atmosphere, Gauss-Markov) "
             "with the claimed sigma, while the filter assumes white noise (the state follows the slow error, "
             "so NIS comes out low)",
             {"corr_time": Knob(5.0, "correlation time of the position noise, s")}, _colored,
             lambda k: [dict(sensor="gnss_pos", diagnoses=["non_white"], acceptable=["underconfident", "drifting"],
                             magnitude={"corr_time_s": k["corr_time"]})]),
    Scenario("unmodelled_dynamics", "constant-velocity filter (ignores the accelerometer) on a turning, "
             "accelerating vehicle", {"aggressiveness": Knob(1.0, "0..1 scales the top leg speed 5..15 m/s")},
             _cv,
             lambda k: [dict(sensor=s, diagnoses=["overconfident", "non_white"], acceptable=[],
                             magnitude={"aggressiveness": k["aggressiveness"]}) for s in ("gnss_vel", "gnss_pos")],
             aggressiveness=lambda k: k["aggressiveness"]),
    Scenario("lever_arm", "GNSS antenna offset from the IMU that the filter does not know (EKF2_GPS_POS_* = 0)",
             {"lever_x": Knob(0.6, "antenna x (forward), m"), "lever_y": Knob(0.0, "antenna y (right), m"),
              "lever_z": Knob(-0.2, "antenna z (down), m")}, _lever,
             lambda k: [dict(sensor=s, diagnoses=["non_white"], acceptable=["biased", "overconfident"],
                             magnitude={"lever_arm_m": [k["lever_x"], k["lever_y"], k["lever_z"]]})
                        for s in ("gnss_vel", "gnss_pos")]),
]}

ALL_KNOBS: dict[str, Knob] = {}
for _s in SCENARIOS.values():
    for _n, _k in _s.knobs.items():
        ALL_KNOBS.setdefault(_n, _k)


def resolve_knobs(scenario: str, knobs: dict) -> dict:
    """Scenario defaults overridden by ``knobs``; unknown knobs are an error."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIOS)}")
    sc = SCENARIOS[scenario]
    extra = set(k for k, v in knobs.items() if v is not None) - set(sc.knobs)
    if extra:
        raise ValueError(f"scenario {scenario!r} has no knob(s) {', '.join(sorted(extra))}; "
                         f"its knobs: {', '.join(sc.knobs) or 'none'}")
    out = {n: k.default for n, k in sc.knobs.items()}
    out.update({k: (sc.knobs[k].type(v)) for k, v in knobs.items() if v is not None})
    return out
