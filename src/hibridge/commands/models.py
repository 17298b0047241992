"""``hibridge train`` and ``hibridge predict``: build a bundle from a conversation table and
use it on another one."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from hibridge.commands._console import console, progress_bars, seed_option
from hibridge.commands._console import help_text as _help
from hibridge.data.schema import DEFAULT_ROBOT
from hibridge.errors import ConfigError

if TYPE_CHECKING:
    from hibridge.features import DecisionPoints
    from hibridge.models.bundle import Bundle


def _split_name(unit: str) -> str:
    """How the validation split was made, as ``train`` reports it."""
    return ("conversation-grouped split" if unit == "conversation"
            else "turn split: too few conversations to hold whole ones out")


def train_cmd(
    data: Path = typer.Argument(..., help="Canonical conversation table (.csv or .jsonl)."),
    structure: str = typer.Option("addressee-first", "--structure", "-s",
                                  help="flat, addressee-first or dialogue-act-first."),
    bayesian: bool = typer.Option(False, "--bayesian/--deterministic",
                                  help="Bayesian (Pyro, SVI) or deterministic (PyTorch) model."),
    params: Path | None = typer.Option(None, "--params", help="JSON or YAML hyperparameter "
                                       "file: flat keys (behaviour model) or sections gate, "
                                       "behaviour, <structure>-<inference>."),
    set_: list[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                   help="Override one behaviour-model hyperparameter, e.g. "
                                   "--set hidden_units=64 (repeatable)."),
    seed: int = seed_option("Random seed (same seed, same model)."),
    preset: str = typer.Option("ours", "--preset", help="Default hyperparameters: 'ours' "
                               "(selected across datasets; README, 'Choosing the defaults') "
                               "or 'paper' (the paper's Appendix tables)."),
    robot: str = typer.Option(DEFAULT_ROBOT, "--robot",
                              help="Name of the robot in the file's speaker/addressee columns."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Output bundle directory (default: "
        "models/<YYYYMMDD-HHMMSS>-<model name>/, which commands taking a BUNDLE use when it "
        "is omitted)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing bundle in --out "
                               "(its model and surrogates are lost)."),
) -> None:
    """Train the speak gate and one behaviour model on ALL of DATA and save one bundle
    directory (bundle.json, gate/, model/).

    Defaults come from --preset (ours, or the paper's best hyperparameters). Validation rows
    are held out grouped by conversation (stratified by class), as `hibridge evaluate` does:
    for early stopping with --preset paper; with ours (a fixed budget of 100 epochs, 5
    members) each member's held-out rows fit the class-prior mixture and the tail. Each model
    standardises the numeric features with its own training rows.

    Hyperparameter keys: hidden_layers, hidden_units, turn_units, dropout, batch_norm, lr,
    weight_decay, weight_decay_rows, class_weighted, ce_weight, max_class_weight, aug_copies,
    aug_noise, lambda_h, prior_std_weight, prior_std_bias, batch_size, max_epochs, patience,
    lr_decay, grad_clip, val_fraction, predictive_samples, sample_seed, init_scale, svi,
    stop_early, early_stopping, n_members, prior_mix, linear_mix, tail_keep, recency,
    participation, log_seconds, last_turn, aug_permute (each model accepts those it uses;
    hibridge.models.params documents them and their defaults).
    """
    from hibridge.commands._bundles import check_train_out, default_bundle_out
    from hibridge.data.io import read_dataset
    from hibridge.models.bundle import train_bundle
    from hibridge.models.params import (
        check_sections_apply,
        load_params,
        normalise_sections,
        parse_set,
    )
    from hibridge.outputs import check_output_dir
    from hibridge.taxonomy import builtin_hierarchy, model_name

    builtin_hierarchy(structure)  # fail fast on a bad --structure
    if out is None:
        out = default_bundle_out(model_name(structure, "bayesian" if bayesian
                                            else "deterministic"))
    check_output_dir(out, "bundle directory")
    check_train_out(out, force)
    sections = load_params(params) if params else {}
    inference = "bayesian" if bayesian else "deterministic"
    model = model_name(structure, inference)
    if params:  # a tune file of another model was trained with the defaults, silently
        check_sections_apply(params, sections, [model, "gate"])
    overrides = parse_set(set_)
    if overrides:
        sections = {**sections, "behaviour": {**sections.get("behaviour", {}), **overrides}}
        sections = normalise_sections(sections, "--set")
    ds = read_dataset(data, robot=robot)
    with progress_bars() as cb:
        bundle = train_bundle(ds, structure, inference, sections, seed, progress=cb,
                              source=str(data), preset=preset)
        bundle.save(out)
    cfg = bundle.config
    td, val = cfg["training_data"], cfg["validation"]
    gh, mh = val["gate"]["history"] or {}, val["model"]["history"] or {}
    console.print(f"[bold]trained[/] {cfg['model_name']} + speak gate on {data}: "
                  f"{td['conversations']} conversations, {td['decision_points']} decision "
                  f"points, {td['speak_points']} robot turns, {td['behaviour_points']} with a "
                  "behaviour label", highlight=False, soft_wrap=True)
    console.print(f"  gate:  {_epochs(gh)}"
                  f", balanced accuracy {val['gate'].get('balanced_accuracy', float('nan')):.3f}"
                  f" at threshold {val['gate']['threshold']:.2f} on {val['gate']['rows']} "
                  f"validation points ({_split_name(val['gate']['unit'])})",
                  highlight=False, soft_wrap=True)
    console.print(f"  model: {_epochs(mh)}, Hit@1 "
                  f"{val['model'].get('hit@1', float('nan')):.3f} on {val['model']['rows']} "
                  f"validation points ({_split_name(val['model']['unit'])})",
                  highlight=False, soft_wrap=True)
    console.print(f"saved bundle to {out}", highlight=False, soft_wrap=True)


def _epochs(history: dict[str, Any]) -> str:
    """"100 epochs (validation loss lowest at epoch 62)": the epoch numbered from 1, and
    whether training stopped early (a fixed budget keeps the last epoch's weights, so "best"
    alone read as if that epoch were the one kept)."""
    n, best = history.get("epochs_run"), history.get("best_epoch")
    if n is None:
        return "? epochs"
    if best is None or best < 0:
        return f"{n} epochs"
    early = ", stopped early and kept that epoch" if history.get("stopped_early") else ""
    return f"{n} epochs (validation loss lowest at epoch {best + 1}{early})"


def predict_rows(bundle: Bundle, dp: DecisionPoints) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the prediction table (one row per decision point)."""
    out = bundle.predict(dp.X)
    header = (["conversation_id", "after_turn", "speak", "behaviour", "p_speak"]
              + [f"p_{c}" for c in bundle.classes] + ["entropy", "mutual_information"])
    rows = []
    pr = out.behaviour
    for i in range(len(dp)):
        rows.append([str(dp.conversation_id[i]), str(int(dp.after_turn[i])),
                     str(int(dp.speak[i])), dp.behaviour_label(i), repr(float(out.p_speak[i]))]
                    + [repr(float(v)) for v in pr.proba[i]]
                    + [repr(float(pr.entropy[i])), repr(float(pr.mutual_information[i]))])
    return header, rows


def predict_cmd(
    bundle_dir: Path | None = typer.Argument(
        None, metavar="BUNDLE", show_default=False,
        help="Bundle directory written by `hibridge train` (default: the latest under "
        "models/)."),
    data: Path | None = typer.Argument(None, metavar="DATA", show_default=False,
                                       help="Canonical conversation table (.csv or .jsonl)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write a CSV with one row per "
                                    "decision point instead of printing a table."),
    robot: str | None = typer.Option(None, "--robot", help="Name of the robot in DATA "
                                     "(default: the one the bundle was trained with)."),
    limit: int = typer.Option(50, "--limit", min=0, help="Rows to print without --out (0 = all)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per decision "
                                 "point (the --out columns) instead of a table."),
) -> None:
    """Predict every decision point of DATA with a bundle: p(speak), the joint behaviour
    distribution over the classes, its entropy and mutual information (epistemic uncertainty:
    the disagreement of a Bayesian model's weight samples or of an ensemble's members - a
    deterministic model of the 'ours' preset is a 5-member ensemble - and 0 only for a single
    deterministic network).

    With --out the CSV columns are conversation_id, after_turn, speak, behaviour (the true
    labels, as `hibridge features` writes them), p_speak, p_<class> for every class in order,
    entropy, mutual_information. Without --out a readable top-3 per decision point is printed.
    """
    from rich.table import Table

    from hibridge._atomic import atomic_write_text
    from hibridge.data.io import read_dataset
    from hibridge.features import decision_points
    from hibridge.models.bundle import load_bundle
    from hibridge.outputs import check_output_file

    if limit < 0:
        raise ConfigError("--limit must be >= 0")
    from hibridge.commands._bundles import resolve_bundle_and_data

    bundle_dir, data = resolve_bundle_and_data(bundle_dir, data)
    if out is not None:
        from hibridge.outputs import check_distinct

        check_output_file(out, "predictions table", suffixes=(".csv",))
        check_distinct([("--out", out)], [("DATA", data), ("BUNDLE", bundle_dir)])
    bundle = load_bundle(bundle_dir)
    robot = robot or bundle.config.get("training_data", {}).get("robot") or DEFAULT_ROBOT
    ds = read_dataset(data, robot=robot)
    with progress_bars() as cb:
        dp = decision_points(ds, progress=cb)
    header, rows = predict_rows(bundle, dp)
    if out is not None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
        atomic_write_text(out, buf.getvalue())
        console.print(f"wrote {out}: {len(rows)} decision points, "
                      f"{len(bundle.classes)} classes ({bundle.config['model_name']})",
                      highlight=False, soft_wrap=True)
        return
    if as_json:
        import json
        import sys

        shown = rows if limit == 0 else rows[:limit]
        for r in shown:
            rec: dict[str, object] = dict(zip(header[:4], r[:4], strict=True))
            rec["after_turn"], rec["speak"] = int(r[1]), int(r[2])
            rec.update({h: float(v) for h, v in zip(header[4:], r[4:], strict=True)})
            sys.stdout.write(json.dumps(rec) + "\n")
        sys.stdout.flush()
        return
    n_cls = len(bundle.classes)
    table = Table(title=f"{bundle.config['model_name']} on {data}", title_justify="left")
    for col, kw in (("conversation", {"overflow": "fold"}), ("t", {"justify": "right"}),
                    ("p(speak)", {"justify": "right"}), ("true next", {"overflow": "fold"}),
                    ("top-3 behaviours", {"no_wrap": True}), ("H", {"justify": "right"}),
                    ("MI", {"justify": "right"})):
        table.add_column(col, **kw)
    shown = rows if limit == 0 else rows[:limit]
    for r in shown:
        probs = [(bundle.classes[j], float(r[5 + j])) for j in range(n_cls)]
        probs.sort(key=lambda t: -t[1])
        top = "\n".join(f"{p:.2f} {c}" for c, p in probs[:3])
        true = r[3] if r[3] else ("speak" if r[2] == "1" else "silent")
        table.add_row(r[0], r[1], f"{float(r[4]):.2f}", true, top,
                      f"{float(r[5 + n_cls]):.2f}", f"{float(r[6 + n_cls]):.3f}")
    console.print(table)
    console.print("t = turns seen; H = predictive entropy (nats); MI = mutual information "
                  "(epistemic uncertainty)", highlight=False)
    if len(shown) < len(rows):
        console.print(f"... {len(rows) - len(shown)} more decision points (use --limit 0 or "
                      "--out FILE.csv)", highlight=False)


def register(app: typer.Typer) -> None:
    """Add ``train`` and ``predict`` to ``app``."""
    app.command("train", help=_help(train_cmd))(train_cmd)
    app.command("predict", help=_help(predict_cmd))(predict_cmd)
