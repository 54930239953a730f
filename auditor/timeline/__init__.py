"""Rerun timelines of an audited flight: innovations, σ bands, NIS, test ratios, rejections.

Public API (rerun is imported lazily, inside these functions):

* :func:`build_recording` — a buffered ``rerun.RecordingStream`` holding the whole flight and a
  blueprint; attach any sink (``save``, ``connect_grpc``, ``memory_recording``) afterwards.
* :func:`write_rrd` — the same written headlessly to an ``.rrd`` file.
* :func:`view` — the native viewer, or rerun's web viewer on localhost (``web=True``).

Entity tree (time on the ``time`` timeline: the log's ``time_us`` as a duration)::

    /ekf<i>/<sensor>/innovation/<axis>      innovation, one scalar per sample
    /ekf<i>/<sensor>/sigma/<axis>           +√S, −√S, +gate·√S, −gate·√S
    /ekf<i>/<sensor>/nis/sample             NIS per sample (auditor.engine.stream_nis, as the audit)
    /ekf<i>/<sensor>/nis/window_mean        mean NIS of each of the audit's windows (StreamEvaluation)
    /ekf<i>/<sensor>/nis/band               χ² band for that mean (low, high) and E[NIS] = k
    /ekf<i>/<sensor>/test_ratio/<axis|max|pooled>   the autopilot's squared test ratio
    /ekf<i>/<sensor>/test_ratio/gate        the gate line at 1
    /ekf<i>/<sensor>/rejected               crosses at rejected samples (y = test ratio) + TextLog label
    /motion/{speed,horizontal_speed,vertical_speed,turn_rate,angular_rate_norm}
    /phases/in_air, /phases/primary         state lanes;  /phases/events  TextLog of log events
    /findings/ekf<i>/<sensor>, /findings/log   report findings as TextLog (INFO/WARN/ERROR)
    /report/summary                         markdown summary of the report
"""

from __future__ import annotations

import importlib

# Lazy re-exports: ``import auditor.timeline.command`` (done by the CLI at start-up) must not pull
# in numpy/scipy/rerun.
_EXPORTS = {
    "TIMELINE": "paths", "is_flagged": "paths", "stream_path": "paths",
    "TimelineError": "recording", "build_recording": "recording", "record": "recording",
    "ViewResult": "viewer", "default_rrd_path": "viewer", "view": "viewer", "write_rrd": "viewer",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
