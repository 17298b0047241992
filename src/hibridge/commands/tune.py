"""``hibridge tune``: Optuna hyperparameter search for one model (paper Sec. 5.3), locally or
shared across processes and machines, writing a params file ``train``/``evaluate`` read."""

from __future__ import annotations

from pathlib import Path

import typer

from hibridge.commands._console import console, help_text, progress_bars, seed_option


def _value(v: object) -> str:
    if isinstance(v, list):
        return "-".join(str(w) for w in v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def tune_cmd(
    data: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    model: str = typer.Option(..., "--model", "-m", help="gate, flat-deterministic, "
                              "addressee-first-deterministic, dialogue-act-first-deterministic, "
                              "flat-bayesian, addressee-first-bayesian, "
                              "dialogue-act-first-bayesian or gillet."),
    trials: int = typer.Option(75, "--trials", min=1, help="Trials this command adds to the "
                               "study (split over --workers); the paper ran 75."),
    folds: int = typer.Option(10, "--folds", min=2, help="Stratified cross-validation folds "
                              "per trial (the paper: 10)."),
    split: str = typer.Option("conversation", "--split", help="Fold unit: 'conversation' "
                              "(grouped, leak-free) or 'turn' (the paper's)."),
    storage: str | None = typer.Option(None, "--storage", help="Study storage: omit for in "
                                       "memory (one process); journal:PATH for several "
                                       "processes on one machine; an RDB URL such as "
                                       "postgresql://user:pass@host/db for many machines. "
                                       "sqlite: only for one process."),
    study_name: str | None = typer.Option(None, "--study-name", help="Study name (default "
                                          "hibridge-MODEL)."),
    join: bool = typer.Option(False, "--join", help="Add trials to an existing study in "
                              "--storage (started by another process or machine with the same "
                              "settings)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Local processes sharing the "
                                "study (needs --storage journal:PATH or an RDB URL; without "
                                "--storage: journal:OUT-stem.journal beside --out, kept so "
                                "the study can be extended with --join)."),
    seed: int = seed_option("Seed of the folds, the models and the TPE "
                             "sampler (same seed, same trials in one process)."),
    max_epochs: int | None = typer.Option(None, "--max-epochs", min=1, help="Cap training "
                                          "epochs per fold to bound a trial's cost (differs "
                                          "from the paper's 1000 with early stopping)."),
    preset: str = typer.Option("ours", "--preset", help="Defaults the searched values are "
                               "applied on: 'ours' or 'paper' (as `hibridge train --preset`)."),
    params: Path | None = typer.Option(None, "--params", help="JSON or YAML hyperparameters "
                                       "every trial starts from (the model's section, as "
                                       "`hibridge train --params` reads it); the searched keys "
                                       "replace theirs. They go into OUT with the best values."),
    set_: list[str] = typer.Option([], "--set", metavar="KEY=VALUE", help="One more fixed "
                                   "hyperparameter every trial starts from, e.g. --set "
                                   "n_members=2 (repeatable; over --params); a searched key "
                                   "given here is pinned, e.g. --set dropout=0.1."),
    robot: str = typer.Option("robot", "--robot", help="The robot's name in DATA."),
    top: int = typer.Option(10, "--top", min=0, help="Rows of the top-trials table."),
    out: Path = typer.Option(..., "--out", "-o", help="Best params file (.yaml or .json), "
                             "in the sections format of --params; BEST.trials.csv is written "
                             "beside it."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Tune one model's hyperparameters with Optuna (TPE sampler, median pruning after each
    fold): each trial is scored by the mean validation metric over stratified folds (Hit@1 for
    behaviour models, balanced accuracy for the speak gate), trained exactly as `hibridge
    evaluate` trains: inside every fold its own standardiser and validation rows grouped by
    conversation (early stopping with --preset paper; the ensemble members' held-out rows with
    ours).

    Writes OUT (e.g. a `flat-bayesian:` section; pass it to `hibridge train --params` or
    `hibridge evaluate --params`) and OUT's stem + .trials.csv (every trial: state, value,
    per-fold scores, params). Search spaces: see `hibridge.tuning`.

    Parallel: `--workers 4 --storage journal:study.log` runs 4 processes on this machine;
    on many machines start the study once, then run the same command with `--join` and a
    shared `--storage postgresql://...` on each. SQLite is refused for parallel workers.
    """
    from rich.table import Table

    from hibridge._urls import redact
    from hibridge.data.io import read_dataset
    from hibridge.estimators import hyperparameters_for
    from hibridge.models.params import load_params, parse_set
    from hibridge.tuning import (
        TuneSettings,
        base_params,
        check_out,
        check_storage,
        metric_name,
        run_study,
        searched_keys,
        write_outputs,
    )

    sections = load_params(params) if params else {}
    base = base_params(model, hyperparameters_for(model, sections),
                       parse_set(set_, check=False))  # checked for this model there
    settings = TuneSettings(model=model, n_folds=folds, unit=split, seed=seed,
                            max_epochs=max_epochs, preset=preset, base=base)
    from hibridge.outputs import check_distinct, check_output_file

    out = check_out(out)
    check_output_file(out, "params file")
    trials_csv = out.with_name(out.stem + ".trials.csv")
    check_output_file(trials_csv, "trials table")
    default_journal = workers > 1 and not storage
    if default_journal:
        storage = f"journal:{out.with_name(out.stem + '.journal')}"
    journal = storage[len("journal:"):] if storage and storage.startswith("journal:") else None
    check_distinct([("--out", out), ("--out's trials table", trials_csv),
                    ("--storage's journal", journal)], [("DATA", data)])
    check_storage(storage, workers, join)
    ds = read_dataset(data, robot=robot)
    console.print(f"{data}: {len(ds)} conversations; tuning {model}: {trials} trials x "
                  f"{folds} folds by {split}, storage {redact(storage) if storage else 'memory'}"
                  + (f", {workers} workers" if workers > 1 else ""), highlight=False,
                  soft_wrap=True)
    for d in settings.deviations_from_paper():
        console.print(f"  differs from the paper: {d}", highlight=False, soft_wrap=True)
    searched = searched_keys(model)
    fixed = [(k, v) for k, v in base if k not in searched]
    pinned = [(k, v) for k, v in base if k in searched]  # from --set (base_params)
    replaced = sorted((k, v) for k, v in hyperparameters_for(model, sections).items()
                      if k in searched and k not in dict(base))
    for label, items in (("every trial starts from", fixed),
                         ("pinned by --set, not searched", pinned),
                         ("searched, so each trial replaces --params'", replaced)):
        if items:
            console.print(f"  {label}: " + ", ".join(f"{k}={_value(v)}" for k, v in items),
                          highlight=False, soft_wrap=True)
    if default_journal:  # the study's own file beside --out: its directory is ours to make
        out.parent.mkdir(parents=True, exist_ok=True)
    with progress_bars(enabled=not quiet) as cb:
        result = run_study(ds, settings, trials, storage=storage, study_name=study_name,
                           join=join, workers=workers, progress=cb)
    best_path, csv_path = write_outputs(result, out)
    metric = metric_name(model)
    states: dict[str, int] = {}
    for t in result.trials:
        states[t.state] = states.get(t.state, 0) + 1
    console.print(f"\n[bold]best[/] mean {metric} {result.best_value:.4f} (trial "
                  f"{result.best_number} of study {result.study_name!r}; "
                  + ", ".join(f"{n} {s.lower()}" for s, n in sorted(states.items()))
                  + f"; {result.added} added in {result.seconds:.1f} s, "
                  f"{result.seconds_per_trial:.2f} s per trial)", highlight=False,
                  soft_wrap=True)
    for k, v in result.best_params.items():
        console.print(f"  {k} = {_value(v)}", highlight=False)
    if top:
        rows = result.top(top)
        table = Table(title=f"Top {len(rows)} trials by mean {metric}", title_justify="left")
        table.add_column("#", justify="right")
        table.add_column(metric, justify="right")
        table.add_column("s", justify="right")
        table.add_column("params", overflow="fold")
        for t in rows:
            table.add_row(str(t.number), f"{float(t.value or 0.0):.4f}",
                          f"{t.seconds or 0.0:.1f}",
                          ", ".join(f"{k}={_value(v)}" for k, v in sorted(t.params.items())))
        console.print(table)
    console.print(f"wrote {best_path} and {csv_path}", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``tune`` to ``app``."""
    app.command("tune", help=help_text(tune_cmd))(tune_cmd)
