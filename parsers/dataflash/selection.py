"""ArduPilot lane selection: the primary core over time and each core's error score.

EKF3/EKF2 run one core ("lane") per IMU; the primary is the core the vehicle flies on, logged
as XKF4/NKF4 ``PI`` on every core's rows.  The firmware switches lanes when another core's error
score (XKF3 ``ErSc``: max(0.5 (velTR + posTR), hgtTR), test ratios not square roots) is lower by
``EK3_ERR_THRESH``; the score of each core is held onto the selection's time base as evidence.
"""

from __future__ import annotations

import numpy as np

from ..model import SelectionHistory, hold_onto


def primary_rows(cores: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(time us, primary core) of every core's XKF4.PI rows in time order, negative PI dropped
    (None when no core logs PI)."""
    rows = [(t["4"]["TimeUS"].astype(np.int64), t["4"]["PI"].astype(np.int64))
            for t in cores.values() if "4" in t and "PI" in t["4"]]
    if not rows:
        return None
    tt = np.concatenate([r[0] for r in rows])
    pi = np.concatenate([r[1] for r in rows])
    order = np.argsort(tt, kind="stable")
    tt, pi = tt[order], pi[order]
    ok = pi >= 0
    return tt[ok], pi[ok]


def dataflash_selection(cores: dict, family: str) -> SelectionHistory | None:
    """The primary core from every core's XKF4.PI rows, with XKF3.ErSc per core (None: no PI)."""
    rows = primary_rows(cores)
    if rows is None or not len(rows[0]):
        return None
    tt, pi = rows
    score = None
    n_cores = max(cores) + 1 if cores else 0
    if any("3" in t and "ErSc" in t["3"] for t in cores.values()):
        score = np.full((len(tt), n_cores), np.nan)
        for core, t in cores.items():
            x3 = t.get("3")
            if x3 is not None and "ErSc" in x3 and len(x3):
                score[:, core] = hold_onto(x3["TimeUS"].astype(np.int64), x3["ErSc"].astype(float), tt, 2_000_000)
    return SelectionHistory(time_us=tt, primary=pi.astype(int), source=f"{family}4.PI", error_score=score,
                            instances_available=len(cores))
