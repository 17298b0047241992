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


def print_table1(results: Any, title: str = "Behaviour prediction (Table 1 layout)") -> None:
    """Print Table 1 as a rich table (bold = best per column, stars vs all baselines) plus
    the settings that differ from the paper. Shared by ``report`` and ``evaluate``."""
    from rich.table import Table

    from hibridge.evaluation.names import HIT_METRICS, display_name
    from hibridge.evaluation.report import table1_rows

    table = Table(title=title, title_justify="left")
    table.add_column("")
    table.add_column("Model")
    for k in HIT_METRICS:
        table.add_column(k.replace("hit@", "Hit@"), justify="right")
    last = None
    for group, model, cells in table1_rows(results):
        if last is not None and group != last:
            table.add_section()
        table.add_row(group if group != last else "", display_name(model),
                      *[f"[bold]{c.plain()}[/bold]" if c.best else c.plain() for c in cells])
        last = group
    console.print(table)
    console.print("* p<.05, ** p<.01, *** p<.001: better than all baselines (BH-corrected).",
                  highlight=False)
    if results.deviations_from_paper:
        console.print("Settings that differ from the paper:", highlight=False)
        for d in results.deviations_from_paper:
            console.print(f"  - {d}", highlight=False, markup=False, soft_wrap=True)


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
    from hibridge.evaluation.report import render_report
    from hibridge.evaluation.results import load_results

    with progress_bars(enabled=not quiet) as cb:
        written = render_report(directory, progress=cb)
    print_table1(load_results(directory))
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
