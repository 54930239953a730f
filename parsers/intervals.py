"""Flag runs -> index runs and time intervals: the one place that turns a boolean series into spans.

Used by the parsers (in-air spans from landed flags or motion, armed spans from events) and by the
checks (bursts of rejected fixes, glitch bursts).  Two questions, two functions:

* :func:`runs` -- which samples belong together: ``[(first, last)]`` inclusive index pairs of the
  runs of True, optionally merged across short false stretches and split at long time gaps;
* :func:`time_intervals` -- the same runs as ``[(t_start, t_end)]``, either from the first to the
  last true sample, or (``end`` given) up to the sample where the flag turns false, as for a
  state that holds until the next message says otherwise.
"""

from __future__ import annotations

import numpy as np

__all__ = ["runs", "time_intervals"]


def runs(flag, t=None, max_gap=None, *, split_at_gaps: bool = False) -> list[tuple[int, int]]:
    """Inclusive index runs ``[(first, last)]`` of True in ``flag``.

    Without ``max_gap``: the runs of consecutive True samples.  With ``t`` and ``max_gap`` (same
    unit as ``t``): runs separated by false samples are merged when the time from the last true
    sample of one to the first of the next is at most ``max_gap``; with ``split_at_gaps`` a run
    is also split where two consecutive true samples are more than ``max_gap`` apart (so a data
    gap inside a burst starts a new burst).
    """
    idx = np.flatnonzero(np.asarray(flag, dtype=bool))
    if not len(idx):
        return []
    brk = np.diff(idx) > 1
    if max_gap is not None:
        far = np.diff(np.asarray(t)[idx]) > max_gap
        brk = far if split_at_gaps else brk & far
    cut = np.flatnonzero(brk)
    firsts = np.concatenate([idx[:1], idx[cut + 1]])
    lasts = np.concatenate([idx[cut], idx[-1:]])
    return [(int(a), int(b)) for a, b in zip(firsts.tolist(), lasts.tolist())]


def time_intervals(t, flag, *, end=None, max_gap=None, min_duration=None) -> list[tuple[int, int]]:
    """``[(t_start, t_end)]`` of the runs of True in ``flag`` sampled at times ``t`` (integers).

    ``end`` None: each interval spans its first to its last true sample.  ``end`` given: the flag
    is a state that holds until the next sample, so an interval ends at the first false sample
    after it, or at ``end`` when the flag is still true at the last sample.  ``max_gap`` merges
    runs as in :func:`runs` (gap at most ``max_gap``); with ``min_duration`` intervals shorter than
    it are dropped.
    """
    t = np.asarray(t)
    if not len(t):
        return []
    out = []
    for a, b in runs(flag, t, max_gap):
        if end is None:
            stop = int(t[b])
        else:
            stop = int(t[b + 1]) if b + 1 < len(t) else int(end)
        if min_duration is None or stop - int(t[a]) >= min_duration:
            out.append((int(t[a]), stop))
    return out
