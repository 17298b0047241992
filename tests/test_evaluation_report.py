"""report.md / table.tex / plots from a fabricated results directory, and `hibridge report`."""

from __future__ import annotations

import numpy as np
import pytest

from hibridge.evaluation.names import PROPOSED
from hibridge.evaluation.report import render_report, table1_markdown, table1_rows
from hibridge.evaluation.results import Predictions, Results, load_results, save_results
from hibridge.evaluation.statistics import run_statistics

STEP = np.arange(10) / 100  # 0.00 .. 0.09


def _fabricated() -> Results:
    """Per-fold numbers chosen so the Table-1 marks can be worked out by hand:

    * hit@1: flat-bayesian = 0.60..0.69 lies above every value of both baselines (majority
      0.20, gillet 0.40..0.49), so every test against them is decisive (p < .001 after BH):
      ``***`` and the best mean (0.6450, SD 0.0303) -> bold. flat-deterministic has exactly
      gillet's values (one-sided p ~ .5): no star.
    * hit@3: addressee-first-bayesian 0.90..0.99 is best -> bold.
    * hit@5: flat-bayesian and dialogue-act-first-bayesian share the best values -> both bold.
    """
    rng = np.random.default_rng(0)
    r = Results(settings={"folds": 10, "split": "conversation"},
                dataset={"name": "fabricated", "conversations": 40})
    hit = {
        "majority": (np.full(10, 0.20), np.full(10, 0.40), np.full(10, 0.60)),
        "gillet": (0.40 + STEP, 0.50 + STEP, 0.60 + STEP),
    }
    for m in PROPOSED:
        hit[m] = (0.50 + rng.uniform(0, 0.08, 10), 0.70 + rng.uniform(0, 0.1, 10),
                  0.80 + rng.uniform(0, 0.05, 10))
    hit["flat-bayesian"] = (0.60 + STEP, hit["flat-bayesian"][1], 0.90 + STEP)
    hit["flat-deterministic"] = (0.40 + STEP, *hit["flat-deterministic"][1:])
    hit["addressee-first-bayesian"] = (hit["addressee-first-bayesian"][0], 0.90 + STEP,
                                       hit["addressee-first-bayesian"][2])
    hit["dialogue-act-first-bayesian"] = (*hit["dialogue-act-first-bayesian"][:2], 0.90 + STEP)
    for m, (h1, h3, h5) in hit.items():
        for f in range(10):
            r.add(m, f, {"hit@1": h1[f], "hit@3": h3[f], "hit@5": h5[f],
                         "ece": 0.1 + 0.01 * f, "brier": 0.5, "nll": 1.2,
                         "end_to_end": 0.7})
    for f in range(10):
        r.add("addressee-first-bayesian", f, {"head_acc:SPEAK": 0.8, "head_acc:ALL": 0.6})
        r.add("gate", f, {"balanced_accuracy": 0.8, "f1": 0.7, "roc_auc": 0.85 + 0.01 * f})
    r.deviations_from_paper = ["folds are grouped by conversation (paper: by turn)"]
    r.timings = {"total_seconds": 42.0}
    return r


def _predictions(n: int = 400) -> Predictions:
    rng = np.random.default_rng(1)
    fold = rng.integers(0, 10, n)
    speak = rng.integers(0, 2, n)
    behaviour = np.where(speak == 1, rng.integers(0, 10, n), -1)
    pred = Predictions.empty(fold, speak, behaviour, [f"c{i % 40}" for i in range(n)], 10)
    for m in ("gillet", "flat-bayesian"):
        pred.set_proba(m, np.arange(n), rng.dirichlet(np.ones(10), n))
    pred.p_speak[:] = np.clip(0.3 * speak + 0.7 * rng.random(n), 0, 1)
    pred.threshold[:] = 0.5
    return pred


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One rendered results directory shared by the tests (plots are slow to draw)."""
    d = tmp_path_factory.mktemp("results")
    save_results(_fabricated(), d, _predictions())
    calls: list[tuple[str, int, int]] = []
    written = render_report(d, progress=lambda t, done, n: calls.append((t, done, n)))
    return d, written, calls


@pytest.fixture(scope="module")
def results_dir(rendered):
    return rendered[0]


def _row(md: str, name: str) -> str:
    return next(line for line in md.splitlines() if f"| {name} |" in line)


def test_render_writes_every_file(rendered):
    results_dir, written, calls = rendered
    names = {p.relative_to(results_dir).as_posix() for p in written}
    figures = {f"plots/{f}.{ext}" for f in ("hit_at_k_boxplot", "reliability_grid", "gate_roc")
               for ext in ("png", "pdf", "svg")}
    assert names == {"report.md", "table.tex", *figures}
    for p in written:
        assert p.stat().st_size > 0
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert calls[-1][1] == calls[-1][2]  # progress reaches its total


def test_table1_stars_and_bold_hand_computed(results_dir):
    md = (results_dir / "report.md").read_text()
    flat_b = _row(md, "Flat Bayesian NN")
    assert flat_b.startswith("|  | Flat Bayesian NN | **0.6450**<sup>***</sup> (0.0303) |")
    assert flat_b.endswith("| **0.9450**<sup>***</sup> (0.0303) |")
    flat_d = _row(md, "Flat NN")
    assert flat_d.startswith("| Ours | Flat NN |")  # first proposed row opens the group
    assert "| 0.4450 (0.0303) |" in flat_d and "<sup>" not in flat_d.split("|")[3]
    addr_b = _row(md, "Hierarchical Bayesian NN (ADDR\u2192DACT)")
    assert addr_b.split("|")[4].strip().startswith("**0.9450**")
    dact_b = _row(md, "Hierarchical Bayesian NN (DACT\u2192ADDR)")
    assert dact_b.split("|")[5].strip().startswith("**0.9450**")
    # calibration: ECE is equal for everyone -> no bold; lower-is-better handled elsewhere
    assert "| Majority class | 0.1450 (0.0303) | 0.5000 (0.0000) | 1.2000 (0.0000) |" in md
    assert _row(md, "Majority class").startswith("| Baselines | Majority class | 0.2000 (0.0000)")
    # exactly one bold cell in the Hit@1 column, two in the Hit@5 column
    rows = [line for line in md.split("## Behaviour prediction")[1].split("##")[0].splitlines()
            if line.startswith("| ") and "Model" not in line]
    assert sum(r.split("|")[3].strip().startswith("**") for r in rows) == 1
    assert sum(r.split("|")[5].strip().startswith("**") for r in rows) == 2
    # the stars shown are the ones the statistics module computes
    stats = run_statistics(load_results(results_dir).scores()).to_dict()
    assert stats["baselines"]["stars"]["flat-bayesian"]["hit@1"]["stars"] == "***"
    assert stats["baselines"]["stars"]["flat-deterministic"]["hit@1"]["stars"] == ""
    for section in ("## Speak gate", "## Calibration", "## End to end",
                    "## Accuracy of each hierarchical head", "### Proposed models vs baselines",
                    "### Factorial analysis", "### Post hoc comparisons",
                    "## Settings that differ from the paper",
                    "- folds are grouped by conversation (paper: by turn)"):
        assert section in md
    assert "| Speak gate | 0.8000 (0.0000) | 0.7000 (0.0000) | 0.8950 (0.0303) |" in md


def test_latex_table(results_dir):
    tex = (results_dir / "table.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"\midrule" in tex
    assert r"Flat Bayesian NN & \textbf{0.6450}$^{***}$ &" in tex
    assert r"Hierarchical Bayesian NN (ADDR$\rightarrow$DACT)" in tex
    assert r" & (0.0303) &" in tex
    assert r"\multicolumn{4}{l}{\textit{Baselines}}" in tex


def test_stored_statistics_take_precedence():
    r = _fabricated()
    r.statistics = {"baselines": {"stars": {"flat-deterministic": {"hit@1": {"stars": "**"}}}}}
    md = table1_markdown(r)
    assert "0.4450<sup>**</sup> (0.0303)" in _row(md, "Flat NN")
    assert "<sup>" not in _row(md, "Flat Bayesian NN")
    rows = {m: cells for _, m, cells in table1_rows(r)}
    assert rows["flat-deterministic"][0].plain() == "0.4450** (0.0303)"
    assert rows["flat-bayesian"][0].best and not rows["flat-deterministic"][0].best


def test_stored_statistics_of_an_older_hibridge_get_the_paired_tests():
    """A results file written before the paired tests keeps its stored (paper's) statistics
    and gets the paired ones computed from its folds; stored paired tests are kept."""
    from hibridge.evaluation.names import is_proposed
    from hibridge.evaluation.report import statistics_of
    from hibridge.evaluation.statistics import compare_paired_with_baselines

    r = _fabricated()
    r.statistics = {"baselines": {"stars": {"flat-deterministic": {"hit@1": {"stars": "**"}}}}}
    out = statistics_of(r)
    assert out["baselines"] == r.statistics["baselines"] and "paired" not in r.statistics
    names = [m for m in r.models() if m != "gate"]
    ref = compare_paired_with_baselines(r.scores(), [m for m in names if is_proposed(m)],
                                        [m for m in names if not is_proposed(m)])
    assert out["paired"] == [t.to_dict() for t in ref] and len(ref) > 0
    r.statistics = {**r.statistics, "paired": []}
    assert statistics_of(r)["paired"] == []


def test_report_without_predictions(tmp_path):
    save_results(_fabricated(), tmp_path)
    written = render_report(tmp_path)
    assert {p.name for p in written} == {"report.md", "table.tex", "hit_at_k_boxplot.png",
                                         "hit_at_k_boxplot.pdf", "hit_at_k_boxplot.svg"}
    assert "need predictions.npz" in (tmp_path / "report.md").read_text()


def test_cli_report(results_dir, capsys, tmp_path):
    from hibridge.cli import main

    assert main(["report", str(results_dir), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "0.6450***" in out and f"report: {results_dir / 'report.md'}" in out
    assert "folds are grouped by conversation (paper: by turn)" in out
    assert main(["report", str(results_dir / "missing")]) == 1
    assert "no such results directory" in capsys.readouterr().err
    # a file of the results, or the conversation table: which command is meant
    assert main(["report", str(results_dir / "report.md")]) == 1
    assert capsys.readouterr().err.strip().endswith(
        f"did you mean `hibridge report {results_dir}`?")
    table = tmp_path / "data.csv"
    table.write_text("conversation_id\n")
    assert main(["report", str(table)]) == 1
    assert f"(e.g. `hibridge evaluate {table} --out results`, then `hibridge report results`)" \
        in " ".join(capsys.readouterr().err.split())


def test_best_models_lower_is_better_and_ties():
    from hibridge.evaluation.report import best_models

    r = Results(settings={"folds": 2})
    for f in range(2):
        r.add("gillet", f, {"ece": 0.2, "hit@1": 0.5})
        r.add("flat-bayesian", f, {"ece": 0.1, "hit@1": 0.500001})  # same at 4 decimals
        r.add("flat-deterministic", f, {"ece": 0.3, "hit@1": 0.4})
    assert best_models(r, ["gillet", "flat-bayesian", "flat-deterministic"], "ece") == {
        "flat-bayesian"}
    assert best_models(r, ["gillet", "flat-bayesian", "flat-deterministic"], "hit@1") == {
        "gillet", "flat-bayesian"}
    assert best_models(r, ["gillet"], "hit@1") == set()


def test_figures_are_paper_ready(rendered):
    """300 dpi PNGs, vector PDF and SVG of every figure, one reliability grid (not one plot
    per model), all embedded in report.md; vector files carry no date (reproducible)."""
    import struct

    results_dir, written, _ = rendered
    plots = results_dir / "plots"
    assert not [p for p in plots.glob("reliability_*.png") if p.stem != "reliability_grid"]
    for stem in ("hit_at_k_boxplot", "reliability_grid", "gate_roc"):
        png = (plots / f"{stem}.png").read_bytes()
        width, height = struct.unpack(">II", png[16:24])
        assert min(width, height) >= 750, (stem, width, height)  # was 420 px at 100 dpi
        phys = png.find(b"pHYs")
        assert phys > 0
        ppm = struct.unpack(">I", png[phys + 4:phys + 8])[0]
        assert round(ppm * 0.0254) == 300
        assert (plots / f"{stem}.pdf").read_bytes().startswith(b"%PDF")
        svg = (plots / f"{stem}.svg").read_text()
        assert "<svg" in svg and "<dc:date>" not in svg
        assert b"CreationDate" not in (plots / f"{stem}.pdf").read_bytes()
    md = (results_dir / "report.md").read_text()
    assert "![Reliability of every behaviour model" in md
    assert "](plots/reliability_grid.png)" in md and "[PDF](plots/gate_roc.pdf)" in md


def test_rerender_gives_identical_vector_files(rendered):
    results_dir, _, _ = rendered
    plots = results_dir / "plots"
    before = {p.name: p.read_bytes() for p in plots.iterdir() if p.suffix in (".pdf", ".svg")}
    render_report(results_dir)
    after = {p.name: p.read_bytes() for p in plots.iterdir() if p.suffix in (".pdf", ".svg")}
    assert before == after


def test_dataset_and_settings_are_tables_not_dict_reprs(results_dir):
    md = (results_dir / "report.md").read_text()
    assert "{'" not in md and "['" not in md  # no Python reprs anywhere
    assert "## Settings\n\n| Setting | Value |" in md
    assert "## Dataset\n\n|  | Value |" in md


def test_pairwise_summary_beside_the_full_table(results_dir):
    md = (results_dir / "report.md").read_text()
    section = md.split("### Proposed models vs baselines")[1].split("###")[0]
    summary, full = section.split("All comparisons:")
    assert "| Model | Hit@1 | Hit@3 | Hit@5 |" in summary
    row = next(x for x in summary.splitlines() if x.startswith("| Flat Bayesian NN |"))
    stats = run_statistics(load_results(results_dir).scores()).to_dict()
    tests = [t for t in stats["baselines"]["tests"]
             if t["a"] == "flat-bayesian" and t["metric"] == "hit@1"]
    sig = sum(t["p_adjusted"] < 0.05 for t in tests)
    assert row.split("|")[2].strip().startswith(f"{sig}/{len(tests)} (max p ")
    assert "| A | B | Metric |" in full


def test_the_pairwise_summary_counts_only_the_tests_that_could_run():
    """A comparison whose folds are all identical has no p: it was counted as a loss
    ("0/7" for six tests and one that could not run)."""
    from hibridge.evaluation.report import pairwise_summary_markdown

    tests = [{"a": "flat-bayesian", "metric": "hit@5", "p_adjusted": p}
             for p in (0.01, 0.2, None, float("nan"))]
    row = next(x for x in pairwise_summary_markdown(tests).splitlines()
               if x.startswith("| Flat Bayesian NN |"))
    assert row.split("|")[2].strip() == "1/2 (max p 0.200), 2 not testable"


def test_hit_panels_start_below_the_quartiles_they_compare():
    """Each Hit@k panel's axis starts a step below the lowest lower quartile (floored to 0.05,
    less 0.05; 0 when that is below 0.1) and ends a step above the highest value (ceiled to
    0.05, plus 0.05; at most 1): SPRING's Hit@5 boxes at 0.96-0.99 on a 0-1 axis were one
    tenth of the panel, AMI's Hit@1 at 0.1-0.4 a third."""
    from hibridge.evaluation.report import _panel_range

    # lower quartiles 0.9675 and 0.9325: floor(0.9325 x 20) / 20 = 0.90, less 0.05
    assert _panel_range([np.array([0.96, 0.97, 0.98, 0.99]),
                         np.array([0.92, 0.93, 0.97, 0.99])]) == pytest.approx((0.85, 1.0))
    # top 0.71 -> 0.75 + 0.05; a baseline's 0.82 (not compared) widens it to 0.90
    assert _panel_range([np.array([0.62, 0.70, 0.71])]) == pytest.approx((0.60, 0.80))
    assert _panel_range([np.array([0.62, 0.70, 0.71])],
                        [np.array([0.3, 0.82])]) == pytest.approx((0.60, 0.90))
    # AMI's Hit@1: 0.05 would be below 0.1, so from 0; up to 0.40 + 0.05
    assert _panel_range([np.array([0.12, 0.2, 0.3, 0.4])]) == pytest.approx((0.0, 0.45))
    assert _panel_range([np.array([])]) == (0.0, 1.0)


def test_the_hit_plot_draws_the_prior_and_marks_clipped_folds(tmp_path):
    """The class prior's mean is drawn in every panel and named in the legend; a fold below a
    panel's axis is drawn on its edge and the legend says so (the fabricated majority class
    lies far below our models' Hit@3 and Hit@5)."""
    from hibridge.evaluation.report import plot_hit_boxplots

    r = _fabricated()
    for f in range(10):
        r.add("prior", f, {"hit@1": 0.30, "hit@3": 0.72, "hit@5": 0.85})
    png = plot_hit_boxplots(r, tmp_path / "box.png")
    svg = (tmp_path / "box.svg").read_text()
    assert png is not None and png.is_file()
    assert "class prior's mean" in svg and "fold below the axis" in svg


def _capture_figure(monkeypatch):
    """Keep the figure a plot function saves (to inspect its artists); nothing is written."""
    from hibridge.evaluation import report

    figs = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figs.append(fig) or path)
    return figs


_GRID_MODELS = ("majority", "gillet", "logreg", "flat-deterministic", "flat-bayesian",
                "addressee-first-bayesian")


def _grid_figure(monkeypatch, tmp_path, results=None):
    """The reliability grid's figure and its visible axes: the panels, then the share strips."""
    from hibridge.evaluation.report import SHARE_STRIP, plot_reliability_grid

    pred = _predictions()
    rng = np.random.default_rng(2)
    n = len(pred.fold)
    for m in _GRID_MODELS:  # near-uniform guesses: over-confident
        pred.set_proba(m, np.arange(n), rng.dirichlet(np.ones(10), n))
    # the last one right more often than it says: under-confident
    onehot = np.eye(10)[np.maximum(pred.behaviour, 0)]
    pred.set_proba(_GRID_MODELS[-1], np.arange(n),
                   0.35 * onehot + 0.65 * rng.dirichlet(np.ones(10), n))
    figs = _capture_figure(monkeypatch)
    assert plot_reliability_grid(pred, list(_GRID_MODELS), tmp_path / "grid.png",
                                 results=results) is not None
    fig = figs[0]
    fig.canvas.draw()
    visible = [ax for ax in fig.axes if ax.get_visible()]
    return fig, ([ax for ax in visible if ax.get_label() != SHARE_STRIP]
                 + [ax for ax in visible if ax.get_label() == SHARE_STRIP])


def test_every_column_of_the_reliability_grid_has_x_tick_labels(monkeypatch, tmp_path):
    """Six panels on a 4-column grid: the bottom row's columns 3 and 4 are empty, so the
    strips under the panels above them are their columns' lowest axes and must show the x
    tick labels (each panel has a share strip under it: 12 axes)."""
    fig, axes = _grid_figure(monkeypatch, tmp_path)
    assert len(axes) == 12
    for col in range(4):
        in_col = [ax for ax in axes if ax.get_subplotspec().colspan.start == col]
        lowest = max(in_col, key=lambda ax: ax.get_subplotspec().rowspan.start)
        labels = [t.get_text() for t in lowest.get_xticklabels() if t.get_visible()]
        assert labels and all(labels), (col, labels)


def test_reliability_legend_matches_the_bars_and_the_gap(monkeypatch, tmp_path):
    """Bars = accuracy in one colour per family, each family in the legend with that colour;
    the gap is an unfilled hatched outline (a bar under it keeps its colour), red //// where
    the model is over-confident (the gap stands on the bar: confidence above accuracy) and
    purple \\\\ where under-confident, each with its own legend entry; the ECE is in the
    title, not in a box over the bars."""
    from matplotlib.colors import to_rgba

    from hibridge.evaluation.report import _BLUE, _GREY, _PURPLE, _RED

    fig, axes = _grid_figure(monkeypatch, tmp_path)
    panels = axes[:6]
    legend = fig.legends[0]
    entries = {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles,
                                              strict=True)}
    over, under = ("over-confident: mean confidence above accuracy",
                   "under-confident: accuracy above mean confidence")
    assert list(entries) == ["accuracy: baselines", "accuracy: our models", over, under,
                             "share of points per bin (strip under each panel)",
                             "perfect calibration"]
    for label, colour, ax in (("accuracy: baselines", _GREY, panels[0]),
                              ("accuracy: our models", _BLUE, panels[-1])):
        bar = ax.patches[0]  # the first bars drawn are the accuracy bars
        assert bar.get_facecolor() == pytest.approx(to_rgba(colour, 0.75))
        assert entries[label].get_facecolor() == pytest.approx(bar.get_facecolor())
    for label, colour in ((over, _RED), (under, _PURPLE)):
        gap = entries[label]
        assert gap.get_facecolor()[3] == 0 and gap.get_hatch()
        assert gap.get_edgecolor()[:3] == pytest.approx(to_rgba(colour)[:3])
    assert entries[over].get_hatch() != entries[under].get_hatch()
    for ax in panels:
        hatched = [p for p in ax.patches if p.get_hatch()]
        assert hatched and all(p.get_facecolor()[3] == 0 for p in hatched)
        for p in hatched:  # the hatch says the direction: over-confident = above the bar
            bar = next(b for b in ax.patches[:len(ax.patches) - len(hatched)]
                       if b.get_x() == pytest.approx(p.get_x()))
            above = p.get_y() >= bar.get_height() - 1e-9
            assert p.get_hatch() == entries[over if above else under].get_hatch()
        assert not [t for t in ax.texts if "ECE" in t.get_text()]
        assert "pooled ECE " in ax.get_title() and ", n = " in ax.get_title()


def test_reliability_titles_give_the_tables_fold_mean_ece(monkeypatch, tmp_path):
    """The pooled ECE of the bars differs from the Calibration table's fold mean; a panel
    that prints only one of them reads as a mistake, so with the results both are named."""
    from hibridge.evaluation.names import display_name

    r = _fabricated()  # ECE 0.10 .. 0.19 in every model: mean 0.145, SD 0.0303
    fig, axes = _grid_figure(monkeypatch, tmp_path, results=r)
    stored = {display_name(m).split(" (")[0] for m in r.models()}
    for ax in axes[:6]:
        title = ax.get_title()
        assert "pooled ECE " in title
        if title.split("\n")[0] in stored:
            assert title.endswith("\nfold mean 0.145 (SD 0.030)"), title
        else:  # logreg is not in the fabricated results: no fold mean to print
            assert "fold mean" not in title
    fig, axes = _grid_figure(monkeypatch, tmp_path)
    assert all("fold mean" not in ax.get_title() for ax in axes[:6])


def test_the_share_of_points_is_a_strip_not_on_the_accuracy_axis(monkeypatch, tmp_path):
    """Drawn on the accuracy axis, the share of points (1.0 in one bin for the class prior)
    read as accuracy; it is a bar strip under each panel on its own scale, summing to 1."""
    fig, axes = _grid_figure(monkeypatch, tmp_path)
    panels, strips = axes[:6], axes[6:]
    assert len(strips) == 6
    for ax in panels:
        assert not [ln for ln in ax.get_lines() if ln.get_drawstyle().startswith("steps")]
    for strip in strips:
        heights = [p.get_height() for p in strip.patches]
        assert sum(heights) == pytest.approx(1.0)
        assert strip.get_ylim()[1] == pytest.approx(max(heights) * 1.05)
        assert strip.get_yticklabels()[0].get_text() == f"{max(heights):.0%}"


def test_hit_plot_lines_match_caption_and_legend_and_no_row_is_blank(monkeypatch, tmp_path):
    """The class prior's mean is dashed in the panels, the legend and the caption; the line
    parting baselines from our models is solid (it was the dotted one); a row whose folds all
    lie below a panel's axis (the fabricated majority class: Hit@5 = 0.60) prints its mean."""
    from hibridge.evaluation.names import order_models
    from hibridge.evaluation.report import FIGURE_CAPTIONS, plot_hit_boxplots

    r = _fabricated()
    for f in range(10):
        r.add("prior", f, {"hit@1": 0.30, "hit@3": 0.72, "hit@5": 0.85})
    figs = _capture_figure(monkeypatch)
    plot_hit_boxplots(r, tmp_path / "box.png")
    fig = figs[0]
    legend = fig.legends[0]
    entries = {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles,
                                              strict=True)}
    prior = entries["class prior's mean"]
    assert prior.get_linestyle() == "--"
    caption = FIGURE_CAPTIONS["hit_at_k_boxplot"]
    assert "dashed line = the class prior's mean" in caption and "dotted" not in caption
    for ax in fig.axes:
        # axvline / axhline span the axis: y (or x) data [0, 1] in axes coordinates
        vertical = [ln for ln in ax.get_lines() if list(ln.get_ydata()) == [0, 1]]
        prior_mean = r.summary()["prior"][ax.get_title().replace("Hit@", "hit@")]["mean"]
        assert [ln.get_xdata()[0] for ln in vertical] == [pytest.approx(prior_mean)]
        assert [ln.get_linestyle() for ln in vertical] == ["--"]
        separator = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [0, 1]]
        assert [ln.get_ydata()[0] for ln in separator] == [3.5]  # 3 baselines | ours
        assert [ln.get_linestyle() for ln in separator] == ["-"]
        # exactly the rows with every fold below the axis print their mean (y = row)
        k = ax.get_title().replace("Hit@", "hit@")
        below = {i + 1: f"mean {r.summary()[m][k]['mean']:.3f}"
                 for i, m in enumerate(order_models([m for m in r.models() if m != "gate"]))
                 if (r.values(m, k) < ax.get_xlim()[0]).all()}
        assert {round(t.xy[1]): t.get_text() for t in ax.texts
                if t.get_text().startswith("mean ")} == below
    hit5 = next(ax for ax in fig.axes if ax.get_title() == "Hit@5")
    assert "mean 0.600" in [t.get_text() for t in hit5.texts]  # the majority class


def test_a_mean_over_fewer_folds_says_so(tmp_path):
    # the gate's ROC-AUC is undefined on a one-class fold, and a model can lack a fold: the
    # mean over the others was printed like every other cell
    from hibridge.evaluation.report import metric_table_markdown, table1_latex

    r = _fabricated()
    r.per_fold["gillet"]["hit@1"][3] = float("nan")
    r.per_fold["gate"]["roc_auc"][0] = float("nan")
    vals = np.delete(0.40 + STEP, 3)
    cell = f"{vals.mean():.4f} ({vals.std(ddof=1):.4f}) [9/10 folds]"
    assert cell in _row(table1_markdown(r), "Gillet et al.")
    assert "[9/10 folds]" not in _row(table1_markdown(r), "Flat NN")
    rows = {m: cells for _, m, cells in table1_rows(r)}
    assert rows["gillet"][0].plain() == cell
    assert "[9/10 folds]" in metric_table_markdown(r, ["gate"], ["roc_auc"])
    assert "[9/10 folds]" in table1_latex(r)


def test_report_says_when_another_code_computed_the_numbers(tmp_path, capsys):
    """The report re-renders stored numbers: results of other model code (or of a file that
    did not record it) are flagged in report.md and by `hibridge report`; this code's are not."""
    from hibridge.cli import main
    from hibridge.evaluation.protocol import code_fingerprint

    mine = code_fingerprint()
    for code, stale in ((mine, False), ("0123456789ab", True), ("", True)):
        r = _fabricated()
        r.code = code
        save_results(r, tmp_path)
        assert load_results(tmp_path).code == code  # round trip
        assert main(["report", str(tmp_path), "--quiet"]) == 0
        out = capsys.readouterr().out
        md = (tmp_path / "report.md").read_text()
        assert ("computed by hibridge" in md) is stale
        assert ("note: These numbers were computed" in out) is stale
        if stale:
            assert f"this is hibridge 0.1.0 (model code {mine})" in md
            assert ("model code 0123456789ab" in md) is bool(code)
            assert "did not record" in md or code


def test_results_without_code_take_it_from_the_run_checkpoints(tmp_path):
    """A results.json written before it stored its code reads the code of its run.json (the
    checkpoints' code, refused on resume if it differs); without one it stays unknown."""
    from hibridge.evaluation.report import stale_code_note

    save_results(_fabricated(), tmp_path)
    assert load_results(tmp_path).code == ""
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "run.json").write_text('{"format": 1, "settings": '
                                                       '{"code": "0123456789ab"}}')
    r = load_results(tmp_path)
    assert r.code == "0123456789ab"
    assert "model code 0123456789ab" in stale_code_note(r)
    (tmp_path / "checkpoints" / "run.json").write_text("{not json")
    assert load_results(tmp_path).code == ""


def test_the_best_mean_is_printed_between_the_title_and_the_frame(monkeypatch, tmp_path):
    """The orange value beside the best mean's diamond sat on the next row's box or on the
    baselines | ours line; it is printed in a row of its own under each panel's title."""
    from hibridge.evaluation.report import plot_hit_boxplots

    figs = _capture_figure(monkeypatch)
    plot_hit_boxplots(_fabricated(), tmp_path / "box.png")
    fig = figs[0]
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    said = {}
    for ax in fig.axes:
        (label,) = [t for t in ax.texts if t.get_text().startswith("best mean")]
        said[ax.get_title()] = label.get_text()
        box, frame = label.get_window_extent(renderer), ax.get_window_extent(renderer)
        title = ax.title.get_window_extent(renderer)
        assert frame.y1 <= box.y0 and box.y1 <= title.y0, ax.get_title()
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1
    # hit@1: flat-bayesian 0.60..0.69; hit@3: addressee-first-bayesian 0.90..0.99; hit@5: both
    # 0.90..0.99 ones
    assert said == {"Hit@1": "best mean 0.645", "Hit@3": "best mean 0.945",
                    "Hit@5": "best mean 0.945"}


def test_hit_plot_draws_folds_and_mean_sd_not_boxes(monkeypatch, tmp_path):
    """Quartiles of 5-10 folds misled and a box's median disagreed with the table's mean:
    each row is its folds as dots and the mean with a +-1 SD bar, at the table's numbers; the
    x axis names the metric; the best mean's value is dark and readable; folds below the axis
    are drawn inside it; the legend and caption say what DACT / ADDR mean."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgb
    from matplotlib.patches import PathPatch

    from hibridge.evaluation.report import FIGURE_CAPTIONS, plot_hit_boxplots

    r = _fabricated()
    figs = _capture_figure(monkeypatch)
    plot_hit_boxplots(r, tmp_path / "box.png")
    fig = figs[0]
    summ = r.summary()
    legend = fig.legends[0]
    assert "DACT\u2192ADDR: dialogue act first, then addressee" in legend.get_title().get_text()
    assert "mean \u00b1 1 SD of the folds" in [t.get_text() for t in legend.get_texts()]
    assert "DACT\u2192ADDR: dialogue act first" in FIGURE_CAPTIONS["hit_at_k_boxplot"]
    assert "box" not in FIGURE_CAPTIONS["hit_at_k_boxplot"]
    for ax in fig.axes:
        k = ax.get_title().replace("Hit@", "hit@")
        assert ax.get_xlabel() == f"{ax.get_title()} (share of robot turns, per fold)"
        assert not [p for p in ax.patches if isinstance(p, PathPatch)]  # no boxes
        lo, hi = ax.get_xlim()
        drawn = [m for m in summ if m != "gate" and (r.values(m, k) >= lo).any()]
        # one horizontal SD bar per row with a fold on the axis, mean +- SD of the table
        bars = sorted(tuple(np.round(seg[:, 0], 6)) for c in ax.collections
                      if isinstance(c, LineCollection) for seg in c.get_segments())
        want = sorted((round(summ[m][k]["mean"] - summ[m][k]["sd"], 6),
                       round(summ[m][k]["mean"] + summ[m][k]["sd"], 6)) for m in drawn)
        assert bars == want
        (best,) = [t for t in ax.texts if t.get_text().startswith("best mean")]
        assert best.get_fontsize() >= 7.5 and sum(to_rgb(best.get_color())) < 0.6
        for c in ax.collections:  # every fold marker inside the axis, triangles included
            offsets = c.get_offsets()
            if len(offsets) and not isinstance(c, LineCollection):
                assert (offsets[:, 0] > lo).all() and (offsets[:, 0] <= hi).all()


def test_gate_roc_names_the_classes_and_both_aucs(monkeypatch, tmp_path):
    """The ROC's axes name the positive class, the title the class sizes; no shading under
    the curve; the operating point says its TPR / FPR (worked out here from the
    predictions); the legend gives the table's fold mean AUC and the pooled one."""
    from sklearn.metrics import roc_auc_score

    from hibridge.evaluation.report import plot_gate_roc

    pred, r = _predictions(), _fabricated()  # gate roc_auc 0.85 .. 0.94: mean 0.895
    figs = _capture_figure(monkeypatch)
    assert plot_gate_roc(pred, tmp_path / "roc.png", results=r) is not None
    (ax,) = figs[0].axes
    assert ax.get_xlabel() == "silent turns predicted speak (FPR)"
    assert ax.get_ylabel() == "speak turns predicted speak (TPR)"
    n_speak, n_silent = int((pred.speak == 1).sum()), int((pred.speak == 0).sum())
    assert f"n = {n_speak} speak / {n_silent} silent turns" in ax.get_title()
    assert not ax.collections  # fill_between made a PolyCollection
    said = pred.p_speak >= 0.5
    tpr = (said & (pred.speak == 1)).sum() / n_speak
    fpr = (said & (pred.speak == 0)).sum() / n_silent
    assert [t.get_text() for t in ax.texts] == [f"TPR {tpr:.2f}\nFPR {fpr:.2f}"]
    pooled = roc_auc_score(pred.speak, pred.p_speak)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0] == f"speak gate: AUC 0.895 \u00b1 0.030 fold mean,\n{pooled:.3f} pooled"
    figs.clear()
    plot_gate_roc(pred, tmp_path / "roc.png")
    assert figs[0].axes[0].get_legend().get_texts()[0].get_text() == (
        f"speak gate: AUC {pooled:.3f} pooled")


@pytest.mark.parametrize(("folds", "said"), [
    (5, "here N = 6 models x 5 folds = 30, residual df 30 - 6 cells = 24"),
    (10, "here N = 6 models x 10 folds = 60, residual df 60 - 6 cells = 54")])
def test_the_factorial_text_gives_this_runs_n_and_residual_df(folds, said):
    """The text had "54 for 6 models x 10 folds" hard-coded: a 5-fold run has N = 30 and a
    residual df of 24, which its own ANOVA rows print."""
    from hibridge.evaluation.report import statistics_markdown

    full = _fabricated()
    r = Results(settings={"folds": folds})
    for m in full.models():
        for f in range(folds):
            r.add(m, f, {k: float(full.values(m, k)[f]) for k in full.metrics(m)})
    md = statistics_markdown(run_statistics(r.scores()).to_dict())
    assert said in md
    assert "54 for 6 models" not in md
    hit1 = next(line for line in md.splitlines() if line.startswith("| inference |"))
    assert hit1.split("|")[3].strip() == said.rsplit(" = ", 1)[1]  # the table's df resid.


@pytest.mark.parametrize("p, text", [(0.0496, "0.0496"), (0.0504, "0.0504"), (0.05, "0.050"),
                                     (0.00996, "0.00996"), (0.0012, "0.0012"), (0.0009, "<.001"),
                                     (0.123, "0.123"), (0.0449, "0.045"), (None, "n/a")])
def test_a_p_value_beside_a_star_never_rounds_onto_its_cut_off(p, text):
    """stars(0.0496) is "*" and stars(0.0504) is "": both printed "0.050" before."""
    from hibridge.evaluation.report import _p

    assert _p(p) == text
