"""Rebuild the simulated logs in this folder: ``python sample_logs/regenerate.py`` from the repo root.

Each line of ``SAMPLES`` is exactly ``ekf-audit simulate <args>``; the seed makes the output
byte-for-byte reproducible.
"""

from __future__ import annotations

import os
import shlex
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

SAMPLES = [
    "--scenario healthy --format ulog --rate 2hz --duration 120 --seed 1 sim_healthy.ulg",
    "--scenario overconfident --sensor gnss --factor 3 --format ulog --rate 2hz --duration 120 --seed 2 "
    "sim_overconfident_gnss.ulg",
    "--scenario gnss_delay --delay 0.18 --format ulog --rate 2hz --duration 120 --seed 3 sim_gnss_delay.ulg",
    "--scenario glitches --glitch-rate 1.5 --glitch-jump 20 --format ulog --rate 2hz --duration 120 --seed 4 "
    "sim_glitches.ulg",
    "--scenario healthy --format dataflash --duration 180 --seed 1 sim_healthy.bin",
    "--scenario overconfident --sensor gnss --factor 3 --format dataflash --duration 180 --seed 2 "
    "sim_overconfident_gnss.bin",
    "--scenario gnss_delay --delay 0.18 --format dataflash --duration 180 --seed 3 sim_gnss_delay.bin",
    "--scenario glitches --glitch-rate 1.5 --glitch-jump 20 --format dataflash --duration 180 --seed 4 "
    "sim_glitches.bin",
]


def main() -> int:
    from auditor.cli import main as cli
    os.chdir(HERE)
    for line in SAMPLES:
        rc = cli(["simulate", *shlex.split(line)])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
