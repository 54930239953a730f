"""Fault injection for the fleet tests: the real audit, except for the log names given, where the
worker process really crashes (SIGKILL to itself), hangs, or allocates memory until its nanny
kills it. Importable by the Dask workers (they get the test process's sys.path)."""

from __future__ import annotations

import os
import signal
import time

from auditor.fleet.task import audit_one


def faulty_audit(path, vehicle_from="auto", config=None, report=False, *, crash=(), hang=(), hog=(), pause=(),
                 marker_dir=None):
    name = os.path.basename(path)
    if marker_dir and name in pause:      # say which process runs it, then give the test time to kill it
        with open(os.path.join(marker_dir, f"{name}.{os.getpid()}"), "w") as fh:
            fh.write(str(os.getpid()))
        time.sleep(2.0)
    if name in crash:
        os.kill(os.getpid(), signal.SIGKILL)
    if name in hang:
        time.sleep(3600)
    if name in hog:
        blocks = []
        for _ in range(80):               # up to 8 GB in 100 MB steps: the nanny stops it long before
            blocks.append(bytearray(100 << 20))
            time.sleep(0.05)
    return audit_one(path, vehicle_from, config, report)
