"""parsers.intervals: flag runs and time intervals, against hand-worked series."""

from __future__ import annotations

import numpy as np

from parsers.intervals import runs, time_intervals

T = np.array([0, 10, 20, 30, 40, 50, 60, 100, 110, 120])
F = np.array([0, 1, 1, 0, 1, 0, 0, 1, 1, 0], bool)


def test_runs_of_consecutive_true():
    assert runs(F) == [(1, 2), (4, 4), (7, 8)]
    assert runs(np.zeros(4, bool)) == []
    assert runs(np.ones(3, bool)) == [(0, 2)]


def test_runs_merged_across_short_false_stretches():
    # gap 2 -> 4 is 40 - 20 = 20, gap 4 -> 7 is 100 - 40 = 60
    assert runs(F, T, 20) == [(1, 4), (7, 8)]
    assert runs(F, T, 19) == [(1, 2), (4, 4), (7, 8)]
    assert runs(F, T, 60) == [(1, 8)]


def test_runs_split_at_time_gaps():
    flag = np.array([1, 1, 1, 0, 1], bool)
    t = np.array([0.0, 0.5, 5.0, 5.5, 6.0])
    # 5.0 -> 6.0 across the false sample is 1.0 <= 1.0: merged; 0.5 -> 5.0 inside the run is 4.5
    assert runs(flag, t, 1.0) == [(0, 4)]
    assert runs(flag, t, 1.0, split_at_gaps=True) == [(0, 1), (2, 4)]
    assert runs(flag, t, 0.9, split_at_gaps=True) == [(0, 1), (2, 2), (4, 4)]


def test_time_intervals_first_to_last_true():
    assert time_intervals(T, F) == [(10, 20), (40, 40), (100, 110)]
    assert time_intervals(T, F, min_duration=5) == [(10, 20), (100, 110)]
    assert time_intervals(T, F, max_gap=20) == [(10, 40), (100, 110)]


def test_time_intervals_to_the_edge():
    # a state holds until the next sample: each interval ends where the flag turns false
    assert time_intervals(T, F, end=999) == [(10, 30), (40, 50), (100, 120)]
    assert time_intervals(T, np.r_[F[:-1], True], end=999) == [(10, 30), (40, 50), (100, 999)]
    assert time_intervals([], [], end=5) == []
