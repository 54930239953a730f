"""The normalised flight-log model: the project's shared vocabulary.

Parsers (ULog, DataFlash, the simulator's readers) fill it; every check reads only it.
Nothing downstream of ``parsers/`` knows which file format a number came from.

Conventions, fixed for every parser:

* Time is ``int64`` microseconds on the log's own clock (``time_us``), never wall clock.
* Innovation is ``predicted - observed`` (h(x) - z), the PX4 and ArduPilot firmware sign.
* ``test_ratio`` is the *squared*, gate-normalised NIS per axis: ``nu**2 / (gate**2 * S)``.
  Autopilots that log its square root (ArduPilot XKF4, PX4 ``estimator_status``) are squared
  by the parser. A sample fails its gate when ``test_ratio > 1``.
* Axes of 3-D quantities are NED (north, east, down) unless ``axes`` says otherwise.
* Arrays are 2-D ``(n, k)`` for per-axis quantities, ``(n,)`` for per-sample flags.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

#: PX4's aid-source vocabulary, used for both autopilots.
SENSORS = (
    "gnss_pos", "gnss_vel", "gnss_hgt", "gnss_yaw", "baro_hgt", "rng_hgt", "mag", "heading",
    "airspeed", "sideslip", "optical_flow", "ev_pos", "ev_vel", "ev_hgt", "ev_yaw", "gravity",
    "drag", "aux_vel", "fake_pos", "fake_hgt", "hagl",
)

#: How the NIS of a stream can be rebuilt from what was logged.
#: ``per_axis``: innovation and its variance are logged per axis (PX4), NIS is exact per axis.
#: ``exact``: one-axis sensor, NIS rebuilt exactly from the logged test ratio and gate (ArduPilot).
#: ``pooled``: only sum(nu_i^2)/(gate^2 * sum(S_i)) is logged (ArduPilot GNSS); S is shared by axes.
#: ``worst_axis``: only the max over axes of the per-axis ratio is logged (ArduPilot 3-axis mag, PX4
#: ``estimator_status`` ratios <= v1.15); ``dim`` is the number of axes the maximum is taken over.
#: ``filtered``: only a low-pass filtered, signed test ratio is logged (PX4 ``estimator_status`` from
#: the ``hdg_test_ratio`` era, PR #23287): a persistence indicator, no NIS can be rebuilt from it.
NisKind = Literal["per_axis", "exact", "pooled", "worst_axis", "filtered"]

#: What the autopilot's own ``test_ratio`` column means.
#: ``per_axis``: one squared ratio per axis; ``max_over_axes``: column 0 holds max over axes, the
#: other columns are NaN; ``pooled``: column 0 holds the pooled ratio; ``none``: not logged.
TestRatioKind = Literal["per_axis", "max_over_axes", "pooled", "none"]


@dataclass
class Provenance:
    """Where a stream came from, so a report can point at the raw log fields."""

    topic: str
    fields: list[str]
    notes: list[str] = field(default_factory=list)
    dropped_duplicates: int = 0
    dropped_resets: int = 0
    dropped_invalid: int = 0


@dataclass
class InnovationStream:
    """One sensor's innovations as seen by one EKF instance, after de-duplication.

    Every row is a distinct measurement the filter processed (a new fusion attempt):
    repeated snapshots and reset samples were removed by the parser (counted in
    ``provenance``).  ``innovation_variance`` is NaN where it was not logged and could
    not be rebuilt.
    """

    sensor: str
    instance: int
    time_us: np.ndarray                 # (n,) int64, measurement (sample) time
    innovation: np.ndarray              # (n, k) float64, predicted - observed
    innovation_variance: np.ndarray     # (n, k) float64, S diagonal; NaN if unknown
    test_ratio: np.ndarray              # (n, k) float64, squared NIS/gate^2; NaN if unknown
    gate: float | None                  # gate in standard deviations (None if unknown)
    fused: np.ndarray                   # (n,) bool, sample was fused
    rejected: np.ndarray                # (n,) bool, sample failed the autopilot's gate/consistency check
    axes: tuple[str, ...]               # axis labels, len k
    units: str                          # unit of the innovation
    provenance: Provenance
    nis_kind: NisKind = "per_axis"
    test_ratio_kind: TestRatioKind = "per_axis"
    gate_param: str | None = None       # parameter the gate came from (e.g. EKF2_GPS_P_GATE)
    noise_param: str | None = None      # measurement-noise parameter (e.g. EKF2_GPS_P_NOISE)
    delay_param: str | None = None      # sensor-delay parameter (e.g. EKF2_GPS_DELAY)
    observation: np.ndarray | None = None           # (n, k) if logged
    observation_variance: np.ndarray | None = None  # (n, k) if logged (R)
    rate_note: str | None = None        # e.g. "logged at 2 Hz (decimated)"
    ratio_quantum: float | None = None  # the logged sqrt(test ratio) is truncated to multiples of this
    # why no chi-square verdict can be drawn from this stream whatever its samples (None: it can)
    not_evaluable: str | None = None
    # (n,) S_test / S_fused where the firmware gates against another variance than it fuses with
    # (ArduPilot GNSS velocity): the ratio-based NIS times this is the NIS against the fused S
    ratio_variance_scale: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return int(self.innovation.shape[1])

    @property
    def n(self) -> int:
        return int(self.time_us.shape[0])

    @property
    def key(self) -> tuple[int, str]:
        return (self.instance, self.sensor)

    def select(self, mask: np.ndarray) -> "InnovationStream":
        """A copy holding only the rows where ``mask`` is true."""
        def pick(a):
            return None if a is None else a[mask]
        return InnovationStream(
            sensor=self.sensor, instance=self.instance, time_us=self.time_us[mask],
            innovation=self.innovation[mask], innovation_variance=self.innovation_variance[mask],
            test_ratio=self.test_ratio[mask], gate=self.gate, fused=self.fused[mask],
            rejected=self.rejected[mask], axes=self.axes, units=self.units,
            provenance=self.provenance, nis_kind=self.nis_kind,
            test_ratio_kind=self.test_ratio_kind, gate_param=self.gate_param,
            noise_param=self.noise_param, delay_param=self.delay_param,
            observation=pick(self.observation), observation_variance=pick(self.observation_variance),
            rate_note=self.rate_note, ratio_quantum=self.ratio_quantum, not_evaluable=self.not_evaluable,
            ratio_variance_scale=pick(self.ratio_variance_scale),
        )


@dataclass
class Motion:
    """Vehicle motion for motion-correlation checks (all optional columns may be empty)."""

    time_us: np.ndarray                     # (n,) int64
    velocity_ned: np.ndarray                # (n, 3) m/s
    angular_rate: np.ndarray | None = None  # (m, 3) rad/s body frame, own time base below
    angular_rate_time_us: np.ndarray | None = None
    acceleration_ned: np.ndarray | None = None  # (n, 3) m/s^2 if logged
    yaw: np.ndarray | None = None           # (n,) rad, heading of the vehicle
    source: str = ""


@dataclass
class StateHistory:
    """One EKF instance's own estimate and covariance diagonal over time.

    ``*_var`` are the diagonal of P for those states (NaN when not logged).  Used for NEES
    against truth and for delay estimation by aligning observations with the filter's states.
    """

    instance: int
    time_us: np.ndarray             # (n,)
    position_ned: np.ndarray        # (n, 3) m, relative to the EKF origin
    velocity_ned: np.ndarray        # (n, 3) m/s
    position_var: np.ndarray        # (n, 3) m^2
    velocity_var: np.ndarray        # (n, 3) (m/s)^2
    yaw: np.ndarray | None = None   # (n,) rad
    yaw_var: np.ndarray | None = None
    source: str = ""
    covariance_note: str = "diagonal only"
    attitude: np.ndarray | None = None   # (n, 4) quaternion (w, x, y, z), body relative to NED
    # The EKF's Gaussian-sum yaw estimator (GNSS velocity + IMU, no magnetometer): a heading
    # reference independent of the compass, held onto time_us (NaN where it had not run)
    gsf_yaw: np.ndarray | None = None      # (n,) rad
    gsf_yaw_var: np.ndarray | None = None  # (n,) rad^2


@dataclass
class Truth:
    """Ground truth (SITL / simulator), in the EKF's local NED frame where alignable."""

    time_us: np.ndarray
    position_ned: np.ndarray        # (n, 3) m
    velocity_ned: np.ndarray        # (n, 3) m/s
    yaw: np.ndarray | None = None   # (n,) rad
    source: str = ""
    frame_note: str = ""


@dataclass
class SensorHeight:
    """One height sensor's own reading over time, independent of what the filter fused.

    ``height_m`` is up-positive on the sensor's own datum (GNSS: above mean sea level; baro: its
    altitude, AMSL or relative to its start; range finder: distance to the ground below, tilt
    not corrected). Only differences over time are compared, so the datum does not matter.
    ``variance`` is the sensor's own reported accuracy squared (GNSS ``epv``/``VAcc``), NaN if not logged.
    """

    sensor: str                 # "baro_hgt", "gnss_hgt", "rng_hgt"
    time_us: np.ndarray         # (n,) int64
    height_m: np.ndarray        # (n,) float64
    variance: np.ndarray        # (n,) float64, m^2, NaN if unknown
    source: str = ""


@dataclass
class ReceiverAccuracy:
    """The GNSS receiver's own 1-sigma accuracy estimates, as logged (the EKFs floor their GNSS noise
    parameters with them). NaN where a receiver does not report one."""

    time_us: np.ndarray             # (n,)
    horizontal_m: np.ndarray        # (n,) position, horizontal (PX4 eph, ArduPilot GPA.HAcc)
    speed_m_s: np.ndarray           # (n,) velocity (PX4 s_variance_m_s, ArduPilot GPA.SAcc)
    source: str = ""


@dataclass
class Event:
    time_us: int
    kind: str        # e.g. "primary_change", "lane_switch", "reset", "message"
    text: str
    instance: int | None = None


@dataclass
class SelectionHistory:
    """How the autopilot chose its primary EKF instance (lane) over time.

    PX4: ``estimator_selector_status`` (the selector's view of every instance); ArduPilot: the
    primary core of XKF4/NKF4.PI.  Per-instance columns are indexed by instance number and are
    None when the log does not carry them.
    """

    time_us: np.ndarray                          # (n,) int64
    primary: np.ndarray                          # (n,) int, primary instance at each row
    source: str                                  # where it came from (topic.field)
    combined_test_ratio: np.ndarray | None = None   # (n, m) PX4 selector's combined ratio
    relative_test_ratio: np.ndarray | None = None   # (n, m) PX4: relative to the primary's
    healthy: np.ndarray | None = None            # (n, m) bool
    changed_count: np.ndarray | None = None      # (n,) PX4 instance_changed_count
    instances_available: int | None = None
    error_score: np.ndarray | None = None        # (n, m) ArduPilot XKF3.ErSc per core


@dataclass
class FlightLog:
    """Everything a check may read about one flight."""

    path: str
    format: Literal["ulog", "dataflash", "tlog", "sim"]
    autopilot: Literal["PX4", "ArduPilot", "sim"]
    firmware: str
    vehicle: str
    start_us: int
    end_us: int
    sha256: str
    streams: list[InnovationStream]
    in_air: list[tuple[int, int]]               # [(t_start_us, t_end_us)]
    in_air_source: str                          # how in_air was found (or why it is unknown)
    parameters: dict[str, float]
    primary: list[tuple[int, int]]              # step function [(time_us, instance)]
    motion: Motion | None = None
    states: dict[int, StateHistory] = field(default_factory=dict)
    truth: Truth | None = None
    receiver: ReceiverAccuracy | None = None    # GNSS receiver-reported accuracy, if logged
    events: list[Event] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)   # data-quality notes from the parser
    estimator: str = ""                         # "EKF2", "EKF3", ...
    metadata: dict[str, str] = field(default_factory=dict)
    heights: list[SensorHeight] = field(default_factory=list)   # raw height sensors (baro, GNSS, range)
    selection: SelectionHistory | None = None   # primary-instance selection (lane switching)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.end_us - self.start_us) * 1e-6)

    @property
    def instances(self) -> list[int]:
        return sorted({s.instance for s in self.streams})

    def stream(self, sensor: str, instance: int = 0) -> InnovationStream | None:
        for s in self.streams:
            if s.sensor == sensor and s.instance == instance:
                return s
        return None

    def primary_at(self, time_us: np.ndarray) -> np.ndarray:
        """Primary instance at each time (the first known primary before the first change)."""
        if not self.primary:
            return np.zeros(len(time_us), dtype=int)
        t = np.array([p[0] for p in self.primary], dtype=np.int64)
        inst = np.array([p[1] for p in self.primary], dtype=int)
        idx = np.clip(np.searchsorted(t, time_us, side="right") - 1, 0, len(t) - 1)
        return inst[idx]

    def in_air_mask(self, time_us: np.ndarray) -> np.ndarray:
        mask = np.zeros(len(time_us), dtype=bool)
        for a, b in self.in_air:
            mask |= (time_us >= a) & (time_us <= b)
        return mask


def hold_onto(t_from: np.ndarray, values: np.ndarray, t_to: np.ndarray, max_age_us: int | None = None,
              valid: np.ndarray | None = None) -> np.ndarray:
    """``values`` (rows at ``t_from``, increasing) held onto ``t_to``: each output row is the last
    row at or before it, NaN where there is none, it is older than ``max_age_us`` or not ``valid``.

    >>> hold_onto(np.array([10, 20]), np.array([1.0, 2.0]), np.array([5, 10, 15, 35]), max_age_us=10)
    array([nan,  1.,  1., nan])
    """
    values = np.asarray(values, dtype=float)
    i = np.searchsorted(t_from, t_to, side="right") - 1
    ok = i >= 0
    j = np.clip(i, 0, None)
    if max_age_us is not None:
        ok &= t_to - t_from[j] <= max_age_us
    if valid is not None:
        ok &= np.asarray(valid, bool)[j]
    out = np.full((len(t_to),) + values.shape[1:], np.nan)
    out[ok] = values[i[ok]]
    return out


#: GPS time: 1980-01-06 00:00:00 UTC in Unix seconds, and GPS - UTC (leap seconds since 2017-01-01;
#: a log from before 2017 comes out at most 2 s late)
GPS_EPOCH_UNIX_S = 315964800.0
GPS_UTC_LEAP_S = 18.0


def utc_iso(unix_s: float) -> str | None:
    """ISO-8601 UTC text (``2026-12-17T03:48:19.250000Z``) for ``FlightLog.metadata["utc_start"]``;
    None outside 2000-2100 (an unset clock, or a damaged time field)."""
    import datetime as dt

    if not (946684800.0 <= unix_s < 4102444800.0):      # also False for NaN
        return None
    return dt.datetime.fromtimestamp(unix_s, dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def printable(text, limit: int = 300) -> str:
    """``text`` as one printable line: control and other non-printable characters escaped
    (``\\n``, ``\\x1b``, ``\\u200b``), bytes decoded as latin-1 first, cut to ``limit`` characters."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        text = bytes(text).decode("latin-1")
    text = str(text)
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[:limit - 3] + "..."


class LogError(Exception):
    """A log that cannot be read; the message is one printable line naming the file and the problem."""

    def __init__(self, path: str, problem: str):
        self.path = printable(path, 500)
        self.problem = printable(problem)
        super().__init__(f"{self.path}: {self.problem}")
