"""Explanation commands: ``surrogates`` (fit and store the surrogate trees of a bundle) and
``explain`` (decision, paths, narration and contrast for one decision point)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from hibridge.commands._console import console, err_console, progress_bars, seed_option
from hibridge.data.schema import DEFAULT_ROBOT

_ROBOT_HELP = ("Name of the robot in the data's speaker/addressee columns (default: the robot "
               "of the bundle's training data, else 'robot').")


def _pct(v: float, digits: int = 1) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}%}"


def depth_cells(ss: Any) -> tuple[list[int], dict[str, list[str]]]:
    """The depth columns of the "fidelity by tree depth" table (``depth_table``'s depths) and
    each tree's cells, the stored depth starred."""
    from hibridge.explain.surrogates import depth_table

    rows = dict(depth_table(ss))
    columns = sorted(rows)
    return columns, {name: [_pct(rows[d][name], 0) + ("*" if d == r.depth else "")
                            for d in columns] for name, r in ss.reports.items()}


def _read(data: Path, robot: str | None, bundle: Any) -> Any:
    from hibridge.data.io import read_dataset
    if robot is None:
        trained = (getattr(bundle, "config", None) or {}).get("training_data") or {}
        robot = str(trained.get("robot") or DEFAULT_ROBOT)
    return read_dataset(data, robot=robot)


def _load_bundle(bundle: Path) -> Any:
    from hibridge.models.bundle import load_bundle
    return load_bundle(bundle)


def surrogates_cmd(
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Trained bundle directory (hibridge train; "
                                         "default: the latest under models/)."),
    data: Path | None = typer.Argument(None, metavar="DATA", show_default=False,
                                       help="Conversation table (.csv/.jsonl) to fit the trees "
                                       "on: the bundle's training data."),
    max_depth: int = typer.Option(6, "--max-depth", min=1, max=30,
                                  help="Deepest tree allowed (readability vs fidelity); each "
                                  "tree takes the smallest depth reaching --target (and "
                                  "within 0.005 of its best depth)."),
    target: float = typer.Option(0.90, "--target", min=0.01, max=1.0,
                                 help="Fidelity each tree aims for (on validation points)."),
    synthetic: int = typer.Option(8000, "--synthetic", min=0, max=1_000_000,
                                  help="Synthetic points each behaviour tree is fitted with "
                                  "(distillation: drawn and labelled by the network once, "
                                  "for all folds; 0 = real points only)."),
    out: Path | None = typer.Option(None, "--out", help="Bundle directory to write "
                                    "surrogates/ into (default: BUNDLE)."),
    seed: int = seed_option("Seed of the folds and the trees."),
    holdout: float = typer.Option(0.25, "--holdout", min=0.05, max=0.5,
                                  help="Fraction of the decision points each fit holds out "
                                  "for fidelity (0.25: 4 folds)."),
    single_split: bool = typer.Option(False, "--single-split", help="Measure fidelity on one "
                                      "held-out part (--holdout) and keep the trees fitted "
                                      "without it, instead of cross-fitting."),
    all_points: bool = typer.Option(False, "--all-points", help="Fit the behaviour trees on "
                                    "every decision point, not only where the robot speaks."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Draw each tree as a PNG."),
    workers: int = typer.Option(2, "--workers", min=1, max=64, help="Threads fitting the "
                                "folds side by side (the trees are the same for any number)."),
    robot: str | None = typer.Option(None, "--robot", help=_ROBOT_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the fidelity report as JSON."),
    force: bool = typer.Option(False, "--force", help="Write into an --out that is not a "
                               "bundle directory."),
) -> None:
    """Fit decision-tree surrogates to a bundle's own decisions and store them in it.

    One tree per head of the behaviour model (named by its decision node: SPEAK, ALL,
    INDIVIDUAL/RESPONSIVE, ...; a flat model has one) plus GATE for the speak gate, on the raw
    features and inputs computed from them: participation summaries, grouped act flags and the
    last turn's timing (thresholds in seconds, shares of the speaking time, ratios, counts).
    Distillation: the trees are fitted on real decision points plus synthetic points drawn
    around them (re-timed conversations, re-sampled turns, simulated continuations) labelled
    by the network. FIDELITY is the agreement with the network on real points the trees never
    saw, by cross-fitting: the points are split into folds (4 at --holdout 0.25), trees fitted
    without each fold (and anything drawn around it) are judged on it, so every real point is
    held out once; the trees stored are then fitted on all points by the same rule
    (--single-split: on 75%, judged on the other 25%). Each tree takes the smallest depth up
    to --max-depth that reaches --target on validation points (fitting points held back and
    the synthetic points drawn around them) and is within 0.005 of the best depth there; the
    depth-vs-fidelity table (depths 1-8; 0 for a tree that is one leaf) is the curve, also
    drawn in fidelity_by_depth.png.
    Written to BUNDLE/surrogates/ (tree arrays in safetensors + manifest with checksum, no
    pickle; PNG drawings).
    """
    from hibridge.commands._bundles import check_surrogates_out, resolve_bundle_and_data
    from hibridge.explain.surrogates import DEFAULT_GATE_SYNTHETIC, fit_bundle_surrogates
    from hibridge.outputs import check_output_dir

    bundle, data = resolve_bundle_and_data(bundle, data)
    check_output_dir(out or bundle, "bundle directory")
    check_surrogates_out(out or bundle, force)
    b = _load_bundle(bundle)
    ds = _read(data, robot, b)
    with progress_bars(not as_json) as cb:
        ss = fit_bundle_surrogates(b, ds, max_depth=max_depth, target=target, seed=seed,
                                   holdout=holdout, cross_fit=not single_split,
                                   n_synthetic=synthetic,
                                   n_gate_synthetic=(0 if synthetic == 0
                                                     else DEFAULT_GATE_SYNTHETIC),
                                   behaviour_rows="all" if all_points else "speak",
                                   workers=workers, progress=cb)
        where = ss.save(out or bundle, plots=plots, progress=cb)
    if as_json:
        doc = ss.manifest(tensor_sha="")
        doc.pop("tensors_sha256", None)
        doc["directory"] = str(where)
        console.print_json(json.dumps(doc))
        return
    held = (f"every real point, each judged by the trees of the {ss.folds} folds fitted "
            f"without it" if ss.folds > 1 else f"the held-out {holdout:.0%} of the real points")
    last = "folds" if ss.folds > 1 else "fit/held"
    t = Table(title=f"surrogate fidelity (agreement with the network on {held}; "
                    f"{ss.n_synthetic} synthetic points)",
              caption="held-out: the points the trees never saw; on path: of those, the "
                      "ones whose decision goes through the tree's head; train: the real "
                      "points the trees were fitted on; "
                      + ("folds: the lowest and highest fold" if ss.folds > 1 else
                         "fit/held: real points fitted / held out"),
              title_justify="left", caption_justify="left")  # several lines: read, not centred
    for col in ("tree", "depth", "leaves", "held-out", "on path", "train", last):
        t.add_column(col, justify="left" if col == "tree" else "right", no_wrap=True)
    for name, r in ss.reports.items():
        # cross-fitted: the spread of the folds' fidelities (what one held-out part would show)
        spread = (f"{_pct(min(r.fold_fidelity), 0)}-{_pct(max(r.fold_fidelity), 0)}"
                  if ss.folds > 1 and r.fold_fidelity else f"{r.n_train}/{r.n_holdout}")
        t.add_row(escape(name), str(r.depth), str(r.n_leaves), _pct(r.fidelity),
                  _pct(r.routed_fidelity), _pct(r.train_fidelity), spread)
    console.print(t)
    if len(ss.heads) > 1:
        console.print(f"joint fidelity (following the head trees from the root reaches the "
                      f"network's behaviour): {_pct(ss.joint_fidelity)}", highlight=False)
    columns, cells = depth_cells(ss)
    dt = Table(title=f"held-out fidelity by tree depth (* = the stored depth: the smallest "
                     f"reaching {target:.0%} on validation points and near the best there, at "
                     f"most {max_depth})",
               caption="each column: every tree cut at that depth"
               + (" (- = not measured at that depth)" if any(
                   c.startswith("-") for row in cells.values() for c in row) else "")
               + (". The fidelity above pools each fold's trees at the depth that fold chose, "
                  "so it can differ from the starred column" if ss.folds > 1 else ""),
               title_justify="left", caption_justify="left")
    dt.add_column("tree", no_wrap=True)
    for d in columns:
        dt.add_column(str(d), justify="right", no_wrap=True)
    for name, row in cells.items():
        dt.add_row(escape(name), *row)
    console.print(dt)
    console.print(f"wrote {where} ({len(ss.trees)} trees)", highlight=False, soft_wrap=True)


def explain_cmd(
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Bundle directory with surrogates (hibridge "
                                         "surrogates; default: the latest under models/)."),
    data: Path | None = typer.Argument(None, metavar="DATA", show_default=False,
                                       help="Conversation table (.csv/.jsonl)."),
    conversation: str = typer.Option(..., "--conversation", help="conversation_id to explain."),
    after_turn: int = typer.Option(..., "--after-turn", help="Explain the decision after the "
                                   "first T turns (0 = before anyone spoke)."),
    narrator: str = typer.Option("template", "--narrator", help="template (offline) or llm "
                                 "(HIBRIDGE_LLM_* endpoint; falls back to template)."),
    contrastive: bool = typer.Option(False, "--contrastive",
                                     help="Paper format: also show the splits that separate "
                                     "the runner-up (the default text always says why not "
                                     "the runner-up)."),
    names: str | None = typer.Option(None, "--names", help="How to call the people, in order "
                                     "of first appearance, e.g. left,right."),
    fmt: str = typer.Option("person", "--format", help="person (plain paragraphs: Who? What? "
                            "Why not the runner-up?) or paper (the paper's Appendix C: decision "
                            "paths and the two-part text)."),
    units: bool = typer.Option(True, "--units/--no-units", help="Paper format: values in "
                               "seconds (else plain numbers)."),
    gate_path: bool = typer.Option(False, "--gate-path", help="Also explain when to speak: "
                                   "the speak gate's surrogate path (paper format) or a "
                                   "\"Why now?\" paragraph (the default text)."),
    top_k: int = typer.Option(3, "--top-k", min=2, max=10, help="Behaviours listed."),
    robot: str | None = typer.Option(None, "--robot", help=_ROBOT_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print everything as one JSON object."),
) -> None:
    """Explain one decision. Default: three short paragraphs for a person (whom the robot
    addresses and why, what it does and why, why not the runner-up), in names, words and
    seconds. --format paper: speak probability, top behaviours, uncertainty, the surrogate
    decision paths (paper Appendix C, raw units) and the two-part text. The explanation always
    states the model's own decision."""
    from hibridge.commands._bundles import resolve_bundle_and_data
    from hibridge.errors import ConfigError
    from hibridge.explain import TemplateNarrator, contrast, explain_point, load_surrogates
    from hibridge.explain.surrogates import check_fresh

    if narrator not in ("template", "llm"):
        raise ConfigError(f"unknown --narrator {narrator!r}; choose template or llm")
    if fmt not in ("person", "paper"):
        raise ConfigError(f"unknown --format {fmt!r}; choose person or paper")
    bundle, data = resolve_bundle_and_data(bundle, data)
    b = _load_bundle(bundle)
    ds = _read(data, robot, b)
    ss = load_surrogates(bundle, b.model.hierarchy)
    if not check_fresh(ss, bundle):
        err_console.print("[yellow]warning:[/] the bundle changed after its surrogates were "
                          "fitted; run hibridge surrogates again", highlight=False)
    name_list = None if names is None else names.split(",")
    from hibridge.outputs import input_file

    with input_file(data):  # "unknown conversation ..." names the data file
        e = explain_point(b, ds, conversation, after_turn, surrogates=ss, names=name_list,
                          k=top_k)
    c = contrast(e, ss) if len(e.decision.top) >= 2 else None
    if narrator == "llm":
        from hibridge.explain.llm_narrator import LLMNarrator
        narr: Any = LLMNarrator.from_env(fallback=TemplateNarrator(style=fmt))
    else:
        narr = TemplateNarrator(style=fmt)
    n = narr.narrate(e, c)
    # "Why now?" (the speak gate's path in words) is the template narrator's in every form
    why = TemplateNarrator(style=fmt).why_now(e) if gate_path and fmt == "person" else None
    if as_json:
        doc = e.to_dict()
        doc["extras"].pop("x", None)
        doc["narration"] = n.to_dict()
        if why is not None:  # as the text shows it: the second paragraph
            doc["why_now"] = why.to_dict()
        if c is not None and (contrastive or fmt == "person"):
            doc["contrast"] = {**c.to_dict(), "text": c.narrate(e.participant_names)}
        console.print_json(json.dumps(doc))
        return
    d = e.decision
    if n.fallback_reason:
        err_console.print(f"[yellow]note:[/] {escape(n.fallback_reason)}; using the template "
                          "narrator", highlight=False)
    console.print(f"[bold]conversation {escape(conversation)}, after turn {after_turn}[/]"
                  f"{escape(_file_turn(ds, conversation, after_turn))}",
                  highlight=False, soft_wrap=True)
    console.print(f"recent speakers (oldest first): "
                  f"{escape(', '.join(e.speaker_list) or 'nobody yet')}",
                  highlight=False, soft_wrap=True)
    if fmt == "person":
        console.print()
        paras = n.text.split("\n")
        if why is not None:
            paras.insert(1, why.text)
        for i, para in enumerate(paras):  # one paragraph per question, a blank line between
            if i:
                console.print()
            console.print(escape(para), highlight=False, soft_wrap=True)
        return
    say = "speak" if d.speak else "stay silent"
    console.print(f"p(speak) = {d.p_speak:.3f} (threshold {d.threshold:.2f}) -> {say}",
                  highlight=False)
    t = Table(title="behaviour (if the robot speaks)")
    t.add_column("rank", justify="right")
    t.add_column("behaviour")
    t.add_column("probability", justify="right")
    for i, (cls, p) in enumerate(d.top, start=1):
        t.add_row(str(i), escape(cls), f"{p:.3f}")
    console.print(t)
    console.print(f"uncertainty: entropy {d.entropy:.3f} nats, mutual information "
                  f"{d.mutual_information:.3f} nats", highlight=False)
    console.print()
    if gate_path and e.gate_path is not None:
        console.print(escape(e.gate_path.render_text(units=units)), highlight=False,
                      soft_wrap=True)
        console.print()
    console.print(escape(e.render_text(units=units)), highlight=False, soft_wrap=True)
    console.print()
    console.print(escape(n.text), highlight=False, soft_wrap=True)
    if c is not None and contrastive:
        console.print()
        console.print(escape(c.render_text(units=units)), highlight=False, soft_wrap=True)
        console.print(escape(c.narrate(e.participant_names)), highlight=False, soft_wrap=True)


def _file_turn(ds: Any, conversation: str, after_turn: int) -> str:
    """" (the last of them is turn 14 in the file)" when the file numbers its turns otherwise
    than 1..n (a simulated table counts from 0), so "after turn 15" can be found in it."""
    conv = next((c for c in ds if c.conversation_id == conversation), None)
    if conv is None or after_turn < 1:
        return ""
    last = conv.turns[after_turn - 1].turn
    return "" if last == after_turn else f" (the last of them is turn {last} in the file)"


def register(app: typer.Typer) -> None:
    """Add ``surrogates`` and ``explain`` to ``app``."""
    from hibridge.commands._console import help_text as _help

    app.command("surrogates", help=_help(surrogates_cmd))(surrogates_cmd)
    app.command("explain", help=_help(explain_cmd))(explain_cmd)
