"""NEES against ground truth: per state group, the normalised estimation error of the filter.

Computed once per audit (the ``nees`` evidence of :mod:`.context`): EKF601 reads it, and the
report's top-level ``nees`` block is it. ``ekf-audit nees`` (Monte-Carlo over runs) uses
:func:`nees_series`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from parsers.model import FlightLog

from ..stats.bias import effective_sample_size, median
from ..stats.consistency import chi2_band, nees, window_bands, windowed_means
from ..stats import distributions as dist

from .config import AuditConfig
from .selection import air_samples, interp_columns, stream_nis
from .verdict import verdict

#: state group -> (estimate attribute, variance attribute, the sensor measuring those states)
NEES_GROUPS = {"position": ("position_ned", "position_var", "gnss_pos"),
               "velocity": ("velocity_ned", "velocity_var", "gnss_vel")}


class NeesSeries(NamedTuple):
    """The NEES of one state group of one EKF instance against truth, per state sample."""

    time_s: np.ndarray
    nees: np.ndarray
    dim: int            # states with a logged variance (of 3)
    note: str           # what the covariance is and the truth-frame offset removed
    instance: int


def nees_series(log: FlightLog, instance: int | None = None, in_air_only: bool = True) -> dict[str, NeesSeries]:
    """Per state group (``position``, ``velocity``): the :class:`NeesSeries` of one instance.

    Only the covariance diagonal is logged, so this is sum_i e_i^2 / P_ii (cross terms ignored).
    Axes with no finite variance are left out (ArduPilot logs XKV1 for the primary core only).
    """
    if log.truth is None or not log.states:
        return {}
    if in_air_only and not log.in_air and not log.in_air_source.startswith("unknown"):
        return {}      # the vehicle never flew: like the NIS, not evaluated (bench logs: include ground)
    inst = instance if instance is not None else (log.primary[0][1] if log.primary else min(log.states))
    st = log.states.get(inst) or log.states[min(log.states)]
    tr = log.truth
    t = st.time_us
    covered = (t >= tr.time_us[0]) & (t <= tr.time_us[-1])
    keep = log.in_air_mask(t) if (in_air_only and log.in_air) else np.ones(len(t), bool)
    keep &= covered
    out = {}
    for group, (est_name, var_name, _) in NEES_GROUPS.items():
        est = getattr(st, est_name)[keep]
        var = getattr(st, var_name)[keep]
        truth = interp_columns(tr.time_us * 1e-6, getattr(tr, est_name), t[keep] * 1e-6)
        err = est - truth
        note = st.covariance_note
        if group == "position":
            # the truth frame's origin is not the EKF's (PX4 groundtruth: simulator origin; the EKF
            # height datum is the baro reading at start): remove a constant offset per axis, the
            # median in-air error (this absorbs a constant estimation error too: slightly optimistic)
            offset = np.array([median(c[np.isfinite(c)]) for c in np.asarray(err).T])
            offset = np.nan_to_num(offset)
            err = err - offset
            note = f"{note}; truth-frame offset {np.round(offset, 2).tolist()} m removed (median error in the air)"
        axes = [j for j in range(3) if np.isfinite(var[:, j]).mean() > 0.5 and np.isfinite(err[:, j]).mean() > 0.5]
        if not axes:
            continue
        e, v = err[:, axes], var[:, axes]
        ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(v) & (v > 0), axis=1)
        if ok.sum() < 10:
            continue
        out[group] = NeesSeries(t[keep][ok] * 1e-6, nees(e[ok], v[ok]), len(axes), note, inst)
    return out


def nees_summary(log: FlightLog, config: AuditConfig | None = None) -> dict | None:
    """The report's top-level ``nees`` block: time-averaged NEES per state group against truth.

    ``{"instance", "truth", "covariance", "groups": {group: {dim, samples, nees_mean, nees_ratio,
    band, windows, windows_high, windows_low, p_high, verdict, nis_ratio}}}``; None without truth.
    The windows are 1 s of state samples or longer; the band is the chi-square time-average band.
    The verdict is :func:`.verdict.verdict` on the mean NEES / dim, at the per-flight alpha split
    over the groups.
    """
    config = config or AuditConfig()
    series = nees_series(log, in_air_only=not config.include_ground)
    if not series:
        return None
    out = {"truth": log.truth.source, "frame": log.truth.frame_note, "groups": {}}
    for group, (t, e, dim, note, inst) in series.items():
        out["instance"] = inst
        out.setdefault("covariance", {})[group] = note
        rate = 1.0 / median(np.diff(t)) if len(t) > 1 else 1.0
        # NEES samples at the state rate are correlated over seconds: the significance of the mean
        # uses the effective sample size of the NEES series, and the windows (reported for the
        # timeline) are one correlation time long, at least 1 s
        seg = np.cumsum(np.concatenate([[0], np.diff(t) > 2.0]))
        n_eff, _ = effective_sample_size(e, seg, max_lag=int(min(len(e) // 4, 20 * rate)))
        window = int(max(round(rate), round(len(e) / max(n_eff, 1.0))))
        w = windowed_means(e, window, seg)
        band = chi2_band(window, dim, config.alpha)
        wlo, whi = window_bands(w.size, dim, config.alpha)
        mean = float(np.mean(e))
        ratio = mean / dim
        # N_eff independent NEES values average to chi2(N_eff dim) / N_eff under consistency
        ne = max(float(n_eff), 1.0)
        p_high = float(dist.chi2_sf(ne * mean, ne * dim))
        p_low = float(dist.chi2_cdf(ne * mean, ne * dim))
        group_verdict = verdict(p_high, p_low, ratio, config.family_alpha / 2 / len(series), config.min_effect)
        sensor = NEES_GROUPS[group][2]
        nis_ratio = None
        s = log.stream(sensor, inst)
        if s is not None:
            air = air_samples(log, s.time_us, config.include_ground)
            v, dof = stream_nis(s)
            v = v[air][np.isfinite(v[air])]
            nis_ratio = round(float(np.mean(v) / dof), 4) if len(v) else None
        out["groups"][group] = {"dim": dim, "samples": int(len(e)), "nees_mean": round(mean, 4),
                                "nees_ratio": round(ratio, 4), "nees_median_ratio": round(float(median(e) / dim), 4),
                                "n_eff": round(float(n_eff), 1),
                                "band": [round(band.low, 4), round(band.high, 4)], "window": window,
                                "windows": len(w.mean), "windows_high": int(np.sum(w.mean > whi)),
                                "windows_low": int(np.sum(w.mean < wlo)), "p_high": p_high,
                                "p_low": p_low, "verdict": group_verdict, "nis_sensor": sensor, "nis_ratio": nis_ratio}
    return out
