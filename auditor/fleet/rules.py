"""Fleet rules: findings that only a fleet can give (code family ``FLTxxx``).

They compare a flight with its siblings (same airframe, same sensor: ``FLT1xx``) or a vehicle
with its own past (trend over its flights in time order: ``FLT2xx``). Like the checks, each rule
is documented in sections; ``docs/fleet-rules.md`` is generated from these docstrings
(``python -m auditor.fleet.rules``) and a test keeps it in sync; ``ekf-audit explain FLT101``
prints one.
"""

from __future__ import annotations

import inspect

#: robust z (modified z-score, Iglewicz & Hoaglin) beyond which a flight is an outlier
OUTLIER_Z = 3.5
#: ... and the least departure from the median that matters (the audit's own effect threshold, and
#: the smallest delay the delay check reports)
OUTLIER_MIN_RATIO = 1.5
OUTLIER_MIN_DELAY_S = 0.040
#: fewest flights in an airframe x sensor group for a baseline, fewest flights of a vehicle for a trend
MIN_BASELINE_FLIGHTS = 5
MIN_TREND_FLIGHTS = 6
#: false-discovery rate of the trend tests (Benjamini-Hochberg over every vehicle x sensor x metric)
TREND_FDR = 0.05


class FleetRule:
    code = ""
    name = ""


class NisOutlier(FleetRule):
    """
    **What it detects.** A flight whose NIS effect (median NIS over the median of chi2(dof), the
    factor by which S is too small) for one sensor lies far outside the fleet's distribution for
    the same airframe and sensor: the robust z = (ln effect - median) / (1.4826 MAD) of ln effect
    exceeds 3.5 in size, and the effect differs from the fleet median by at least 1.5x. The
    baseline needs 5 flights of that airframe with the sensor evaluated (primary EKF instance).

    **Why it matters.** A single flight can look acceptable on its own (a moderate effect inside
    what the audit tolerates) while being clearly unlike every sibling: a sensor that is about to
    fail, a mounting change, a parameter set that differs from the fleet's.

    **Example.** `gnss_vel effect 4.10 is an outlier among 24 quadrotor (SYS_AUTOSTART 4001)
    flights (fleet median 1.04, robust z +7.9 > 3.5)`.

    **Fix.** Compare the flight's parameters and hardware with a typical sibling (`ekf-audit fleet
    query DIR "SELECT ..."`), then follow the flight's own findings for the sensor.
    """

    code, name = "FLT101", "fleet-nis-outlier"


class DelayOutlier(FleetRule):
    """
    **What it detects.** A flight whose estimated sensor delay (the delay check's estimate,
    `motion.delay_s`) lies outside the fleet's distribution for the same airframe and sensor:
    robust z above 3.5 in size and at least 40 ms from the fleet median (5 flights needed).

    **Why it matters.** Delays are a property of the hardware and driver: one vehicle whose GNSS
    arrives later than its siblings' has a different receiver, firmware or wiring, and its delay
    parameter needs its own value.

    **Example.** `gnss_vel delay +210 ms is an outlier among 12 copter flights (fleet median +10 ms,
    robust z +6.0 > 3.5)`.

    **Fix.** Set the sensor's delay parameter on that vehicle (the flight's EKF501 finding gives
    the value), or find the hardware difference.
    """

    code, name = "FLT102", "fleet-delay-outlier"


class NisTrend(FleetRule):
    """
    **What it detects.** A vehicle whose NIS effect for one sensor changes monotonically over its
    flights in time order (UTC start from the GPS clock; the file path where the log has none):
    Mann-Kendall test (Kendall's tau of ln effect against flight order, `auditor.stats.trend`),
    with the slope from Theil-Sen. At least 6 flights; the p-values of
    every vehicle x sensor x metric are controlled together with Benjamini-Hochberg at a 5 %
    false-discovery rate. The finding is attached to the vehicle's latest flight; it is a
    warning when the effect moves away from 1 (getting worse), information when it moves towards 1.

    **Why it matters.** A slowly degrading sensor (a failing GNSS antenna, growing vibration, a
    drifting calibration) passes every single-flight check until it fails; the trend shows it
    flights earlier.

    **Example.** `gnss_vel effect rising over the last 8 flights (Mann-Kendall tau +0.93,
    p = 0.0004, BH-adjusted 0.005 over 16 tests; Theil-Sen x1.22 per flight, 1.1 -> 3.9)`.

    **Fix.** Inspect the sensor's hardware on that vehicle before the effect reaches the gate;
    the flights' own findings name the parameter if it is a tuning matter.
    """

    code, name = "FLT201", "fleet-nis-trend"


class DelayTrend(FleetRule):
    """
    **What it detects.** A vehicle whose estimated delay for one sensor changes monotonically
    over its flights (same test, order and false-discovery control as FLT201, on the delay in
    seconds).

    **Why it matters.** A growing delay points at a link or driver getting slower (a loaded
    companion computer, a failing cable, a firmware change).

    **Example.** `gnss_vel delay rising over the last 10 flights (Mann-Kendall tau +0.82,
    p = 0.001, BH-adjusted 0.02 over 16 tests; Theil-Sen +12 ms per flight)`.

    **Fix.** Find what changed on the vehicle; then set the delay parameter from the latest
    flight's EKF501 finding.
    """

    code, name = "FLT202", "fleet-delay-trend"


RULES = {r.code: r for r in (NisOutlier, DelayOutlier, NisTrend, DelayTrend)}


def rules_markdown() -> str:
    lines = ["# Fleet rules", "", "Generated from the docstrings in `auditor/fleet/rules.py` by "
             "`python -m auditor.fleet.rules`; do not edit by hand.", "",
             "Findings of the fleet run (`ekf-audit fleet`), in the `findings` table with "
             "`origin = 'fleet'` and the flight they concern.", "", "| code | name |", "|---|---|"]
    for code, r in RULES.items():
        lines.append(f"| [{code}](#{code.lower()}-{r.name}) | `{r.name}` |")
    for code, r in RULES.items():
        lines += ["", f"## {code} {r.name}", "", inspect.cleandoc(r.__doc__ or "").strip()]
    return "\n".join(lines) + "\n"


def explain(code: str) -> str | None:
    r = RULES.get(code.upper()) or next((r for r in RULES.values() if r.name == code), None)
    return None if r is None else f"{r.code} {r.name}\n\n" + inspect.cleandoc(r.__doc__ or "")


if __name__ == "__main__":  # pragma: no cover
    print(rules_markdown(), end="")
