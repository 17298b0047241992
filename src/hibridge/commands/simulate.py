"""``hibridge simulate``: synthetic conversations with a known robot policy."""

from __future__ import annotations

from pathlib import Path

import typer

from hibridge.commands._console import console, progress_bars, seed_option
from hibridge.commands._console import help_text as _help


def simulate_cmd(
    scenario: str = typer.Option(
        "mall", "--scenario",
        help="mall (entertainer: quizzes, jokes, directions, small talk; 2-3 people), clinic "
        "(information robot, mostly answering; 2 people), moderator (group negotiation: "
        "initiative, balancing participation; 2-3 people), tutor (a study group of 2-3; "
        "its policy combines features: whom a question was put to, what the robot did two "
        "or three turns ago) or guide (a museum guide with a group of 2-3; its policy is a "
        "decision list, held out from choosing any default)."),
    conversations: int = typer.Option(100, "--conversations", min=1,
                                      help="Number of conversations to generate."),
    seed: int = seed_option("Random seed; the same seed gives identical "
                             "files."),
    out: Path = typer.Option(..., "--out", help="Output conversation table (.csv or .jsonl)."),
    truth: Path | None = typer.Option(
        None, "--truth",
        help="Also write the exact robot policy per decision point as JSONL (conversation_id, "
        "after_turn, p_speak, p_behaviour over the 10 joint classes, and the sampled speak / "
        "behaviour); `hibridge stats OUT --truth TRUTH` prints the Bayes-optimal Hit@k."),
) -> None:
    """Generate synthetic group-robot conversations (no downloads needed).

    Every turn has a speaker, addressee, dialogue act, timings (durations from the text's length
    with noise, silences and overlaps) and a templated utterance. The robot's policy is
    stochastic and depends ONLY on the 158 features of the conversation so far, so p(speak) and
    p(joint class) are known exactly at every decision point (--truth).
    """
    from hibridge.data.io import meta_path, write_dataset
    from hibridge.outputs import check_distinct, check_output_file
    from hibridge.simulation import simulate, write_truth

    check_output_file(out, "output table", suffixes=(".csv", ".jsonl"))
    if truth is not None:
        check_output_file(truth, "truth file", suffixes=(".jsonl",))
    check_distinct([("--out", out), ("--out's notes", meta_path(out)), ("--truth", truth)])
    with progress_bars() as cb:
        ds, rows = simulate(scenario, conversations, seed, progress=cb)
    write_dataset(ds, out)
    if truth is not None:
        write_truth(rows, truth)
    robot = sum(c.robot_turns for c in ds)
    console.print(f"wrote {out}: {len(ds)} {scenario} conversations, {ds.n_turns} turns, "
                  f"{robot} robot turns (seed {seed})", highlight=False, soft_wrap=True)
    if truth is not None:
        console.print(f"wrote {truth}: {len(rows)} decision points with the exact policy",
                      highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``simulate`` to ``app``."""
    app.command("simulate", help=_help(simulate_cmd))(simulate_cmd)
