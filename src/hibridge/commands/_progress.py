"""Progress as plain lines for logs (stderr is not a terminal): a task that runs longer than a
few seconds gets one line every few seconds and a last line when it finishes, so a long run
redirected to a file still says what it is doing (and a quick command prints nothing extra)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TextIO

#: Seconds between two lines of the same task.
INTERVAL = 5.0


class ProgressLines:
    """A ``ProgressCallback`` writing ``task: done/total (pct) elapsed [detail]`` lines.

    ``detail(task, text)`` records extra state (e.g. the validation metric of the last epoch)
    shown on the task's next line."""

    def __init__(self, stream: TextIO, interval: float = INTERVAL,
                 clock: Callable[[], float] = time.monotonic):
        self.stream = stream
        self.interval = float(interval)
        self.clock = clock
        self._start: dict[str, float] = {}
        self._last: dict[str, float] = {}
        self._details: dict[str, str] = {}

    def detail(self, task: str, text: str) -> None:
        self._details[task] = text

    def __call__(self, task: str, done: int, total: int) -> None:
        now = self.clock()
        start = self._start.setdefault(task, now)
        finished = total > 0 and done >= total
        last = self._last.get(task, start)
        if last == -1.0:
            return  # already reported as finished
        if finished and task not in self._last:
            return  # finished before its first line was due: nothing to report
        if not finished and now - last < self.interval:
            return
        self._last[task] = -1.0 if finished else now
        pct = f" ({100.0 * done / total:.0f}%)" if total > 0 else ""
        extra = self._details.get(task)
        extra = f", {extra}" if extra else ""
        self.stream.write(f"{task}: {done}/{total}{pct}, {now - start:.1f} s{extra}"
                          f"{' - done' if finished else ''}\n")
        self.stream.flush()
