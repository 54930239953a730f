"""Sample selection: which rows of a stream the statistics may use, and how they are split.

Everything that decides "this sample counts" lives here, so the checks, the NEES summary, the
timeline and the web page all use the audit's own selection instead of re-deriving it.
"""

from __future__ import annotations

import numpy as np

from parsers.model import FlightLog, InnovationStream

from ..stats.bias import median
from ..stats.consistency import dequantised_ratio, nis, worst_axis_to_chi2_1

from .config import AuditConfig

# Pseudo-measurements are assumptions, not sensors: their "innovation" is vehicle motion or a
# constraint, so a chi-square test of them says nothing about the filter's honesty.
PSEUDO_MEASUREMENTS = {
    "gravity": "pseudo-measurement (accelerometer assumed to read gravity): its innovation is vehicle "
               "acceleration, not sensor noise",
    "fake_pos": "pseudo-measurement (fake position while no aiding source is active)",
    "fake_hgt": "pseudo-measurement (fake height while no height source is active)",
}


def stream_nis(s: InnovationStream) -> tuple[np.ndarray, int]:
    """Per-sample NIS of a stream and its degrees of freedom, by how the log lets it be rebuilt.

    * ``per_axis`` (PX4): ``sum_i nu_i^2 / S_ii``, dof = dim.
    * ``exact`` (one axis, ArduPilot): ``gate^2 * r`` from the logged ratio, dof 1.
    * ``pooled`` (ArduPilot GNSS): the firmware logs r = sum nu^2 / (gate^2 sum S), so
      ``dim * gate^2 * r`` = sum nu_i^2 / mean(S); E = dim, its distribution approximately chi2(dim).
    * ``worst_axis`` (ArduPilot 3-axis mag): m = gate^2 * r = max_i nu_i^2/S_ii, mapped to an
      equivalent chi2(1) value (:func:`worst_axis_to_chi2_1`), dof 1.

    Where the firmware gates against another variance than it fuses with, the stream's
    ``ratio_variance_scale`` (S_test / S_fused per row) turns the ratio's NIS into the NIS against
    the fused S.  The ArduPilot kinds use the ratio, not nu^2/S: rows whose truncated ratio reads 0
    have no implied S but a known, tiny NIS, and dropping them would bias the test high.
    ``worst_axis`` is also PX4 ``estimator_status``'s maximum over axes (dim = the axes in the max).
    ``filtered`` (a low-pass filtered test ratio): no NIS can be rebuilt, NaN.
    """
    if s.nis_kind == "filtered":
        return np.full(s.n, np.nan), 1
    if s.nis_kind == "per_axis" or not s.gate:
        return nis(s.innovation, s.innovation_variance), s.dim
    r = s.test_ratio[:, 0] if s.test_ratio.ndim == 2 else s.test_ratio
    value = dequantised_ratio(r, s.ratio_quantum) * s.gate**2
    if s.ratio_variance_scale is not None:
        value = value * s.ratio_variance_scale
    if s.nis_kind == "exact":
        return value, 1
    if s.nis_kind == "pooled":
        return s.dim * value, s.dim
    return worst_axis_to_chi2_1(value, s.dim), 1


def segments(time_us: np.ndarray, in_air: list[tuple[int, int]], gap_factor: float) -> np.ndarray:
    """Segment id per sample: a new segment at each in-air phase and at each data gap."""
    if len(time_us) < 2:
        return np.zeros(len(time_us), dtype=int)
    dt = np.diff(time_us)
    med = median(dt) if len(dt) else 0
    new = np.concatenate([[False], dt > gap_factor * max(med, 1)])
    if in_air:
        starts = np.array([a for a, _ in in_air])
        phase = np.searchsorted(starts, time_us, side="right")
        new |= np.concatenate([[False], phase[1:] != phase[:-1]])
    return np.cumsum(new)


def air_samples(log: FlightLog, time_us: np.ndarray, include_ground: bool) -> np.ndarray:
    """Which samples the statistics may use: in air, or all of them with ``include_ground`` or
    when the in-air state is unknown (said in a LOG003 finding)."""
    if include_ground or log.in_air_source.startswith("unknown"):
        return np.ones(len(time_us), bool)
    return log.in_air_mask(time_us)


def window_length(n: int, cfg: AuditConfig) -> int:
    """Samples per window: the target if there is room for 5 windows, else n/5, floored."""
    if n >= 5 * cfg.target_window:
        return cfg.target_window
    return max(cfg.min_window, n // 5)


def interp_columns(t_ref: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x`` (rows at ``t_ref``) linearly interpolated at ``t``, column by column; NaN outside."""
    x = np.asarray(x, float).reshape(len(t_ref), -1)
    return np.column_stack([np.interp(t, t_ref, x[:, j], left=np.nan, right=np.nan) for j in range(x.shape[1])])
