"""Fault-injection flight simulator writing real-format PX4 ULog and ArduPilot DataFlash logs.

``simulate(scenario, out_path, fmt="ulog", rate="full", duration=300, seed=0, **knobs) -> label``;
``SCENARIOS`` lists the scenarios and their knobs.  Pipeline: ``truth`` (trajectory and sensors) ->
``ekf`` (a real EKF with chi-square gating) -> ``ulog_writer`` / ``dataflash_writer``.
"""

from .run import FORMATS, RATES, SimResult, label, run_scenario, simulate, truth_path, write_log  # noqa: F401
from .scenarios import SCENARIOS, SIM_SENSORS  # noqa: F401
