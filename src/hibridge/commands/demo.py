"""``hibridge demo``: the main job on built-in data (what ``make demo`` runs).

simulate -> validate -> stats -> features -> the full evaluation protocol (gate, six models,
offline baselines, statistics) -> report, printing what it did at each step.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import typer
from rich.markup import escape

from hibridge.commands._console import console, help_text, progress_bars, seed_option
from hibridge.simulation.scenarios import SCENARIOS

_SCENARIOS = ", ".join(SCENARIOS[:-1]) + " or " + SCENARIOS[-1]


def say(msg: str = "", markup: bool = False) -> None:
    """Print one line without hard wrapping (the output is often piped to a log)."""
    console.print(msg, highlight=False, soft_wrap=True, markup=markup)


def demo(
    out: Path = typer.Option(Path("demo-out"), "--out", help="Folder for everything the demo "
                             "writes (data, truth, features, results, report)."),
    scenario: str = typer.Option("mall", help=f"Simulator scenario: {_SCENARIOS} (see "
                                 "`hibridge simulate --help`)."),
    conversations: int = typer.Option(60, min=10, help="Conversations to simulate."),
    folds: int = typer.Option(5, min=2, help="Cross-validation folds (the paper: 10; 5 keep "
                              "the demo well under 15 minutes on 2 cores with the ensembles of "
                              "the 'ours' preset)."),
    workers: int = typer.Option(2, min=1, help="Worker processes for the protocol."),
    seed: int = seed_option("Seed of the simulator and of the protocol."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars."),
) -> None:
    """Run the whole offline pipeline on simulated data and print the paper's Table 1.

    Needs no downloads. A crashed or interrupted demo resumes from its finished folds when run
    again with the same options and the same hibridge code (results of other code are redone).
    """
    from hibridge.commands.evaluate import print_table1
    from hibridge.data.io import read_dataset, validate_file, write_dataset
    from hibridge.errors import RunMismatchError
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol
    from hibridge.evaluation.report import render_report
    from hibridge.features import decision_points, write_feature_table
    from hibridge.simulation import bayes_optimal_hits, scenario_policy, simulate, write_truth

    scenario_policy(scenario)  # an unknown scenario is refused before anything is written
    t0 = time.perf_counter()
    data_path, truth_path = out / "data.csv", out / "truth.jsonl"
    features_path, results_dir = out / "features.csv", out / "results"

    def step(msg: str) -> None:
        say(f"[bold cyan]>>[/] {escape(msg)}", markup=True)

    step(f"simulate: {conversations} '{scenario}' conversations (seed {seed})")
    dataset, truth = simulate(scenario, conversations, seed)
    out.mkdir(parents=True, exist_ok=True)  # (after the first step that can fail)
    write_dataset(dataset, data_path)
    write_truth(truth, truth_path)
    say(f"   wrote {data_path} and {truth_path}")

    step(f"validate {data_path}")
    problems = validate_file(data_path)
    if problems:
        for p in problems:
            say(f"   {p}")
        raise typer.Exit(1)
    dataset = read_dataset(data_path)
    say(f"   ok: {len(dataset)} conversations, {dataset.n_turns} turns")

    step("stats")
    dp = decision_points(dataset)
    labelled = int((dp.behaviour >= 0).sum())
    say(f"   decision points {len(dp)}, robot turns {int(dp.speak.sum())} "
        f"(speak ratio {dp.speak.mean():.3f}), with a behaviour label {labelled}")
    best = bayes_optimal_hits(truth_path)
    say("   Bayes-optimal (the simulator's own policy): " + ", ".join(
        f"{k} {v:.3f}" for k, v in best.items() if not k.startswith("empirical")))

    step(f"features -> {features_path} (158 columns, standardised)")
    from hibridge.features import Standardizer

    write_feature_table(dp, features_path, standardizer=Standardizer().fit(dp.X))

    settings = ProtocolSettings(n_folds=folds, seed=seed, workers=workers)
    step(f"evaluate: {folds} folds x ({', '.join(settings.models)}) with {workers} workers")
    for d in settings.deviations_from_paper():
        say(f"   differs from the paper: {d}")
    with progress_bars(enabled=not quiet) as cb:
        try:
            results = run_protocol(dataset, settings, results_dir, progress=cb)
        except RunMismatchError:  # an earlier demo with other settings or defaults
            say(f"   {results_dir} holds an earlier demo run with other settings: starting "
                "afresh")
            shutil.rmtree(results_dir, ignore_errors=True)
            results = run_protocol(dataset, settings, results_dir, progress=cb)
        written = render_report(results_dir, results=results)
    say()
    print_table1(results)
    say()
    say(f"Bayes-optimal Hit@1/3/5 on this data: {best['hit@1']:.3f} / "
                  f"{best['hit@3']:.3f} / {best['hit@5']:.3f}")
    say(f"report: {written[0]}  (plots and table.tex beside it)")
    say(f"demo finished in {time.perf_counter() - t0:.0f} s")


def register(app: typer.Typer) -> None:
    """Add ``demo``."""
    app.command("demo", help=help_text(demo))(demo)
