"""Progress as plain lines for logs (stderr is not a terminal): a task that runs longer than a
few seconds gets one line every few seconds and a last line when it finishes, and when no line
at all has been written for that long, the next report of any task is one (a job of many short
tasks, an ensemble's members of 4 s each, is not silent for its whole length). So a long run
redirected to a file still says what it is doing, and a quick command prints nothing extra."""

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
        self._seen: dict[str, tuple[int, int]] = {}
        #: when the last line was written (or the first report came): silence is measured
        #: from it
        self._quiet_since: float | None = None

    def detail(self, task: str, text: str) -> None:
        self._details[task] = text

    def _forget(self, task: str) -> None:
        for d in (self._start, self._last, self._details, self._seen):
            d.pop(task, None)

    def __call__(self, task: str, done: int, total: int) -> None:
        now = self.clock()
        seen = self._seen.get(task)
        if seen is not None and (total != seen[1] or done < seen[0]):
            self._forget(task)  # a new run of a task of the same name (another fold, model)
        start = self._start.setdefault(task, now)
        finished = total > 0 and done >= total
        last = self._last.get(task)
        extra = self._details.get(task)
        if self._quiet_since is None:
            self._quiet_since = now
        quiet = now - self._quiet_since >= self.interval  # no line of any task for a while
        if finished:
            self._forget(task)  # reported once; a later call of this name is a new run
            if last is None and not quiet:
                return  # finished before its first line was due: nothing to report
        else:
            self._seen[task] = (done, total)
            if now - (start if last is None else last) < self.interval and not quiet:
                return
            self._last[task] = now
        self._quiet_since = now
        pct = f" ({100.0 * done / total:.0f}%)" if total > 0 else ""
        extra = f", {extra}" if extra else ""
        self.stream.write(f"{task}: {done}/{total}{pct}, {now - start:.1f} s{extra}"
                          f"{' - done' if finished else ''}\n")
        self.stream.flush()
