"""``hibridge features``: the decision-point feature table of a conversation file."""

from __future__ import annotations

from pathlib import Path

import typer

from hibridge.commands._console import console, progress_bars
from hibridge.commands._console import help_text as _help
from hibridge.data.schema import DEFAULT_ROBOT


def features_cmd(
    file: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    out: Path = typer.Option(..., "--out", help="Output feature table; always CSV, so the "
                             "name must end in .csv."),
    raw: bool = typer.Option(False, "--raw", help="Write the features before "
                             "standardisation (durations, silences and graph in seconds)."),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot",
                              help="Name of the robot in the file's speaker/addressee columns."),
) -> None:
    """Write one row per decision point: conversation_id, after_turn (turns seen), speak (1 = the
    robot spoke next), behaviour (Leaf|ALL or Leaf|INDIVIDUAL of that robot turn; empty when the
    robot was silent or its addressee unknown), then the 158 named features.

    Without --raw the 32 numeric features are standardised with a Standardizer fitted on the
    WHOLE FILE (every decision point; window positions only where present, padding stays 0).
    For model training hibridge fits it on training rows only — use --raw to do the same
    yourself.
    """
    from hibridge.data.io import read_dataset
    from hibridge.features import Standardizer, decision_points, write_feature_table
    from hibridge.outputs import check_distinct, check_output_file

    check_output_file(out, "feature table", suffixes=(".csv",))
    check_distinct([("--out", out)], [("FILE", file)])
    ds = read_dataset(file, robot=robot)
    with progress_bars() as cb:
        dp = decision_points(ds, progress=cb)
        std = None if raw else Standardizer().fit(dp.X)
        write_feature_table(dp, out, std, progress=cb)
    kind = "raw" if raw else "standardised (fitted on the whole file)"
    console.print(f"wrote {out}: {len(dp)} decision points, {int(dp.speak.sum())} speak, "
                  f"{int(dp.behaviour_mask.sum())} with a behaviour label; features {kind}",
                  highlight=False, soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``features`` to ``app``."""
    app.command("features", help=_help(features_cmd))(features_cmd)
