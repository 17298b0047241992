"""Shared rich consoles and a progress-bar adapter for the library's progress callbacks."""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from hibridge.progress import ProgressCallback

console = Console()
err_console = Console(stderr=True)


@contextlib.contextmanager
def progress_bars(enabled: bool = True) -> Iterator[ProgressCallback]:
    """A ``ProgressCallback`` drawing one rich bar per task name (on stderr)."""
    if not enabled:
        yield lambda task, done, total: None
        return
    if not err_console.is_terminal:  # a log file: plain lines, at most every few seconds
        from hibridge.commands._progress import ProgressLines

        yield ProgressLines(err_console.file)
        return
    bars = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err_console, transient=False)
    ids: dict[str, int] = {}

    def cb(task: str, done: int, total: int) -> None:
        if task not in ids:
            ids[task] = bars.add_task(task, total=total)
        bars.update(ids[task], completed=done, total=total)

    with bars:
        yield cb


def help_text(fn: object) -> str:
    """A docstring with its hard line wraps removed (paragraphs kept), so that --help reflows
    it to the terminal width instead of breaking lines twice."""
    doc = inspect.cleandoc(getattr(fn, "__doc__", None) or "")
    return "\n\n".join(" ".join(par.split()) for par in doc.split("\n\n"))
