"""Stream evaluation: the used rows of one stream, its windowed NIS test and its sensor record."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from parsers.model import FlightLog, InnovationStream

from ..report.result import SensorRecord
from ..stats.bias import median
from ..stats.consistency import binomial_excess_pvalue, chi2_band, chi2_median, window_bands, windowed_means

from .config import AuditConfig
from .selection import PSEUDO_MEASUREMENTS, air_samples, segments, stream_nis, window_length
from .verdict import verdict


def _empty_int() -> np.ndarray:
    return np.zeros(0, int)


def _empty_float() -> np.ndarray:
    return np.zeros(0)


@dataclass
class StreamEvaluation:
    """One stream as the audit evaluated it: which rows it used and the windows it tested.

    Public: the checks, the timeline and the web page read these arrays rather than re-deriving
    the selection. ``sample_nis`` is the NIS of every logged row (NaN where it cannot be rebuilt);
    ``mask`` says which rows were used (in air, finite NIS); ``nis`` and ``segment`` are per used
    row; window ``i`` averages used rows ``win_start[i]:win_stop[i]`` into ``win_mean[i]``, tested
    against its own band ``[win_low[i], win_high[i]]``. Streams the audit did not evaluate (see
    ``record.reason``) have no windows.
    """

    stream: InnovationStream
    record: SensorRecord
    sample_nis: np.ndarray              # (n,) NIS per logged row
    mask: np.ndarray                    # (n,) rows used (in air, finite NIS)
    nis: np.ndarray                     # NIS of the used rows
    segment: np.ndarray                 # segment id per used row (phases and data gaps)
    window: int = 0
    win_start: np.ndarray = field(default_factory=_empty_int)
    win_stop: np.ndarray = field(default_factory=_empty_int)
    win_mean: np.ndarray = field(default_factory=_empty_float)
    win_low: np.ndarray = field(default_factory=_empty_float)    # each window's own band
    win_high: np.ndarray = field(default_factory=_empty_float)

    @property
    def evaluated(self) -> bool:
        return self.record.evaluated

    @property
    def time_us(self) -> np.ndarray:
        """Log time of the used rows (microseconds)."""
        return self.stream.time_us[self.mask]

    @property
    def time_s(self) -> np.ndarray:
        """Log time of the used rows (seconds)."""
        return self.stream.time_us[self.mask] * 1e-6

    def window_spans(self, which: np.ndarray) -> list[list[float]]:
        """Merge flagged consecutive windows into [t_start, t_end] spans (seconds)."""
        t = self.time_s
        spans: list[list[float]] = []
        for i in np.flatnonzero(which):
            a, b = float(t[self.win_start[i]]), float(t[self.win_stop[i] - 1])
            if spans and i - 1 >= 0 and which[i - 1] and self.segment[self.win_start[i]] == \
                    self.segment[self.win_start[i - 1]]:
                spans[-1][1] = b
            else:
                spans.append([a, b])
        return spans


def _base_record(s: InnovationStream) -> SensorRecord:
    return SensorRecord(
        sensor=s.sensor, instance=s.instance, primary=False, dim=s.dim, dof=s.dim,
        samples=0, logged_samples=s.n, rate_hz=None, nis_mean=None, nis_ratio=None,
        nis_band=None, window=None, windows=0, windows_high=0, windows_low=0,
        effect=None, p_high=None, p_low=None, verdict="not_evaluated", reason=None,
        rejected={"count": int(s.rejected.sum()), "fraction": round(float(s.rejected.mean()), 4) if s.n else 0.0,
                  "intervals": []},
        nis_kind=s.nis_kind, source=s.provenance.topic,
        gate=s.gate, gate_param=s.gate_param, noise_param=s.noise_param,
        delay_param=s.delay_param, units=s.units, axes=list(s.axes), notes=list(s.provenance.notes),
        diagnoses=[],
    )


def evaluate_stream(log: FlightLog, s: InnovationStream, cfg: AuditConfig) -> StreamEvaluation:
    """Select the usable samples of one stream and compute its windowed NIS (no verdict yet)."""
    rec = _base_record(s)
    if s.n:
        dt = np.diff(s.time_us)
        if len(dt) and median(dt) > 0:
            rec.rate_hz = round(float(1e6 / median(dt)), 3)
    per_sample, dof = stream_nis(s)
    rec.dof = dof
    finite = np.isfinite(per_sample)
    in_air = air_samples(log, s.time_us, cfg.include_ground)
    mask = finite & in_air
    ev = StreamEvaluation(stream=s, record=rec, sample_nis=per_sample, mask=mask, nis=per_sample[mask],
                          segment=np.zeros(0, int))
    n = int(mask.sum())
    rec.samples = n
    # primary: the instance the vehicle flew on for most of the evaluated samples
    t_primary = s.time_us[mask] if n else s.time_us[:1]
    rec.primary = bool(len(t_primary) and np.mean(log.primary_at(t_primary) == s.instance) > 0.5)

    reason = None
    if s.not_evaluable:
        reason = s.not_evaluable
    elif s.sensor in PSEUDO_MEASUREMENTS:
        reason = PSEUDO_MEASUREMENTS[s.sensor]
    elif not finite.any():
        reason = ("no innovation variance logged" if s.nis_kind == "per_axis" else
                  "neither innovation variance nor test ratio logged for this sensor")
    elif not log.in_air and not in_air.any():
        reason = "the vehicle never left the ground in this log (use --include-ground for bench logs)"
    elif not in_air.any():
        reason = "no samples while in air"
    elif n < cfg.min_samples:
        reason = f"only {n} in-air samples (need {cfg.min_samples})"
    if reason:
        rec.reason = reason
        return ev

    ev.segment = segments(s.time_us[mask], log.in_air, cfg.gap_factor)
    window = window_length(n, cfg)
    w = windowed_means(ev.nis, window, ev.segment)
    if len(w.mean) < cfg.min_windows:
        rec.reason = (f"only {len(w.mean)} windows of {window} samples fit in the in-air data "
                      f"(need {cfg.min_windows})")
        return ev
    band = chi2_band(window, dof, cfg.alpha)  # the nominal band; each window is tested against its own
    low, high = window_bands(w.size, dof, cfg.alpha)
    ev.window, ev.win_start, ev.win_stop, ev.win_mean = window, w.start, w.stop, w.mean
    ev.win_low, ev.win_high = low, high
    rec.nis_mean = round(float(np.mean(ev.nis)), 4)
    rec.nis_ratio = round(float(np.mean(ev.nis) / dof), 4)
    # the effect size the verdict uses: median NIS over the median of chi2(dof), a robust estimate of
    # the factor S is off by, so glitch bursts cannot make a stream "overconfident" (nor hide that
    # most of it is underconfident); the gating checks report the bursts instead
    rec.effect = round(float(median(ev.nis) / chi2_median(dof)), 4)
    rec.nis_band = [round(band.low, 4), round(band.high, 4)]
    rec.window, rec.windows = window, int(len(w.mean))
    rec.windows_high, rec.windows_low = int(np.sum(w.mean > high)), int(np.sum(w.mean < low))
    rec.p_high = binomial_excess_pvalue(rec.windows_high, rec.windows, cfg.alpha / 2)
    rec.p_low = binomial_excess_pvalue(rec.windows_low, rec.windows, cfg.alpha / 2)
    return ev


def decide_verdict(rec: SensorRecord, stream_alpha: float, cfg: AuditConfig) -> None:
    """The NIS verdict of an evaluated stream (:func:`.verdict.verdict` on its window counts).

    A stream is *overconfident* when significantly more windows than the band's alpha/2 lie above
    the band (p < stream_alpha) **and** its effect (median NIS over the median of chi2(dof)) is at
    least ``min_effect``; *underconfident* symmetrically below; otherwise *consistent*. An
    inconsistent verdict is also the stream's first diagnosis.
    """
    if rec.verdict != "not_evaluated" or rec.reason:
        return
    rec.verdict = verdict(rec.p_high, rec.p_low, rec.effect, stream_alpha, cfg.min_effect)
    if rec.verdict in ("overconfident", "underconfident"):
        rec.diagnoses.append(rec.verdict)
