"""The verdict rule, in one place: significance AND effect size.

Used for the NIS verdict of every stream and for the NEES verdict of every state group, so the
two can never disagree on what "overconfident" means.
"""

from __future__ import annotations


def verdict(p_high: float, p_low: float, effect: float, alpha: float, min_effect: float) -> str:
    """``overconfident`` when the excess above the band is significant (``p_high < alpha``) and
    ``effect >= min_effect``; ``underconfident`` symmetrically (``p_low < alpha``, ``effect <=
    1 / min_effect``); else ``consistent``.

    >>> verdict(1e-5, 1.0, 2.0, 0.01, 1.5), verdict(1e-5, 1.0, 1.2, 0.01, 1.5), verdict(1.0, 1e-5, 0.5, 0.01, 1.5)
    ('overconfident', 'consistent', 'underconfident')
    """
    if p_high < alpha and effect >= min_effect:
        return "overconfident"
    if p_low < alpha and effect <= 1 / min_effect:
        return "underconfident"
    return "consistent"


def within_effect(effect: float, min_effect: float) -> bool:
    """True when ``effect`` is too small for a verdict either way: ``1/min_effect <= effect <= min_effect``."""
    return 1 / min_effect <= effect <= min_effect
