"""Data-quality checks (LOG0xx): what the log cannot tell, said out loud."""

from __future__ import annotations

from .base import Check, register
from .thresholds import MAX_DECIMATED_HZ


@register
class NothingEvaluated(Check):
    """What it detects
    ----------------
    No innovation stream of the log could be evaluated: no estimator innovations are logged, no
    innovation variance is logged or rebuildable, or the vehicle never flew.

    Why it matters
    --------------
    "Nothing found" must never read as "healthy". The report says why nothing was evaluated.

    Example
    -------
    A bench log with the vehicle on the ground the whole time.

    Fix
    ---
    Log the estimator topics (PX4: ``EKF2_LOG_VERBOSE`` = 1, ``SDLOG_PROFILE``; ArduPilot:
    ``EK3_LOG_LEVEL`` = 0, ``LOG_BITMASK``), or pass ``--include-ground`` for bench logs.
    """

    code = "LOG001"
    name = "nothing-evaluated"
    scope = "log"

    def run(self, ctx):
        if any(ev.evaluated for ev in ctx.evaluations):
            return []
        if not ctx.evaluations:
            why = "; ".join(w for w in ctx.log.warnings if "innovation" in w) or "no innovation streams"
        else:
            # reasons of real sensors first: "gravity is a pseudo-measurement" explains nothing; then
            # in stream order (dict, not set: the message must not depend on string hashing)
            reasons = sorted(dict.fromkeys(ev.record.reason for ev in ctx.evaluations if ev.record.reason),
                             key=lambda x: x.startswith("pseudo-measurement"))
            why = "; ".join(reasons[:3])
        return [self.finding("warn", f"no sensor could be evaluated: {why}")]


@register
class ParserWarnings(Check):
    """What it detects
    ----------------
    The parser met something in the log that limits what can be concluded: file corruption,
    in-flight parameter changes, streams that could not be rebuilt.

    Why it matters
    --------------
    A statistic over half a log, or with the wrong gate, is still a number; the reader must know
    what it rests on.

    Example
    -------
    "pyulog reports file corruption; data after corrupted sections may be missing".

    Fix
    ---
    None in the filter; re-fetch the log or re-run with a complete one.
    """

    code = "LOG002"
    name = "parser-warning"
    scope = "log"

    def run(self, ctx):
        return [self.finding("info", w) for w in ctx.log.warnings]


@register
class InAirUnknown(Check):
    """What it detects
    ----------------
    The log carries no landed/in-air state, so ground time could not be removed and the whole
    log was evaluated.

    Why it matters
    --------------
    On the ground, innovations are dominated by alignment transients and a stationary vehicle;
    their statistics differ from flight.

    Example
    -------
    A log without ``vehicle_land_detected``, ``estimator_status_flags`` or arming events.

    Fix
    ---
    Log ``vehicle_land_detected`` (PX4) or keep arming events (ArduPilot ``EV``).
    """

    code = "LOG003"
    name = "in-air-unknown"
    scope = "log"

    def run(self, ctx):
        if not ctx.log.in_air_source.startswith("unknown") or ctx.config.include_ground:
            return []
        return [self.finding("info", f"in-air state unknown ({ctx.log.in_air_source}); the whole log was "
                                     "evaluated, ground time included")]


@register
class DecimatedLogging(Check):
    """What it detects
    ----------------
    A stream was logged at a low rate (under ${MAX_DECIMATED_HZ} Hz), e.g. PX4's default 2 Hz for every
    ``estimator*`` topic on hardware, so only every few fusions are visible.

    Why it matters
    --------------
    NIS means stay valid on a subsample, but windows span tens of seconds, brief rejections are
    missed and no effect faster than the logging interval (delays below ~0.5 s, lag-1
    correlation of consecutive fusions) can be seen.

    Example
    -------
    ``estimator_aid_src_gnss_pos`` at 2.0 Hz while GNSS fuses at 5-10 Hz.

    Fix
    ---
    For tuning flights log the estimator topics at full rate: PX4 ``SDLOG_PROFILE`` bit 1
    (estimator replay) or an SD-card ``etc/logging/logger_topics.txt`` line such as
    ``estimator_aid_src_gnss_pos 0``; ArduPilot ``LOG_BITMASK`` with ATTITUDE_FAST.
    """

    code = "LOG004"
    name = "decimated-logging"
    scope = "log"

    def run(self, ctx):
        slow = [ev.record for ev in ctx.evaluations
                if ev.record.rate_hz is not None and ev.record.rate_hz < MAX_DECIMATED_HZ and ev.record.samples]
        if not slow:
            return []
        names = ", ".join(f"{r.sensor}@{r.rate_hz:.1f} Hz" for r in slow[:6])
        return [self.finding("info", f"estimator streams logged at low rate ({names}): windows are long, "
                                     "brief rejections and effects faster than the logging interval are not "
                                     "visible")]
