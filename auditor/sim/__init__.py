"""Fault-injection flight simulator writing real-format PX4 ULog and ArduPilot DataFlash logs.

``simulate(scenario, out_path, fmt="ulog", rate="full", duration=300, seed=0, **knobs) -> label``;
``SCENARIOS`` lists the scenarios and their knobs.  Pipeline: ``truth`` (trajectory and sensors) ->
``ekf`` (a real EKF with chi-square gating) -> ``ulog_writer`` / ``dataflash_writer``.
"""

from .scenarios import SCENARIOS, SIM_SENSORS  # noqa: F401

_RUN_NAMES = ("FORMATS", "RATES", "SimResult", "label", "run_scenario", "simulate", "truth_path", "write_log")


def __getattr__(name):
    # the simulator (EKF, writers) is imported on first use: `ekf-audit check` registers the
    # `simulate` subcommand but never runs it
    if name in _RUN_NAMES:
        from . import run
        return getattr(run, name)
    raise AttributeError(f"module 'auditor.sim' has no attribute {name!r}")
