"""Shared rich consoles and a progress-bar adapter for the library's progress callbacks."""

from __future__ import annotations

import contextlib
import inspect
import os
import sys
from collections.abc import Iterator
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from hibridge._seeds import MAX_SEED
from hibridge.progress import ProgressCallback

#: Width used when the output is not a terminal (a pipe, a file, a test): wide enough that no
#: table cell or message is cut or wrapped at rich's default of 80 columns.
PIPE_WIDTH = 4000


def _width(stream: object) -> int | None:
    """None (rich measures the terminal) on a terminal or when COLUMNS is set, else wide."""
    if os.environ.get("COLUMNS"):
        return None
    try:
        return None if stream.isatty() else PIPE_WIDTH  # type: ignore[attr-defined]
    except (AttributeError, ValueError):
        return PIPE_WIDTH


console = Console(width=_width(sys.stdout))
err_console = Console(stderr=True, width=_width(sys.stderr))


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
        if ": " in task and total > 0 and done >= total:  # a part of a task ("fold 2/10
            bars.remove_task(ids.pop(task))  # gate: train gate"): its bar goes when done

    with bars:
        yield cb


def seed_option(help: str) -> Any:
    """Every command's ``--seed``: 0 by default, in the range NumPy and scikit-learn take
    (a seed of -1 or 2**32 failed deep inside the first split with a ValueError)."""
    import typer

    return typer.Option(0, "--seed", min=0, max=MAX_SEED, metavar="INTEGER", help=help)


def help_text(fn: object) -> str:
    """A docstring with its hard line wraps removed (paragraphs kept), so that --help reflows
    it to the terminal width instead of breaking lines twice."""
    doc = inspect.cleandoc(getattr(fn, "__doc__", None) or "")
    return "\n\n".join(" ".join(par.split()) for par in doc.split("\n\n"))


def _fix_help_metavars() -> None:
    """Typer 0.2x renders every value as ``<bool>``, ``<path>``, ``<list[str]>`` and a required
    argument as ``{data}``. Show what a user types instead: nothing for a flag, ``INTEGER``,
    ``FLOAT``, ``TEXT``, ``PATH`` for values (an explicit metavar wins), and ``DATA`` /
    ``[BUNDLE]`` for arguments. One central patch, so every command's --help agrees."""
    try:
        from typer.core import TyperArgument, TyperOption
    except ImportError:  # another typer: keep its rendering
        return
    if getattr(TyperOption, "_hibridge_metavars", False):
        return
    names = {"int": "INTEGER", "float": "FLOAT", "str": "TEXT", "bool": ""}

    def _label(param: object, ctx: object) -> str:
        raw = TyperOption.display_type(param, ctx)  # type: ignore[arg-type]
        inner = raw.strip("<>")
        repeat = inner.startswith("list[")
        if repeat:
            inner = inner[5:-1]
        if inner in names:
            label = names[inner]
        elif inner in ("path", "file", "directory"):
            label = "PATH"
        elif "|" in inner:  # choices
            label = "[" + inner + "]"
        else:
            label = inner.upper()
        return f"{label}..." if repeat and label else label

    def option_type(self: TyperOption, ctx: object) -> str | None:
        if self.metavar is not None:
            return self.metavar
        if getattr(self, "is_flag", False) or getattr(self, "is_bool_flag", False):
            return None
        return _label(self, ctx) or None

    def argument_type(self: TyperArgument, ctx: object) -> str | None:
        return None if self.metavar is not None else (_label(self, ctx) or None)

    def rich_name(self: TyperArgument) -> str:
        name = (self.metavar or self.name or "").upper()
        return name + ("..." if self.nargs != 1 else "")

    def usage_name(self: TyperArgument) -> str:
        name = (self.metavar or self.name or "").upper()
        # DATA after an optional BUNDLE is optional only to the parser: one is always needed
        name = name if self.required or name == "DATA" else f"[{name}]"
        return name + ("..." if self.nargs != 1 else "")

    TyperArgument.display_name_raw = property(  # type: ignore[method-assign,assignment]
        lambda self: (self.metavar or self.name or "").upper())
    TyperOption.display_type_rich = option_type  # type: ignore[method-assign]
    TyperArgument.display_type_rich = argument_type  # type: ignore[method-assign]
    TyperArgument._rich_display_name = rich_name  # type: ignore[method-assign]
    TyperArgument._usage_display_name = usage_name  # type: ignore[method-assign]
    TyperOption._hibridge_metavars = True  # type: ignore[attr-defined]


_fix_help_metavars()


def _help_width_off_a_terminal() -> None:
    """``--help`` piped or redirected is drawn 120 columns wide (rich's 80 cut option names
    and values with "…": ``--max-sessions-per-cl…``); a terminal's own width and an explicit
    ``TERMINAL_WIDTH`` or ``COLUMNS`` are kept."""
    try:
        import typer.rich_utils as ru
    except ImportError:
        return
    if ru.MAX_WIDTH is None and not os.environ.get("COLUMNS") and not sys.stdout.isatty():
        ru.MAX_WIDTH = 120


_help_width_off_a_terminal()
