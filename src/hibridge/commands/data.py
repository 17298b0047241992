"""Data commands: ``validate``, ``import spring``, ``import ami`` and ``stats``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.table import Table

from hibridge.commands._console import console, err_console, progress_bars
from hibridge.commands._console import help_text as _help
from hibridge.data.schema import DEFAULT_ROBOT, MIN_DURATION, WORDS_PER_SECOND, Dataset

_ROBOT_HELP = "Name of the robot in the file's speaker/addressee columns."


def validate(
    file: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot", help=_ROBOT_HELP),
) -> None:
    """Check a conversation table and list EVERY problem as file:line: message.

    Exit code 0 and "ok: N conversations, M turns" when the file is valid, 1 otherwise.
    """
    from hibridge.data.io import read_dataset
    from hibridge.errors import DataError

    try:
        ds = read_dataset(file, robot=robot)
    except DataError as e:
        problems = e.problems
        for p in problems:
            console.print(str(p), markup=False, highlight=False, soft_wrap=True)
        err_console.print(f"[bold red]error:[/] {len(problems)} problem"
                          f"{'s' if len(problems) != 1 else ''} in {file}", highlight=False)
        raise typer.Exit(1) from None
    console.print(f"ok: {len(ds)} conversations, {ds.n_turns} turns", highlight=False)


def write_validated(ds: Dataset, out: Path, robot: str) -> None:
    """Write ``ds`` to ``out`` only if the written file passes the same validator as
    ``hibridge validate`` (an importer never leaves a file that ``validate`` rejects).

    The table (and its ``.meta.json`` sidecar) is written into a temporary directory beside
    ``out``, validated there, then renamed into place; on a problem nothing is left behind."""
    import os
    import shutil
    import tempfile

    from hibridge.data.io import meta_path, validate_file, write_dataset
    from hibridge.errors import DataError, Problem

    parent = out.parent if str(out.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
    try:
        staged = tmp / out.name
        write_dataset(ds, staged)
        problems = validate_file(staged, robot=robot)
        if problems:
            hint = ""
            if any("field larger than field limit" in p.message for p in problems):
                hint = (" (a CSV field is limited to 131,072 characters: write .jsonl to keep "
                        "such long utterances)")
            raise DataError([Problem(str(out), p.line, f"the imported table would not pass "
                                     f"`hibridge validate`: {p.message}{hint}")
                             for p in problems])
        if meta_path(staged).exists():
            os.replace(meta_path(staged), meta_path(out))
        elif meta_path(out).exists():
            meta_path(out).unlink()
        os.replace(staged, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _wrote(ds: Dataset, out: Path) -> None:
    from hibridge.data.io import meta_path

    robot = sum(c.robot_turns for c in ds)
    console.print(f"wrote {out}: {len(ds)} conversations, {ds.n_turns} turns, "
                  f"{robot} robot turns", highlight=False, soft_wrap=True)
    if meta_path(out).exists():
        console.print(f"notes in {meta_path(out)}:", highlight=False, soft_wrap=True)
        for n in ds.notes:
            console.print(f"  {n}", highlight=False, markup=False, soft_wrap=True)


def _summary(summary: object) -> None:
    console.print(summary.line(), highlight=False, markup=False,  # type: ignore[attr-defined]
                  soft_wrap=True)


def import_spring_cmd(
    dialogue_dir: Path = typer.Argument(..., help="Folder of dialogue_NN.txt files."),
    acts: Path = typer.Option(..., "--acts", help="dialogue_acts.csv "
                              "(columns dialogue, turn, speaker, addressee, dialogue_act)."),
    out: Path = typer.Option(..., "--out", help="Output table (.csv or .jsonl)."),
    words_per_second: float = typer.Option(
        WORDS_PER_SECOND, "--words-per-second", min=0.01, max=20.0,
        help="Speaking rate used to estimate durations."),
    min_duration: float = typer.Option(MIN_DURATION, "--min-duration", min=0.0, max=60.0,
                                       help="Shortest estimated duration (s)."),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot", help="Name written for ARI."),
) -> None:
    """Import the SPRING hospital corpus (2 people + the ARI robot).

    One conversation per file (conversation_id = file stem), ARI -> the robot, Pat+Com -> ALL,
    the @...$ goal tag stripped, dialogue acts joined from --acts (a missing or contradicting row
    is an error). THE CORPUS IS UNTIMED: each turn's duration is estimated as
    max(MIN_DURATION, words / WORDS_PER_SECOND) seconds (words = whitespace-separated tokens;
    defaults 0.3 s and 2.5 words/s) and the silence before it as 0 s. The estimate is recorded in
    OUT.meta.json beside the output.
    """
    from hibridge.data.importers import ImportSummary
    from hibridge.data.importers.spring import import_spring
    from hibridge.data.io import meta_path
    from hibridge.outputs import check_distinct, check_output_file

    check_output_file(out, "output table", suffixes=(".csv", ".jsonl"))
    check_distinct([("--out", out), ("--out's notes", meta_path(out))], [("--acts", acts)])
    summary = ImportSummary()
    with progress_bars() as cb:
        ds = import_spring(dialogue_dir, acts, robot=robot, words_per_second=words_per_second,
                           min_duration=min_duration, progress=cb, summary=summary)
    write_validated(ds, out, robot)
    _wrote(ds, out)
    _summary(summary)


def import_ami_cmd(
    annotation_dir: Path = typer.Argument(
        ..., help="AMI NXT folder with words/, dialogueActs/, ontologies/, corpusResources/."),
    out: Path = typer.Option(..., "--out", help="Output table (.csv or .jsonl)."),
    robot_role: str = typer.Option("PM", "--robot-role",
                                   help="Meeting role (meetings.xml) that plays the robot."),
    act_map: Path | None = typer.Option(
        None, "--act-map",
        help='JSON overriding the AMI act mapping, e.g. {"inf": "Statement", "stl": null, '
        '"answers": {"POS": "Positive Answer"}}.'),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot", help="Name written for the robot."),
) -> None:
    """Import AMI meetings (real timings from the word alignments; one conversation per meeting).

    The --robot-role participant becomes the robot; others keep their agent letter. AMI acts map
    to HiBRIDGE acts by a documented table (hibridge.data.importers.ami.AMI_ACT_MAP; inf becomes
    an answer when it responds to an elicit act). A turn = consecutive acts of one speaker
    (backchannels, stalls and fragments of others in between ignored); its act is its last act,
    its addressee its last labelled addressee (2-3 people = ALL).
    """
    from hibridge.data.importers import ImportSummary
    from hibridge.data.importers.ami import import_ami, load_act_map
    from hibridge.outputs import check_output_file

    check_output_file(out, "output table", suffixes=(".csv", ".jsonl"))
    amap, answers = load_act_map(act_map) if act_map is not None else (None, None)
    summary = ImportSummary()
    with progress_bars() as cb:
        ds = import_ami(annotation_dir, robot_role=robot_role, robot=robot, act_map=amap,
                        answer_map=answers, progress=cb, summary=summary)
    write_validated(ds, out, robot)
    _wrote(ds, out)
    _summary(summary)


def stats(
    file: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot", help=_ROBOT_HELP),
    truth: Path | None = typer.Option(
        None, "--truth", help="Simulator truth JSONL: also print the Bayes-optimal Hit@1/3/5."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
) -> None:
    """Print conversations, turns, robot turns, the speak ratio (robot turns / turns = share of
    decision points labelled speak) and the counts of the 10 joint behaviour classes (robot turns
    with a known addressee)."""
    from hibridge.data.io import read_dataset
    from hibridge.data.stats import dataset_stats

    ds = read_dataset(file, robot=robot)
    st = dataset_stats(ds)
    hits: dict[str, float] | None = None
    if truth is not None:
        from hibridge.outputs import input_file
        from hibridge.simulation import bayes_optimal_hits

        with input_file(truth):
            hits = bayes_optimal_hits(truth, dataset=ds)
    if as_json:
        d = st.to_dict()
        if hits is not None:
            d["bayes_optimal"] = hits
        sys.stdout.write(json.dumps(d, indent=2) + "\n")
        sys.stdout.flush()
        return
    console.print(f"conversations: {st.conversations}", highlight=False)
    console.print(f"turns: {st.turns}", highlight=False)
    console.print(f"robot turns: {st.robot_turns}", highlight=False)
    console.print(f"speak ratio: {st.speak_ratio:.4f}", highlight=False)
    console.print(f"robot turns with a behaviour label: {st.labelled_robot_turns}",
                  highlight=False)
    if st.estimated_timing:
        console.print(f"conversations with estimated timings: {st.estimated_timing}",
                      highlight=False)
    table = Table(title="joint behaviour classes")
    table.add_column("class")
    table.add_column("count", justify="right")
    table.add_column("share", justify="right")
    for name, n in st.class_counts.items():
        share = n / st.labelled_robot_turns if st.labelled_robot_turns else 0.0
        table.add_row(name, str(n), f"{share:.3f}")
    console.print(table)
    console.print("speak ratio = robot turns / turns (the share of decision points where the "
                  "robot spoke next); share = count / robot turns with a behaviour label.",
                  highlight=False, soft_wrap=True)
    if hits is not None:
        for k, v in hits.items():
            console.print(f"bayes-optimal {k.replace('_', ' ')}: {v:.4f}", highlight=False)
        console.print("bayes-optimal hit@k = the expected Hit@k of ranking the classes by the "
                      "simulator's exact policy (mean of its k largest probabilities over robot "
                      "turns); bayes-optimal empirical hit@k = that same ranking scored against "
                      "the behaviours actually sampled in this file. Either is the ceiling a "
                      "model can reach on this data.", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``validate``, ``import spring|ami`` and ``stats`` to ``app``."""
    app.command("validate", help=_help(validate))(validate)
    app.command("stats", help=_help(stats))(stats)
    imp = typer.Typer(help="Import a corpus (SPRING, AMI) into the canonical conversation table.",
                      no_args_is_help=True)
    imp.command("spring", help=_help(import_spring_cmd))(import_spring_cmd)
    imp.command("ami", help=_help(import_ami_cmd))(import_ami_cmd)
    app.add_typer(imp, name="import")
