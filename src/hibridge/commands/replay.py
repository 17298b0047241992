"""``hibridge replay`` (recorded conversations through the live session, gold or perceived
labels) and ``hibridge train-tagger`` (a trainable perception)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from hibridge.commands._console import console, progress_bars, seed_option
from hibridge.commands._console import help_text as _help
from hibridge.errors import ConfigError


def _fmt(v: float) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _perception(spec: str, llm_config: Path | None) -> tuple[Any, str]:
    """(perception or None for gold, its display name)."""
    if spec == "gold":
        return None, "gold"
    from hibridge.runtime.perception import perception_factory

    def client() -> Any:
        from hibridge.commands.runtime import _llm_client

        return _llm_client(llm_config, "perception")

    make = perception_factory(spec, client)
    return make(), ("tagger " + spec) if spec not in ("rules", "llm") else spec


def replay_cmd(
    bundle_dir: Path = typer.Argument(..., metavar="BUNDLE",
                                      help="Bundle directory written by `hibridge train`."),
    data: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    conversation: str | None = typer.Option(None, "--conversation", "-c",
                                            help="Replay only this conversation id."),
    perception: str = typer.Option("gold", "--perception", "-p", help="Labels of the human "
                                   "turns: gold (the data's) | rules | llm | TAGGER_DIR."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write one CSV row per decision "
                                    "point (what the robot did, what the model decided)."),
    robot: str | None = typer.Option(None, "--robot", help="Name of the robot in DATA "
                                     "(default: the one the bundle was trained with)."),
    llm_config: Path | None = typer.Option(None, "--llm-config", help="LLM endpoint file for "
                                           "--perception llm."),
) -> None:
    """Feed each conversation of DATA turn by turn through the live session of BUNDLE and
    compare, at every decision point, what the robot did with what the model decides.

    With --perception gold the human turns keep the data's dialogue act and addressee, and the
    decisions equal `hibridge predict`; with rules, llm or a tagger directory they come from
    perception of the text (the robot's own turns keep their labels), which measures what
    perception costs the decisions. Timed data is segmented with the live loop's silence
    windows (2 s end of turn, 3 s robot floor): the summary scores every decision point and,
    separately, those where the live loop decides.

    The CSV (--out) has conversation_id, after_turn, live_window, live_decides, the next
    turn (speaker, addressee, act, text), the labels speak and behaviour, p_speak, the decision
    (speak, behaviour, addressee and why), the top 3 with probabilities, entropy, mutual
    information, the previous turn's perceived and gold labels, and p_<class> for every class.
    """
    from hibridge.data.io import read_dataset
    from hibridge.data.schema import DEFAULT_ROBOT
    from hibridge.models.bundle import load_bundle
    from hibridge.outputs import check_distinct, check_output_file, input_file
    from hibridge.runtime.replay import replay

    if out is not None:  # before the replay, not after it
        check_output_file(out, "replay table", suffixes=(".csv",))
        check_distinct([("--out", out)], [("DATA", data), ("BUNDLE", bundle_dir)])
    b = load_bundle(bundle_dir)
    robot = robot or (b.config.get("training_data") or {}).get("robot") or DEFAULT_ROBOT
    ds = read_dataset(data, robot=robot)
    perc, name = _perception(perception, llm_config)
    with progress_bars() as cb, input_file(data):
        res = replay(b, ds, perc, conversation=conversation, perception_name=name,
                     progress=cb)
    if out is not None:
        res.write_csv(out)
        console.print(f"wrote {out}: {len(res.points)} decision points", highlight=False,
                      soft_wrap=True)
    table = Table(title=f"replay of {data} with {b.config.get('model_name')}, perception "
                        f"{escape(name)}", title_justify="left")
    table.add_column("decision points")
    for col in ("n", "gate bal. acc", "Hit@1", "Hit@3", "Hit@5", "end-to-end"):
        table.add_column(col, justify="right")
    for label, live in (("all", False), ("where the live loop decides", True)):
        s = res.summary(live_only=live)
        table.add_row(label, str(int(s["decision_points"])),
                      _fmt(s.get("gate_balanced_accuracy", float("nan"))),
                      _fmt(s.get("hit@1", float("nan"))), _fmt(s.get("hit@3", float("nan"))),
                      _fmt(s.get("hit@5", float("nan"))), _fmt(s.get("end_to_end",
                                                                     float("nan"))))
    console.print(table)
    s = res.summary()
    console.print(f"{len(res.conversations)} conversations, {int(s['robot_turns'])} robot "
                  f"turns ({int(s.get('behaviour_points', 0))} with a behaviour label), "
                  f"{res.human_turns} human turns", highlight=False, soft_wrap=True)
    if perc is not None:
        console.print(f"perception on the human turns: fine act "
                      f"{_fmt(s['perception_fine_act'])}, leaf act "
                      f"{_fmt(s['perception_leaf_act'])}, addressee "
                      f"{_fmt(s['perception_addressee'])} (over {res.addressed_turns} turns "
                      f"with a known addressee)", highlight=False, soft_wrap=True)


def train_tagger_cmd(
    data: Path = typer.Argument(..., help="Canonical conversation table with a text column."),
    out: Path = typer.Option(..., "--out", "-o", help="Output tagger directory."),
    folds: int = typer.Option(5, "--folds", help="Folds of the grouped cross-validation "
                              "(0 = skip it; at most the conversations in DATA)."),
    c: float = typer.Option(3.0, "--C", help="Inverse L2 regularisation of the logistic "
                            "regressions."),
    rule_features: bool = typer.Option(True, "--rule-features/--no-rule-features",
                                       help="Give the classifier the rule-based perception's "
                                       "labels as features."),
    robot: str = typer.Option("robot", "--robot", help="Name of the robot in DATA."),
    seed: int = seed_option("Seed of the fold assignment."),
    force: bool = typer.Option(False, "--force", help="Replace an existing tagger in --out "
                               "(the trained tagger there is lost)."),
) -> None:
    """Train a text classifier for the 11 dialogue acts and the addressee of human turns
    (TF-IDF word and character n-grams + context + logistic regression), usable as
    `--perception DIR` by shell, serve and replay.

    The addressee is learnt as a role (the robot, the group, the last other human who spoke,
    another human), so the tagger works for any participant names. With --folds k > 1 it is
    first measured against the rule-based perception by k folds grouped by conversation
    (fine act, leaf act, addressee accuracy); the figures are printed and stored in the
    tagger's report. The tagger is saved without pickle (JSON vocabularies + safetensors).
    """
    from hibridge.commands._bundles import check_tagger_out
    from hibridge.data.io import read_dataset
    from hibridge.outputs import check_output_dir
    from hibridge.runtime.perception import RuleBasedPerception
    from hibridge.runtime.tagger import TaggerConfig, cross_validate, train_tagger

    check_output_dir(out, "tagger directory")
    check_tagger_out(out, data, force)
    if folds < 0 or folds == 1:
        raise ConfigError("--folds must be 0 (no cross-validation) or >= 2")
    if not (c > 0 and math.isfinite(c)):
        raise ConfigError("--C must be a positive number")
    ds = read_dataset(data, robot=robot)
    if not any(t.text.strip() for conv in ds for t in conv.turns if t.speaker != conv.robot):
        raise ConfigError(f"{data} has no text in its human turns; the tagger learns from "
                          f"text")
    config = TaggerConfig(C=c, rule_features=rule_features)
    cv: dict[str, Any] | None = None
    with progress_bars() as cb:
        if folds:
            cv = cross_validate(ds, {"rules": lambda tr: RuleBasedPerception(),
                                     "tagger": lambda tr: train_tagger(tr, config)},
                                folds=folds, seed=seed, progress=cb)
        tagger = train_tagger(ds, config)
    tagger.report["source"] = str(data)
    if cv is not None:
        tagger.report["cross_validation"] = {
            "folds": folds, "grouped_by": "conversation", "seed": seed,
            **{name: {k: v for k, v in r.items() if k != "folds"} for name, r in cv.items()}}
    tagger.save(out)
    rep = tagger.report
    console.print(f"[bold]trained[/] tagger on {data}: {rep['turns']} human turns "
                  f"({rep['addressee_turns']} with a known addressee), "
                  f"{rep['conversations']} conversations", highlight=False, soft_wrap=True)
    if cv is not None:
        table = Table(title=f"grouped {folds}-fold cross-validation (mean (SD) "
                            f"over folds)", title_justify="left")
        for col in ("perception", "fine act", "leaf act", "addressee"):
            table.add_column(col, justify="left" if col == "perception" else "right")
        for name, r in cv.items():
            table.add_row(name, *(f"{_fmt(r[m])} ({_fmt(r[m + '_sd'])})"
                                  for m in ("fine_act", "leaf_act", "addressee")))
        console.print(table)
    console.print(f"saved tagger to {out}", highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``replay`` and ``train-tagger`` to ``app``."""
    app.command("replay", help=_help(replay_cmd))(replay_cmd)
    app.command("train-tagger", help=_help(train_tagger_cmd))(train_tagger_cmd)
