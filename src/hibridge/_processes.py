"""Worker processes (the protocol's fold pool, the tuner's study workers)."""

from __future__ import annotations

import os
import signal


def quiet_interrupt() -> None:
    """In a worker process: Ctrl-C ends it at once and without a traceback (the parent
    reports the interruption once; every result already stored is kept)."""
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))
