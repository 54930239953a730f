"""The rows the statistics use, as evidence: the used rows, their outliers, the rows outside bursts.

``rows``: the evaluated rows of a stream (in air, finite NIS) as arrays. ``outliers``: used rows
whose NIS no consistent sample reaches. ``rows_outside_bursts``: ``rows`` without the outlier
bursts (and 1 s either side); whiteness, bias and drift are computed on it, so one glitch burst
(reported by EKF402) can make a stream neither non-white nor biased.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from parsers.intervals import runs

from ..stats import distributions as dist
from ..stats.whiteness import normalised_innovations
from .base import evidence
from .thresholds import BURST_MERGE_S, FAMILIES, MAX_GLITCH_FRACTION


class Rows(NamedTuple):
    """Arrays of a stream's rows: time (s), innovation, variance, nu/sqrt(S), segment id."""

    t: np.ndarray
    nu: np.ndarray
    S: np.ndarray
    y: np.ndarray
    seg: np.ndarray


@evidence("rows")
def used_rows(ctx) -> Rows:
    """The used rows of the stream (in air, finite NIS) as :class:`Rows`."""
    ev, s = ctx.evaluation, ctx.stream
    m = ev.mask
    nu = s.innovation[m]
    S = s.innovation_variance[m]
    return Rows(s.time_us[m] * 1e-6, nu, S, normalised_innovations(nu, S), ev.segment)


@evidence("outliers")
def outliers(ctx) -> np.ndarray:
    """Used rows whose NIS no consistent sample reaches: chi2 quantile 1 - alpha/(families * N).

    Bonferroni over the samples: a consistent stream has no such sample with probability
    1 - stream_alpha / FAMILIES. These are the glitch samples (EKF402).
    """
    ev = ctx.evaluation
    n = len(ev.nis)
    return ev.nis > dist.chi2_isf(ctx.stream_alpha / FAMILIES / max(n, 1), ctx.record.dof)


@evidence("rows_outside_bursts", needs=("rows", "outliers"))
def rows_outside_bursts(ctx) -> Rows:
    """``rows`` without outlier bursts (plus 1 s either side), each gap starting a new segment."""
    r = ctx.evidence("rows")
    out = ctx.evidence("outliers")
    if not out.any() or out.mean() > MAX_GLITCH_FRACTION:
        return r     # none, or so many that they are the stream, not glitches
    t = r.t
    drop = np.zeros(len(t), bool)
    for a, b in runs(out, t, BURST_MERGE_S, split_at_gaps=True):
        drop |= (t >= t[a] - BURST_MERGE_S) & (t <= t[b] + BURST_MERGE_S)
    keep = ~drop
    seg2 = np.cumsum(np.concatenate([[0], (np.diff(r.seg) != 0) | (np.diff(drop.astype(int)) != 0)]))
    return Rows(t[keep], r.nu[keep], r.S[keep], r.y[keep], seg2[keep])
