"""Evaluation commands: ``report`` (re-render a results directory).

Each command is a plain function listed in ``COMMANDS``; ``register`` adds them all, so a new
command (e.g. ``evaluate``, the protocol runner) is one function plus one entry in ``COMMANDS``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from hibridge.commands._console import console, progress_bars


def report(
    directory: Path = typer.Argument(
        ..., help="Results directory written by `hibridge evaluate` (holds results.json and, "
                  "for the reliability and ROC plots, predictions.npz)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Re-render report.md, table.tex and every plot of a results directory.

    Uses the stored per-fold numbers, statistics and out-of-fold predictions; nothing is
    retrained. Prints the Table-1 summary and the written files.
    """
    from hibridge.evaluation.report import render_report, table1_markdown
    from hibridge.evaluation.results import load_results

    with progress_bars(enabled=not quiet) as cb:
        written = render_report(directory, progress=cb)
    results = load_results(directory)
    console.print(table1_markdown(results), markup=False, highlight=False, soft_wrap=True)
    console.print(f"\nreport: {written[0]}", highlight=False, soft_wrap=True)
    for p in written[1:]:
        console.print(f"  wrote {p}", highlight=False, soft_wrap=True)


#: (command name, function) pairs registered on the app, in help order.
COMMANDS: list[tuple[str, Callable[..., Any]]] = [
    ("report", report),
]


def register(app: typer.Typer) -> None:
    """Add this area's commands to ``app``."""
    for name, fn in COMMANDS:
        app.command(name)(fn)
