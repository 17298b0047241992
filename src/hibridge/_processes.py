"""Worker processes (the protocol's fold pool, the tuner's study workers)."""

from __future__ import annotations

import os
import signal
from collections.abc import Sequence
from typing import Any


def quiet_interrupt() -> None:
    """In a worker process: Ctrl-C ends it at once and without a traceback (the parent
    reports the interruption once; every result already stored is kept)."""
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


def start_deaf_to_ctrl_c(procs: Sequence[Any]) -> None:
    """Start spawned ``procs`` with SIGINT blocked (a signal mask survives exec), so a Ctrl-C
    to the terminal's process group cannot interrupt their imports with a traceback; the
    caller, which gets its own Ctrl-C once they are started, stops them. The resource tracker
    is started first: started inside a ``start``, it unblocks SIGINT again."""
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        for p in procs:
            p.start()
    finally:  # a Ctrl-C pending since is raised here
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
