"""The audit's knobs."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class AuditConfig:
    """Knobs of the audit; defaults are what the tests and the accuracy benchmark use."""

    alpha: float = 0.05            # two-sided false-alarm probability of each window's band
    family_alpha: float = 0.01     # per-flight false-alarm probability of a consistency verdict
    target_window: int = 50        # samples per window when the stream is long enough
    min_window: int = 10           # floor on samples per window (low-rate logging)
    min_windows: int = 3           # fewer windows than this: not evaluated
    min_samples: int = 30          # fewer in-air samples than this: not evaluated
    min_effect: float = 1.5        # effect (median NIS / median of chi2(dof)) beyond which a significant
                                   # excess is a verdict; 1 / min_effect on the underconfident side
    include_ground: bool = False   # evaluate on-ground samples too (bench tests)
    gap_factor: float = 10.0       # a gap > gap_factor x median spacing starts a new segment
