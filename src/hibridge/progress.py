"""Progress reporting without printing: library code calls a callback, the CLI draws bars."""

from __future__ import annotations

from collections.abc import Callable

#: ``progress(task, done, total)``: ``task`` names the job (e.g. ``"fold 3 flat-bayesian"``),
#: ``done`` of ``total`` units are finished. Library functions take ``progress=None``.
ProgressCallback = Callable[[str, int, int], None]


def ticker(progress: ProgressCallback | None, task: str, total: int) -> Callable[[], None]:
    """A step counter for a job of ``total`` units: each call reports one more unit of
    ``task`` done (nothing without a callback)."""
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(task, done, total)

    return tick


def noop_progress(task: str, done: int, total: int) -> None:
    """The default callback: report nothing."""
    return None
