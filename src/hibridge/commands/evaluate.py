"""Evaluation commands: ``report`` (re-render a results directory).

Each command is a plain function listed in ``COMMANDS``; ``register`` adds them all, so a new
command (e.g. ``evaluate``, the protocol runner) is one function plus one entry in ``COMMANDS``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from hibridge.commands._console import console, help_text, progress_bars, seed_option
from hibridge.errors import ConfigError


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
    from hibridge.evaluation.report import render_report, stale_code_note
    from hibridge.evaluation.results import load_results
    from hibridge.outputs import OutputError, check_output_dir

    if directory.is_file():  # say which directory is meant, or which command makes one
        what = ("`hibridge report` re-renders a results directory written by `hibridge "
                "evaluate`")
        if (directory.parent / "results.json").is_file():
            hint = f"; did you mean `hibridge report {directory.parent}`?"
        elif directory.suffix.lower() in (".csv", ".jsonl"):  # a conversation table
            hint = (f" (e.g. `hibridge evaluate {directory} --out results`, then `hibridge "
                    f"report results`)")
        else:
            hint = ": give that directory"
        raise OutputError(f"{directory}: is a file; {what}{hint}")
    check_output_dir(directory, "results directory")
    with progress_bars(enabled=not quiet) as cb:  # its errors (a damaged file) come first
        written = render_report(directory, progress=cb)
    results = load_results(directory)
    print_table1(results)
    stale = stale_code_note(results)
    if stale:
        console.print(f"[yellow]note:[/yellow] {stale}", highlight=False, soft_wrap=True)
    console.print(f"\nreport: {written[0]}", highlight=False, soft_wrap=True)
    for p in written[1:]:
        console.print(f"  wrote {p}", highlight=False, soft_wrap=True)


def _csv_option(value: str, allowed: tuple[str, ...], what: str,
                keywords: str = "or 'all'") -> tuple[str, ...]:
    if value.strip().lower() == "all":
        return allowed
    if value.strip().lower() in ("", "none"):
        return ()
    items = tuple(v.strip() for v in value.split(",") if v.strip())
    bad = [v for v in items if v not in allowed]
    if bad:
        raise ConfigError(f"unknown {what} {', '.join(bad)}; choose from {', '.join(allowed)} "
                          f"(comma-separated, {keywords})")
    return items


def evaluate(
    data: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    out: Path = typer.Option(..., "--out", help="Results directory (created; an existing run "
                             "with the same settings, data and model code is resumed)."),
    structures: str = typer.Option("all", help="Structures: flat, addressee-first, "
                                   "dialogue-act-first (comma-separated) or 'all'."),
    inference: str = typer.Option("deterministic,bayesian", help="Inferences: deterministic, "
                                  "bayesian (comma-separated) or 'all'."),
    folds: int = typer.Option(10, min=2, help="Stratified cross-validation folds."),
    split: str = typer.Option("conversation", help="Split unit: 'conversation' (grouped, no "
                              "conversation in two folds) or 'turn' (the paper's)."),
    baselines: str = typer.Option(
        "offline", help="Baselines: majority, prior, logreg, sparse-logreg, boosting, "
        "mlp-ensemble, gillet, llm or an installed plugin's (entry point group "
        "hibridge.estimators; comma-separated), 'offline' (the built-ins but llm), 'all' (the "
        "built-ins) or 'none'. llm needs an endpoint "
        "(HIBRIDGE_LLM_BASE_URL, HIBRIDGE_LLM_MODEL, HIBRIDGE_LLM_API_KEY)."),
    params: Path | None = typer.Option(None, "--params", help="JSON/YAML hyperparameters: "
                                       "sections gate, behaviour, or a model name such as "
                                       "flat-bayesian (see `hibridge train --help`)."),
    no_gate: bool = typer.Option(False, "--no-gate", help="Skip the speak gate."),
    seed: int = seed_option("Seed of the folds and of every model."),
    preset: str = typer.Option("ours", "--preset", help="Default hyperparameters: 'ours' "
                               "(selected across SPRING, AMI and the simulator; README, "
                               "'Choosing the defaults') or 'paper' (the paper's Appendix "
                               "tables, to reproduce it)."),
    tune: int = typer.Option(0, "--tune", min=0, help="Optuna trials per fold and tunable "
                             "model, run on that fold's training part only (grouped inner "
                             "folds), so the test folds never inform the hyperparameters; the "
                             "tuned values per fold go into the report."),
    workers: int = typer.Option(2, min=1, help="Worker processes (one torch thread each)."),
    robot: str = typer.Option("robot", help="The robot's name in DATA."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars."),
    force: bool = typer.Option(False, "--force", help="Write into a non-empty --out that is "
                               "not a results directory."),
) -> None:
    """Run the paper's offline protocol: k-fold CV of the speak gate, the six models and the
    baselines; Hit@1/3/5, head accuracies, calibration, gate metrics, end-to-end; the paper's
    statistics; report.md, table.tex and plots in OUT.

    Inside every fold each model holds out validation rows of the fold's training part (early
    stopping with --preset paper; the members' held-out rows with ours) and fits its
    standardiser on the fold's training rows only. Finished (fold, model) pairs are
    checkpointed: run the same command again to resume an interrupted run, or with one more
    model or baseline (e.g. --baselines offline after --baselines logreg) to compute only the
    new one's folds.
    """
    from hibridge.commands._bundles import check_results_out
    from hibridge.data.io import read_dataset
    from hibridge.estimators import baseline_names
    from hibridge.evaluation.names import BASELINES, INFERENCES, OFFLINE_BASELINES
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol
    from hibridge.evaluation.report import render_report
    from hibridge.evaluation.splits import SPLIT_UNITS
    from hibridge.models.params import check_sections_apply, load_params
    from hibridge.outputs import check_output_dir
    from hibridge.taxonomy import STRUCTURES

    if split not in SPLIT_UNITS:  # up front, like --structures: before the run header
        raise ConfigError(f"unknown --split {split!r}; choose {' or '.join(SPLIT_UNITS)}")
    check_output_dir(out, "results directory")
    check_results_out(out, force)
    # 'offline' and 'all' are the built-ins (a run of the paper's baselines stays one when a
    # plugin is installed); a list may name any registered one, the installed plugins' too
    chosen_baselines = {"offline": OFFLINE_BASELINES, "all": BASELINES}.get(
        baselines.strip().lower()) or _csv_option(
        baselines, baseline_names(), "baseline",
        "'offline' or 'all' for the built-in ones, or 'none'")
    settings = ProtocolSettings(
        structures=_csv_option(structures, STRUCTURES, "structure"),
        inferences=_csv_option(inference, INFERENCES, "inference"),
        baselines=chosen_baselines, n_folds=folds, unit=split, seed=seed, gate=not no_gate,
        params=load_params(params) if params else {}, workers=workers, preset=preset,
        tune=tune)
    if params:
        check_sections_apply(params, settings.params, settings.models)
    if "llm" in settings.baselines:
        from hibridge.llm import LLMConfig

        if LLMConfig.from_env() is None:
            raise ConfigError("the llm baseline needs an OpenAI-compatible endpoint: set "
                              "HIBRIDGE_LLM_BASE_URL (and HIBRIDGE_LLM_MODEL, "
                              "HIBRIDGE_LLM_API_KEY), or leave llm out of --baselines")
    dataset = read_dataset(data, robot=robot)
    console.print(f"{data}: {len(dataset)} conversations, {dataset.n_turns} turns; "
                  f"{folds} folds by {split}; preset {preset}; "
                  f"models: {', '.join(settings.models)}",
                  highlight=False, soft_wrap=True)
    with progress_bars(enabled=not quiet) as cb:
        results = run_protocol(dataset, settings, out, progress=cb)
        written = render_report(out, results=results)
    print_table1(results)
    console.print(f"\nreport: {written[0]}  (finished in "
                  f"{results.timings.get('run_seconds', 0):.0f} s)", highlight=False,
                  soft_wrap=True)


#: (command name, function) pairs registered on the app, in help order.
COMMANDS: list[tuple[str, Callable[..., Any]]] = [
    ("evaluate", evaluate),
    ("report", report),
]


def register(app: typer.Typer) -> None:
    """Add this area's commands to ``app``."""
    for name, fn in COMMANDS:
        app.command(name, help=help_text(fn))(fn)
