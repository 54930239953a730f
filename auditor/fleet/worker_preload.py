"""What the local cluster's fork server loads once, before it forks each worker process.

Imported only in that server (see :func:`.run.start_fork_server`), a fresh single-threaded Python
process started at the beginning of a run: it caps the math libraries' thread pools (the caps must be
in the environment before numpy loads them, and the nanny's ``pre-spawn-environ`` does not reach a
process forked from the server), leaves Ctrl-C to the client, then imports distributed and
everything an audit needs, so a worker forked from it starts with its imports done. A failure here
only costs that head start: the server must live, and a worker imports what it lacks itself.
"""

import os
import signal

# Ctrl-C in a terminal reaches the whole process group: the client stops the cluster and says so in
# one line, and a worker that took it too would print a traceback of its own (the server hands its
# forks the handlers it had before it started serving: these); first, so the imports below are covered
signal.signal(signal.SIGINT, signal.SIG_IGN)

from .run import WORKER_THREAD_CAPS

for _name, _value in WORKER_THREAD_CAPS.items():
    os.environ[_name] = str(_value)

try:
    import distributed  # noqa: F401

    from .task import warm_up

    warm_up()
except Exception:  # noqa: BLE001, S110 - the fork server only ignores ImportError, and must not die
    pass
