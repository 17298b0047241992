"""Render a results directory into a publishable report.

``render_report(dir)`` reads ``results.json`` (and ``predictions.npz`` when present) and writes

* ``report.md`` - the paper's Table-1 layout (baselines, then ours; Hit@1/3/5 as mean with the
  SD in parentheses; stars for "significantly better than all baselines"; best per column in
  bold), then the gate, end-to-end, calibration and head-accuracy tables, the statistics
  (pairwise tests, ANOVA / Scheirer-Ray-Hare, post hoc), settings that differ from the paper,
  timings, and links to the figures;
* ``table.tex`` - Table 1 as a booktabs LaTeX table;
* ``plots/hit_at_k_boxplot`` (per-fold dots, mean +- SD), ``plots/reliability_grid`` (one
  panel per behaviour model) and ``plots/gate_roc`` (the last two need ``predictions.npz``),
  each as a 300 dpi PNG, a PDF and an SVG (vector, for a paper); PDF and SVG carry no date,
  so equal results give equal files.
  ``report.md`` embeds the PNGs and links the vector files.

"Best" is decided on the values as displayed (4 decimals), so two models that print the same
number are both bold; lower is better for ECE, Brier and NLL. Plots use matplotlib's Agg canvas
directly (no pyplot global state), so rendering works headless and inside a server.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hibridge import __version__
from hibridge._atomic import atomic_write_bytes, atomic_write_text
from hibridge._plotting import step_above, step_below
from hibridge.evaluation import names as N
from hibridge.evaluation.metrics import ECE_BINS, reliability_curve
from hibridge.evaluation.results import Predictions, Results, load_predictions, load_results
from hibridge.evaluation.statistics import compare_paired_with_baselines, run_statistics
from hibridge.progress import ProgressCallback, ticker

DECIMALS = 4
PLOTS_DIR = "plots"


def _fmt(v: float | None, decimals: int = DECIMALS) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.{decimals}f}"


#: The significance levels the stars stand for (``statistics.stars``): a p printed beside a
#: star must not round onto or across one of them.
_CUTS = (0.05, 0.01, 0.001)


def _p(v: float | None) -> str:
    """A p-value at 3 decimals, or 4 significant digits where 3 decimals would round it onto a
    cut-off (0.0496 is "0.0496", not "0.050" beside a star that says p < .05)."""
    if v is None or not np.isfinite(v):
        return "n/a"
    if v < 0.001:
        return "<.001"
    text = f"{v:.3f}"
    return f"{v:.4g}" if float(text) in _CUTS and v != float(text) else text


def _num(v: float | None) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.3g}"


def _df(v: float | None) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return str(int(v)) if float(v).is_integer() else f"{v:.2f}"


def _stars(stats: Mapping[str, Any], model: str, metric: str) -> str:
    try:
        return str(stats["baselines"]["stars"][model][metric]["stars"])
    except (KeyError, TypeError):
        return ""


def statistics_of(results: Results) -> dict[str, Any]:
    """The stored statistics, or - for a results file without them (assembled by hand) - the
    statistics computed from its per-fold numbers. Stored statistics of an older hibridge
    without the paired tests get those computed from the per-fold numbers too."""
    if not any(N.is_proposed(m) for m in results.models()):
        return dict(results.statistics)
    if not results.statistics:
        return run_statistics(results.scores()).to_dict()
    out = dict(results.statistics)
    if "paired" not in out:  # the same comparisons and family as the stored tests
        stored = out.get("baselines") or {}
        tests = stored.get("tests") or []
        scores = results.scores()
        names = [m for m in scores if m != N.GATE]  # run_statistics' split, without tests
        proposed = list(dict.fromkeys(t["a"] for t in tests)) or [
            m for m in names if N.is_proposed(m)]
        baselines = list(dict.fromkeys(t["b"] for t in tests)) or [
            m for m in names if not N.is_proposed(m)]
        out["paired"] = [t.to_dict() for t in compare_paired_with_baselines(
            scores, proposed, baselines, family=stored.get("family", "all"))]
    return out


def best_models(results: Results, models: Sequence[str], metric: str) -> set[str]:
    """Models with the best displayed mean of ``metric`` (highest, or lowest for calibration
    metrics); ties at the displayed precision are all best. Empty when fewer than two models
    have a value or all of them tie (bold would single out nothing)."""
    summ = results.summary()
    vals = {}
    for m in models:
        s = summ.get(m, {}).get(metric)
        if s is not None and np.isfinite(s["mean"]):
            vals[m] = round(float(s["mean"]), DECIMALS)
    if len(vals) < 2 or len(set(vals.values())) == 1:
        return set()  # nothing to single out
    best = min(vals.values()) if metric in N.LOWER_IS_BETTER else max(vals.values())
    return {m for m, v in vals.items() if v == best}


def _folds_note(n: int | None, n_folds: int) -> str:
    """`` [9/10 folds]`` when a mean is over fewer folds than the run has (a fold where the
    metric is undefined, e.g. ROC-AUC of a one-class fold, or a fold the model lacks), so it
    is never read as comparable to its neighbours without saying so; empty otherwise."""
    return f" [{n}/{n_folds} folds]" if n is not None and n < n_folds else ""


def _cell(results: Results, model: str, metric: str, bold: bool, star: str) -> str:
    s = results.summary().get(model, {}).get(metric)
    if s is None or not np.isfinite(s["mean"]):
        return "n/a"
    mean = _fmt(s["mean"])
    mean = f"**{mean}**" if bold else mean
    sup = f"<sup>{star}</sup>" if star else ""
    return f"{mean}{sup} ({_fmt(s['sd'])}){_folds_note(int(s['n']), results.n_folds)}"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    out = [line(header), "|" + "|".join("---" for _ in header) + "|"]
    out += [line(r) for r in rows]
    return "\n".join(out)


def _behaviour_models(results: Results) -> list[str]:
    return N.order_models([m for m in results.models() if m != N.GATE])


@dataclass(frozen=True)
class Table1Cell:
    """One Table-1 cell: mean and SD (None when the model has no value), stars, best flag,
    and the folds the mean is over (``n`` of the run's ``n_folds``)."""

    mean: float | None
    sd: float | None
    stars: str
    best: bool
    n: int | None = None
    n_folds: int = 0

    def plain(self) -> str:
        """``0.6450*** (0.0303)`` - for terminals and plain text (`` [9/10 folds]`` after it
        when some folds have no value)."""
        if self.mean is None:
            return "n/a"
        return (f"{_fmt(self.mean)}{self.stars} ({_fmt(self.sd)})"
                f"{_folds_note(self.n, self.n_folds)}")


def table1_rows(results: Results, statistics: Mapping[str, Any] | None = None,
                metrics: Sequence[str] = N.HIT_METRICS
                ) -> list[tuple[str, str, list[Table1Cell]]]:
    """Table 1 as data: (group "Baselines"/"Ours", model name, one cell per metric), in the
    report's order. Renderers (Markdown, LaTeX, the CLI's rich table) all start from this."""
    stats = statistics if statistics is not None else statistics_of(results)
    models = [m for m in _behaviour_models(results)
              if any(k in results.metrics(m) for k in metrics)]
    best = {k: best_models(results, models, k) for k in metrics}
    summ = results.summary()
    out = []
    for m in models:
        cells = []
        for k in metrics:
            s = summ.get(m, {}).get(k)
            ok = s is not None and np.isfinite(s["mean"])
            cells.append(Table1Cell(float(s["mean"]) if ok else None,  # type: ignore[index]
                                    float(s["sd"]) if ok else None,  # type: ignore[index]
                                    _stars(stats, m, k), m in best[k],
                                    int(s["n"]) if ok else None,  # type: ignore[index]
                                    results.n_folds))
        out.append(("Ours" if N.is_proposed(m) else "Baselines", m, cells))
    return out


def table1_markdown(results: Results, statistics: Mapping[str, Any] | None = None,
                    metrics: Sequence[str] = N.HIT_METRICS) -> str:
    """The paper's Table 1 as Markdown: Group | Model | Hit@1 | Hit@3 | Hit@5."""
    rows, last_group = [], None
    for group, m, cells in table1_rows(results, statistics, metrics):
        label = group if group != last_group else ""
        last_group = group
        rows.append([label, N.display_name(m)] + [
            _cell(results, m, k, c.best, c.stars) for k, c in zip(metrics, cells, strict=True)])
    header = ["", "Model"] + [k.replace("hit@", "Hit@") for k in metrics]
    return _md_table(header, rows)


def metric_table_markdown(results: Results, models: Sequence[str], metrics: Sequence[str],
                          headers: Sequence[str] | None = None) -> str:
    """A mean (SD) table with the best value per column in bold."""
    best = {k: best_models(results, models, k) for k in metrics}
    rows = [[N.display_name(m)] + [_cell(results, m, k, m in best[k], "") for k in metrics]
            for m in models]
    return _md_table(["Model", *(headers or metrics)], rows)


def _tex(s: str) -> str:
    rep = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
           "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}"}
    out = "".join(rep.get(c, c) for c in s)
    return out.replace("\u2192", r"$\rightarrow$")


def table1_latex(results: Results, statistics: Mapping[str, Any] | None = None,
                 metrics: Sequence[str] = N.HIT_METRICS, caption: str | None = None) -> str:
    """Table 1 as a booktabs table (mean row, SD row in parentheses, stars as superscripts)."""
    stats = statistics if statistics is not None else statistics_of(results)
    models = [m for m in _behaviour_models(results)
              if any(k in results.metrics(m) for k in metrics)]
    best = {k: best_models(results, models, k) for k in metrics}
    summ = results.summary()
    cap = caption or (
        "Offline evaluation: mean Hit@k (standard deviation in parentheses) over the folds; "
        "bold marks the best result per column. $^{*}p<.05$, $^{**}p<.01$, $^{***}p<.001$ "
        "(one-sided Welch's $t$-test, or Mann--Whitney $U$ where normality was rejected; "
        "Benjamini--Hochberg corrected): the model significantly outperforms all "
        "baselines, reflecting the least significant comparison.")
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{cap}}}",
             r"\label{tab:offline_results}", r"\begin{tabular}{l" + "c" * len(metrics) + "}",
             r"\toprule",
             "Model & " + " & ".join(k.replace("hit@", "Hit@") for k in metrics) + r" \\",
             r"\midrule"]
    last_group = None
    for m in models:
        group = "Ours" if N.is_proposed(m) else "Baselines"
        if group != last_group:
            if last_group is not None:
                lines.append(r"\midrule")
            lines.append(rf"\multicolumn{{{len(metrics) + 1}}}{{l}}{{\textit{{{group}}}}} \\")
            last_group = group
        means, sds = [], []
        for k in metrics:
            s = summ.get(m, {}).get(k)
            if s is None or not np.isfinite(s["mean"]):
                means.append("n/a")
                sds.append("")
                continue
            v = _fmt(s["mean"])
            v = rf"\textbf{{{v}}}" if m in best[k] else v
            st = _stars(stats, m, k)
            means.append(v + (rf"$^{{{st}}}$" if st else ""))
            sds.append(f"({_fmt(s['sd'])})" + _tex(_folds_note(int(s["n"]), results.n_folds)))
        lines.append(_tex(N.display_name(m)) + " & " + " & ".join(means) + r" \\")
        lines.append(" & " + " & ".join(sds) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


# -- statistics sections --------------------------------------------------------------------


def _unadjusted(t: Mapping[str, Any]) -> bool:
    """A test no multiple-comparison correction applies to. Results written before the
    ``correction`` field copied p into ``p_adjusted`` for the Bayesian vs deterministic post
    hoc tests; their family names them."""
    if "correction" in t:
        return t["correction"] == "none"
    return str(t.get("family", "")).startswith("post hoc inference")


def _pairwise_rows(tests: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    rows = []
    for t in tests:
        test = {"welch": "Welch t", "mann-whitney": "Mann-Whitney U"}.get(t.get("test") or "",
                                                                         "not applicable")
        adj = "unadjusted" if _unadjusted(t) and t.get("p_value") is not None else \
            _p(t.get("p_adjusted"))
        es = t.get("effect_size")
        kind = {"cohen_d_av": "d", "rank_biserial": "r"}.get(t.get("effect_size_name") or "")
        effect = f"{kind} = {_num(es)}" if kind and es is not None else "n/a"
        rows.append([N.display_name(t["a"]), N.display_name(t["b"]), t["metric"], test,
                     _num(t.get("statistic")), _p(t.get("p_value")), adj, effect,
                     t.get("alternative", ""), t.get("reason", "")])
    return rows


_PAIR_HEADER = ["A", "B", "Metric", "Test", "Statistic", "p", "p adj. (BH)", "Effect size",
                "Alternative", "Why"]
_PAIRED_HEADER = ["A", "B", "Metric", "Folds", "Mean A - B", "SD of A - B", "t (df)", "p",
                  "p adj. (BH)", "Why"]
_PAIRED_NOTE = ("The tests above treat each model's folds as an independent sample, as the "
                "paper does, although every model is scored on the same folds and the "
                "training parts of the folds overlap. Here the same comparisons are paired fold "
                "by fold, with the variance of the differences corrected for the overlap "
                "(Nadeau and Bengio's corrected resampled t-test: t = mean(d) / sqrt((1/k + "
                "1/(k - 1)) var(d)) on k folds, k - 1 df, one-sided, BH over these tests). "
                "Pairing removes the folds' shared difficulty; the correction makes the test "
                "more cautious than a plain paired t-test. Reported only: the stars follow the "
                "paper's tests.")


def _paired_rows(tests: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    rows = []
    for t in tests:
        stat = "n/a" if t.get("statistic") is None else f"{_num(t['statistic'])} ({t['df']})"
        rows.append([N.display_name(t["a"]), N.display_name(t["b"]), t["metric"],
                     str(t.get("n", 0)), _num(t.get("mean_diff")), _num(t.get("sd_diff")),
                     stat, _p(t.get("p_value")), _p(t.get("p_adjusted")),
                     t.get("reason", "")])
    return rows


_EFFECT_NOTE = ("Effect size: d = Cohen's d of a Welch test, (mean A - mean B) / "
                "sqrt((SD A^2 + SD B^2) / 2); r = rank-biserial correlation of a Mann-Whitney "
                "test, 2U / (n A n B) - 1 (share of fold pairs A wins minus the share it loses).")


def _factorial_sizes(factorial: Mapping[str, Any]) -> str:
    """This run's N, cells and residual df of the factorial analysis, in words (the text had
    the paper's 54 = 6 x 10 - 6 hard-coded, wrong for a 5-fold run). From the first metric
    analysed; a metric with undefined folds has its own N in its line."""
    for fr in factorial.values():
        counts = [int(c) for c in (fr.get("cells") or {}).values() if int(c) > 0]
        n = int(fr.get("n") or 0)
        if not counts or not n:
            continue
        resid = next((e.get("df_resid") for e in fr.get("anova", [])
                      if e.get("df_resid") is not None), None)
        folds = (f"{counts[0]} folds" if len(set(counts)) == 1
                 else f"{min(counts)}-{max(counts)} folds")
        sizes = f"here N = {len(counts)} models x {folds} = {n}"
        if resid is not None:
            sizes += f", residual df {n} - {n - int(resid)} cells = {_df(resid)}"
        return sizes
    return "not computed here"


def statistics_markdown(stats: Mapping[str, Any]) -> str:
    """The statistics sections of ``report.md`` from ``StatisticsReport.to_dict()``."""
    if not stats:
        return "No statistics were computed (need proposed models and baselines).\n"
    out = [f"Rule: {stats.get('rule', '')}", ""]
    for note in stats.get("notes", []):
        out.append(f"- {note}")
    tests = stats.get("baselines", {}).get("tests", [])
    out += ["", "### Proposed models vs baselines", ""]
    if tests:
        alpha = float(stats.get("alpha", 0.05) or 0.05)
        out += [f"Summary: baselines each model beats significantly (one-sided, BH-adjusted "
                f"p < {alpha:g}) out of those compared, and the largest adjusted p.", "",
                pairwise_summary_markdown(tests, alpha), "", "All comparisons:", "",
                _md_table(_PAIR_HEADER, _pairwise_rows(tests)), "", _EFFECT_NOTE]
    else:
        out.append("No comparisons.")
    paired = stats.get("paired") or []
    if paired:
        alpha = float(stats.get("alpha", 0.05) or 0.05)
        out += ["", "### Paired on the same folds, corrected for overlapping training sets "
                "(not in the paper)", "", _PAIRED_NOTE, "",
                f"Summary: baselines each model beats (paired, corrected, BH-adjusted p < "
                f"{alpha:g}) out of those compared, and the largest adjusted p.", "",
                pairwise_summary_markdown(paired, alpha), "", "All paired comparisons:", "",
                _md_table(_PAIRED_HEADER, _paired_rows(paired))]
    out += ["", "### Factorial analysis (inference x structure)", "",
            "One observation per (proposed model, fold), so N = models x folds and the residual "
            f"df is N - cells ({_factorial_sizes(stats.get('factorial', {}))}; the paper's F "
            "tests had 54: 6 models x 10 folds - 6); type II sums "
            "of squares. As in the paper, the folds are treated as "
            "independent samples although every model is tested on the same folds (the same "
            "holds for the pairwise tests).", ""]
    for metric, fr in stats.get("factorial", {}).items():
        out.append(f"**{metric}**: ")
        if not fr.get("applicable"):
            out[-1] += f"not applicable ({fr.get('reason', '')})."
            out.append("")
            continue
        method = "ANOVA" if fr["method"] == "anova" else "Scheirer-Ray-Hare"
        out[-1] += (f"{method} chosen ({fr.get('reason', '')}; Shapiro-Wilk on residuals "
                    f"p = {_p(fr.get('shapiro_residuals_p'))}, Levene across cells "
                    f"p = {_p(fr.get('levene_p'))}; N = {fr.get('n')}).")
        out.append("")
        rows = []
        srh = {e["name"]: e for e in fr.get("srh", [])}
        for e in fr.get("anova", []):
            h = srh.get(e["name"], {})
            rows.append([e["name"], _df(e.get("df")), _df(e.get("df_resid")),
                         _num(e.get("statistic")), _p(e.get("p_value")), _num(e.get("eta_sq")),
                         _num(h.get("statistic")), _p(h.get("p_value")), _num(h.get("eta_sq"))])
        out.append(_md_table(["Effect", "df", "df resid.", "F", "p (ANOVA)", "partial η²",
                              "H", "p (SRH)", "η² (ranks)"], rows))
        out.append("")
    ph = stats.get("post_hoc", [])
    out += ["### Post hoc comparisons", ""]
    if ph:
        out += ["Run for a significant main effect only. Bayesian vs deterministic within each "
                "structure: one-sided, unadjusted (the paper corrects only the architecture "
                "comparisons); the three structure pairs within each inference: two-sided, "
                "BH over the three.", ""]
    out.append(_md_table(_PAIR_HEADER, _pairwise_rows(ph)) + "\n\n" + _EFFECT_NOTE if ph else
               "None: no main effect was significant.")
    return "\n".join(out) + "\n"


# -- plots ------------------------------------------------------------------------------------


#: Resolution of the PNG figures (print quality).
PNG_DPI = 300
#: Every figure is written in these formats (PNG for the Markdown report, PDF/SVG for papers).
FIGURE_FORMATS: tuple[str, ...] = ("png", "pdf", "svg")
#: A paper-like style: readable at column width, no chart junk.
_STYLE: dict[str, Any] = {
    "font.size": 9, "axes.titlesize": 9.5, "axes.labelsize": 9, "xtick.labelsize": 8,
    "ytick.labelsize": 8, "legend.fontsize": 7.5, "axes.spines.top": False,
    "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.25, "grid.linewidth": 0.6,
    "svg.hashsalt": "hibridge", "svg.fonttype": "none", "pdf.fonttype": 42,
}
_BLUE, _ORANGE, _GREY, _RED = "#3b6ea8", "#e08a2c", "#8c8c8c", "#c44e52"
_PURPLE = "#6a3d9a"


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> Path:
    """Write ``path`` (the PNG, 300 dpi) and its PDF and SVG siblings; return the PNG path."""
    import matplotlib

    meta = {"png": {"Software": None}, "pdf": {"CreationDate": None, "Producer": None},
            "svg": {"Date": None}}
    with matplotlib.rc_context({"svg.hashsalt": "hibridge"}):
        for fmt in FIGURE_FORMATS:
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=PNG_DPI, metadata=meta[fmt])
            atomic_write_bytes(path.with_suffix(f".{fmt}"), buf.getvalue())
    return path.with_suffix(".png")


def figure_files(png: Path) -> list[Path]:
    """The files of one figure (PNG, PDF, SVG)."""
    return [png.with_suffix(f".{fmt}") for fmt in FIGURE_FORMATS]


def _styled(fn: Any) -> Any:
    """Run a plotting function under the report's matplotlib style."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        import matplotlib

        with matplotlib.rc_context(_STYLE):
            return fn(*args, **kwargs)

    return wrapper


def _panel_range(refs: Sequence[np.ndarray], everything: Sequence[np.ndarray] | None = None
                 ) -> tuple[float, float]:
    """x-limits of one Hit@k panel: a grid step below the lowest lower quartile in ``refs``
    (0 when that is 0.1 or less) to a step above the highest value in ``everything`` (default
    ``refs``; at most 1); see :mod:`hibridge._plotting`."""
    q1 = [float(np.quantile(v, 0.25)) for v in refs if v.size]
    top = [float(np.max(v)) for v in (refs if everything is None else everything) if v.size]
    if not q1:
        return 0.0, 1.0
    lo = step_below(min(q1))
    return (0.0 if lo <= 0.1 else lo), min(1.0, step_above(max(top)))


#: The class prior's mean in the Hit@k panels: dashed (the caption and legend say so).
_PRIOR_DASH = (0, (4, 2))
#: What the structure abbreviations in the model names mean (figure legend and captions).
#: Offset (in rows) of the mean +-1 SD bar below its row's fold dots.
_MEAN_DY = 0.16
STRUCTURE_NOTE = ("DACT\u2192ADDR: dialogue act first, then addressee; "
                  "ADDR\u2192DACT: addressee first, then dialogue act")


def _hit_axis_label(metric: str) -> str:
    """The x label of a Hit@k panel: what the number is a share of."""
    return f"{metric.replace('hit@', 'Hit@')} (share of robot turns, per fold)"


@_styled
def plot_hit_boxplots(results: Results, path: Path,
                      metrics: Sequence[str] = N.HIT_METRICS) -> Path | None:
    """One panel per Hit@k, one row per model: every fold as a dot and the mean with a
    +-1 SD bar (what the tables print as mean (SD); quartiles of 5-10 folds misled, and a
    box's median disagreed with the table's mean). Baselines grey, our models blue, the best
    mean per panel an orange diamond with its value between the title and the frame, the
    class prior's mean as a dashed line (issue 9's Hit@5 bar; the baselines and our models
    are parted by a thin solid line). Each panel's axis starts just below the lower
    quartiles of our models' and the class prior's folds (:func:`_panel_range`): Hit@3 and
    Hit@5 of every useful model sit in the top tenth of [0, 1], where a common 0-1 axis hid
    their differences. Fold values below the axis are drawn just inside its edge as open
    triangles; a row whose mean lies below it prints its mean beside them. The file
    keeps its old name (``hit_at_k_boxplot``) so links to it stay valid."""
    from matplotlib.lines import Line2D

    models = [m for m in _behaviour_models(results) if any(k in results.metrics(m)
                                                           for k in metrics)]
    if not models:
        return None
    fig = _figure(2.35 * len(metrics) + 1.9, 0.27 * len(models) + 1.45)
    # room between the panels: each has its own x range, and the last tick label of one ran
    # into the first of the next ("0.950.80")
    fig.get_layout_engine().set(wspace=0.08)
    axes = fig.subplots(1, len(metrics), sharey=True, squeeze=False)[0]
    labels = [N.display_name(m) for m in models]
    ys = np.arange(1, len(models) + 1)
    summ = results.summary()
    handles: dict[str, Any] = {}
    marked_best = False
    for i, (ax, k) in enumerate(zip(axes, metrics, strict=True)):
        data = []
        for m in models:
            v = results.values(m, k)
            data.append(v[np.isfinite(v)])
        refs = [v for m, v in zip(models, data, strict=True)
                if N.is_proposed(m) or m == "prior"]
        lo, hi = _panel_range(refs or data, data)  # data holds refs too
        rng = np.random.default_rng(0)
        margin = 0.012 * (hi - lo)
        stats = [summ.get(m, {}).get(k, {}) for m in models]
        means = [s.get("mean", np.nan) for s in stats]
        best = int(np.nanargmax(means)) if np.isfinite(means).any() else -1
        for j, (y, v, s, m) in enumerate(zip(ys, data, stats, models, strict=True)):
            colour = _BLUE if N.is_proposed(m) else _GREY
            # dots in the upper half of the row, the mean bar in the lower: on one line the
            # bar hid the dots
            jitter = y - 0.1 + rng.uniform(-0.09, 0.09, v.size)
            inside = v >= lo
            ax.scatter(v[inside], jitter[inside], s=7, color=colour, alpha=0.8,
                       edgecolors="#333333", linewidths=0.3, zorder=3)
            if (~inside).any():
                handles["clipped"] = ax.scatter(
                    np.full(int((~inside).sum()), lo + 3 * margin), jitter[~inside], s=14,
                    marker="<", facecolors="none", edgecolors="black", linewidths=0.6,
                    zorder=3, label="fold below the axis")
            mean, sd = s.get("mean", np.nan), s.get("sd", np.nan)
            if np.isfinite(mean) and mean < lo:  # its marker would be cut off: say it
                ax.annotate(f"mean {mean:.3f}", (lo + 3 * margin, y + _MEAN_DY), xytext=(5, 0),
                            textcoords="offset points", ha="left", va="center", fontsize=6.5,
                            color="#333333", zorder=5)
            elif np.isfinite(mean):
                ax.errorbar([mean], [y + _MEAN_DY], xerr=[sd] if np.isfinite(sd) else None,
                            fmt="D" if j == best else "|", color="black",
                            markerfacecolor=_ORANGE if j == best else "black",
                            markeredgecolor="black" if j == best else "black",
                            markersize=5 if j == best else 9, markeredgewidth=0.6
                            if j == best else 1.6, elinewidth=1.0, capsize=2.5, zorder=4)
        if "prior" in models and np.isfinite(means[models.index("prior")]):
            handles["prior"] = ax.axvline(means[models.index("prior")], color=_GREY,
                                          linewidth=0.9, linestyle=_PRIOR_DASH, zorder=1,
                                          label="class prior's mean")
        if best >= 0:
            marked_best = True
            # in a row of its own between the title and the frame: beside the diamond it sat
            # on the next row's dots or on the baselines | ours line
            ax.annotate(f"best mean {means[best]:.3f}", (0.5, 1.0), xycoords="axes fraction",
                        xytext=(0, 3), textcoords="offset points", ha="center", va="bottom",
                        fontsize=7.5, color="#222222", zorder=5)
        ax.set_title(k.replace("hit@", "Hit@"), pad=15)
        ax.set_xlim(lo, hi + margin)  # a fold at the top drawn whole, not cut by the frame
        ax.set_xlabel(_hit_axis_label(k), fontsize=8)
        ax.set_yticks(ys, labels)
        ax.grid(axis="y", visible=False)
        if i == 0:
            ax.set_ylim(len(models) + 0.6, 0.4)
        else:
            ax.tick_params(axis="y", left=False)
    n_base = sum(not N.is_proposed(m) for m in models)
    if 0 < n_base < len(models):
        for ax in axes:
            ax.axhline(n_base + 0.5, color="#bbbbbb", linewidth=0.7, linestyle="-",
                       zorder=0)
    legend = [Line2D([], [], marker="o", linestyle="none", color=_GREY, markeredgecolor="#333333",
                     markeredgewidth=0.3, markersize=3.5, label="one fold"),
              Line2D([], [], marker="|", linestyle="-", color="black", markersize=7,
                     markeredgewidth=1.6, linewidth=1.0, label="mean \u00b1 1 SD of the folds")]
    if marked_best:
        legend.append(Line2D([], [], marker="D", linestyle="none", markerfacecolor=_ORANGE,
                             markeredgecolor="black", markeredgewidth=0.6, markersize=4,
                             label="best mean in the panel"))
    legend += [handles[key] for key in ("prior", "clipped") if key in handles]
    fig.legend(handles=legend, loc="outside lower center", ncols=len(legend),
               frameon=False, fontsize=7.5, title=STRUCTURE_NOTE, title_fontsize=7.5)
    return _save(fig, path)


def plot_reliability(pred: Predictions, model: str, path: Path, bins: int = ECE_BINS
                     ) -> Path | None:
    """Reliability diagram (accuracy vs confidence per bin) of one model's out-of-fold
    predictions on the labelled decision points."""
    proba = pred.proba.get(model)
    if proba is None:
        return None
    rows = (pred.behaviour >= 0) & np.isfinite(proba).all(axis=1)
    if not rows.any():
        return None
    curve = reliability_curve(proba[rows], pred.behaviour[rows], bins)
    n = curve.count.sum()
    used = curve.count > 0
    ece = float((curve.count[used] * np.abs(curve.accuracy[used] - curve.confidence[used])
                 ).sum() / n)
    fig = _figure(4.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    width = 1.0 / bins
    centers = curve.edges[:-1] + width / 2
    ax.bar(centers[used], curve.accuracy[used], width=width * 0.9, alpha=0.7,
           label="accuracy", edgecolor="black")
    ax.plot(curve.confidence[used], curve.accuracy[used], "o", color="C1", label="mean conf.")
    ax.plot([0, 1], [0, 1], "--", color="grey", label="perfect calibration")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("confidence (top-1 probability)")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{N.display_name(model)} (pooled out-of-fold)\nECE = {ece:.4f} (n = {int(n)})")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


#: How the reliability grid draws the gap between a bin's accuracy and its mean confidence:
#: an outline with a hatch and no fill, so a bar keeps its colour where the gap overlaps it.
#: Over-confident bins (mean confidence above accuracy: the gap stands on the bar) are red
#: with "////", under-confident ones (accuracy above confidence: the gap is the bar's top)
#: purple with "\\\\", so the legend can say which is which.
_OVER_STYLE: dict[str, Any] = {"facecolor": "none", "edgecolor": _RED, "hatch": "////",
                               "linewidth": 0.6}
_UNDER_STYLE: dict[str, Any] = {"facecolor": "none", "edgecolor": _PURPLE, "hatch": "\\\\\\\\",
                                "linewidth": 0.6}
_OVER_LABEL = "over-confident: mean confidence above accuracy"
_UNDER_LABEL = "under-confident: accuracy above mean confidence"
_SHARE_LABEL = "share of points per bin (strip under each panel)"
#: Bar colour of each family in the reliability grid and its legend label.
_FAMILY = {True: (_BLUE, "accuracy: our models"), False: (_GREY, "accuracy: baselines")}
#: ``Axes.get_label()`` of the share strips (tests and the layout tell them from the panels).
SHARE_STRIP = "share strip"


def _ece_title(model: str, pooled: float, n: int, results: Results | None) -> str:
    """A reliability panel's title: the pooled ECE (that of the bars) and, when the results
    have it, the fold mean (SD) of the report's Calibration table, both named, so the two
    numbers are not read as one of them being wrong."""
    title = N.display_name(model).replace(" (", "\n(") + f"\npooled ECE {pooled:.3f}, n = {n}"
    s = None if results is None else results.summary().get(model, {}).get("ece")
    if s is not None and np.isfinite(s["mean"]):
        sd = f" (SD {s['sd']:.3f})" if np.isfinite(s["sd"]) else ""
        title += f"\nfold mean {s['mean']:.3f}{sd}"
    return title


@_styled
def plot_reliability_grid(pred: Predictions, models: Sequence[str], path: Path,
                          bins: int = ECE_BINS, results: Results | None = None) -> Path | None:
    """Reliability diagrams of every behaviour model in ONE figure (a panel per model, shared
    axes): accuracy per confidence bin (bars; grey = baselines, blue = our models), the gap
    between a bin's accuracy and its mean confidence (an unfilled hatched outline, red when
    over-confident, purple when under-confident: a bar keeps its colour under it), the
    diagonal, and the pooled ECE and n in the panel's title (a box inside the panel hid bars)
    with the fold mean (SD) of ``results`` beside it, as the Calibration table prints it.
    The share of points per bin is drawn in a thin strip under each panel, on its own scale:
    drawn on the accuracy axis it read as accuracy. The legend is built from the drawn
    artists, one accuracy entry per family present. The bottom-most strip of every column
    carries its x tick labels, also when the last row is not full."""
    panels = []
    for m in models:
        proba = pred.proba.get(m)
        if proba is None:
            continue
        rows = (pred.behaviour >= 0) & np.isfinite(proba).all(axis=1)
        if rows.any():
            panels.append((m, reliability_curve(proba[rows], pred.behaviour[rows], bins)))
    if not panels:
        return None
    ncols = min(4, len(panels))
    nrows = -(-len(panels) // ncols)
    fig = _figure(1.9 * ncols + 0.5, 2.75 * nrows + 0.9)
    grid = fig.add_gridspec(2 * nrows, ncols, height_ratios=[1.0, 0.2] * nrows)
    width = 1.0 / bins
    ticks = np.linspace(0, 1, 6)
    handles: dict[str, Any] = {}
    first: Any = None
    bottom = {col: max(r for r in range(nrows) if r * ncols + col < len(panels))
              for col in range(ncols)}
    for idx, (m, curve) in enumerate(panels):
        r, col = divmod(idx, ncols)
        ax = fig.add_subplot(grid[2 * r, col], sharex=first, sharey=first)
        strip = fig.add_subplot(grid[2 * r + 1, col], sharex=ax, label=SHARE_STRIP)
        first = ax if first is None else first
        n = curve.count.sum()
        used = curve.count > 0
        ece = float((curve.count[used] * np.abs(curve.accuracy[used] - curve.confidence[used])
                     ).sum() / n)
        left = curve.edges[:-1]
        colour, label = _FAMILY[N.is_proposed(m)]
        bars = ax.bar(left[used], curve.accuracy[used], width=width, align="edge",
                      color=colour, alpha=0.75, edgecolor="white", linewidth=0.4, zorder=1)
        handles.setdefault(label, bars)
        acc, conf = curve.accuracy[used], curve.confidence[used]
        for key, side, style in (("over", conf > acc, _OVER_STYLE),
                                 ("under", acc > conf, _UNDER_STYLE)):
            if side.any():
                lo = np.minimum(acc, conf)[side]
                handles.setdefault(key, ax.bar(left[used][side], np.abs(acc - conf)[side],
                                               bottom=lo, width=width, align="edge",
                                               zorder=2, **style))
        handles["perfect"], = ax.plot([0, 1], [0, 1], "--", color="black", linewidth=0.7,
                                      zorder=3)
        share = curve.count / n
        handles["share"] = strip.bar(left, share, width=width, align="edge", color="#555555",
                                     edgecolor="white", linewidth=0.3)
        top = float(share.max())
        strip.set_ylim(0, top * 1.05)
        strip.set_yticks([top])
        strip.set_yticklabels([f"{top:.0%}"], fontsize=6.5)
        strip.tick_params(axis="y", length=2, pad=1)
        strip.grid(False)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xticks(ticks)
        ax.set_yticks(ticks)
        ax.tick_params(axis="x", labelbottom=False)
        strip.tick_params(axis="x", labelbottom=r == bottom[col])
        if col:
            ax.tick_params(axis="y", labelleft=False)
        ax.set_title(_ece_title(m, ece, int(n), results), fontsize=8)
        ax.grid(False)
    fig.supxlabel("confidence (top-1 probability)", fontsize=9)
    fig.supylabel("accuracy (panels); share of points (strips)", fontsize=9)
    legend = [(handles[lab], lab) for _, lab in (_FAMILY[False], _FAMILY[True]) if lab in handles]
    legend += [(handles[k], lab) for k, lab in (("over", _OVER_LABEL), ("under", _UNDER_LABEL))
               if k in handles]
    legend += [(handles["share"], _SHARE_LABEL), (handles["perfect"], "perfect calibration")]
    fig.legend([h for h, _ in legend], [lab for _, lab in legend], loc="outside upper center",
               ncols=2, frameon=False, fontsize=7.5)
    return _save(fig, path)


@_styled
def plot_gate_roc(pred: Predictions, path: Path, results: Results | None = None
                  ) -> Path | None:
    """ROC curve of the speak gate's pooled out-of-fold ``p(speak)``. The axes name the
    positive class (speak) and the title the class sizes, so the rates can be read without
    knowing the convention; the operating point (the folds' median threshold) is labelled
    with its TPR/FPR; with ``results`` the legend gives the fold mean (SD) AUC of the
    report's gate table beside the pooled AUC of the curve (the two differ)."""
    from sklearn.metrics import roc_auc_score, roc_curve

    rows = np.isfinite(pred.p_speak)
    if not rows.any() or np.unique(pred.speak[rows]).size < 2:
        return None
    y = pred.speak[rows]
    fpr, tpr, _ = roc_curve(y, pred.p_speak[rows])
    auc = roc_auc_score(y, pred.p_speak[rows])
    n_speak, n_silent = int((y == 1).sum()), int((y == 0).sum())
    label = f"speak gate: AUC {auc:.3f} pooled"
    s = None if results is None else results.summary().get(N.GATE, {}).get("roc_auc")
    if s is not None and np.isfinite(s["mean"]):
        sd = f" \u00b1 {s['sd']:.3f}" if np.isfinite(s["sd"]) else ""
        label = f"speak gate: AUC {s['mean']:.3f}{sd} fold mean,\n{auc:.3f} pooled"
    fig = _figure(3.5, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    ax.step(fpr, tpr, where="post", color=_BLUE, linewidth=1.4, label=label)
    ax.plot([0, 1], [0, 1], "--", color=_GREY, linewidth=0.8, label="chance")
    thr = float(np.nanmedian(pred.threshold)) if np.isfinite(pred.threshold).any() else None
    if thr is not None:
        said = pred.p_speak[rows] >= thr
        op_tpr = float((said & (y == 1)).sum() / max(1, n_speak))
        op_fpr = float((said & (y == 0)).sum() / max(1, n_silent))
        ax.plot([op_fpr], [op_tpr], "o", color=_ORANGE, markersize=5,
                markeredgecolor="black", markeredgewidth=0.5,
                label=f"threshold {thr:.2f} (median of folds)")
        ax.annotate(f"TPR {op_tpr:.2f}\nFPR {op_fpr:.2f}", (op_fpr, op_tpr), xytext=(8, -4),
                    textcoords="offset points", ha="left", va="top", fontsize=7.5,
                    color="#222222")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.01)
    ax.set_aspect("equal")
    ax.set_xlabel("silent turns predicted speak (FPR)")
    ax.set_ylabel("speak turns predicted speak (TPR)")
    ax.set_title(f"Speak gate ROC (pooled out-of-fold)\n"
                 f"n = {n_speak} speak / {n_silent} silent turns")
    ax.legend(loc="lower right", fontsize=7)
    return _save(fig, path)


# -- the whole report -----------------------------------------------------------------------


def _kv_list(d: Mapping[str, Any]) -> list[str]:
    return [f"- {k}: {v}" for k, v in d.items()]


def _value_text(v: Any) -> str:
    """A setting's value for a table cell: lists comma-separated, mappings ``k = v; ...``,
    floats without noise."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return ", ".join(_value_text(x) for x in v) if v else "none"
    if isinstance(v, Mapping):
        if not v:
            return "none"
        return "; ".join(f"{k}: {_value_text(x)}" if isinstance(x, Mapping)
                         else f"{k} = {_value_text(x)}" for k, x in v.items())
    return "" if v is None else str(v)


_LABELS = {
    "name": "Name", "source": "Source", "conversations": "Conversations", "turns": "Turns",
    "decision_points": "Decision points", "speak_points": "Robot turns (speak)",
    "behaviour_points": "Robot turns with a behaviour label", "structures": "Structures",
    "inferences": "Inferences", "baselines": "Baselines", "n_folds": "Folds",
    "unit": "Fold unit", "seed": "Seed", "gate": "Speak gate", "params": "Hyperparameters "
    "(overrides)", "val_fraction": "Validation fraction (early stopping)",
    "workers": "Worker processes",
}


def kv_table_markdown(d: Mapping[str, Any], header: Sequence[str] = ("Setting", "Value"),
                      skip: Sequence[str] = ()) -> str:
    """A two-column Markdown table of a flat-ish mapping (readable labels and values)."""
    rows = [[_LABELS.get(k, k.replace("_", " ")), _value_text(v)] for k, v in d.items()
            if k not in skip]
    return _md_table(list(header), rows)


def dataset_markdown(dataset: Mapping[str, Any]) -> str:
    """The dataset as a table, its joint-class counts as a second table."""
    out = [kv_table_markdown(dataset, ("", "Value"), skip=("class_counts",))]
    counts = dataset.get("class_counts")
    if isinstance(counts, Mapping) and counts:
        total = sum(int(v) for v in counts.values()) or 1
        out += ["", _md_table(["Joint class", "Robot turns", "Share"],
                              [[k, str(v), f"{int(v) / total:.1%}"] for k, v in counts.items()])]
    return "\n".join(out)


def timings_markdown(timings: Mapping[str, Any]) -> str:
    """Timings: scalars as a table, per-model seconds as a model | seconds table."""
    scalar = {k: v for k, v in timings.items() if not isinstance(v, Mapping)}
    parts = [kv_table_markdown(scalar, ("", "Seconds"))] if scalar else []
    for k, v in timings.items():
        if isinstance(v, Mapping):
            parts.append(_md_table(["Model", k.replace("_", " ")],
                                   [[N.display_name(m), _num(x)]
                                    for m, x in sorted(v.items(),
                                                       key=lambda t: N.order_models([t[0]]))]))
    return "\n\n".join(parts)


def pairwise_summary_markdown(tests: Sequence[Mapping[str, Any]], alpha: float = 0.05
                              ) -> str:
    """One line per proposed model and metric: against how many baselines it is significantly
    better (BH-adjusted p < alpha) out of the baselines it could be tested against, and the
    largest adjusted p (the least significant comparison, which decides the stars); a test
    that could not run (every fold value identical) is counted apart, not as a loss."""
    cells: dict[str, dict[str, list[float]]] = {}
    metrics: list[str] = []
    for t in tests:
        a, k = str(t["a"]), str(t["metric"])
        if k not in metrics:
            metrics.append(k)
        p = t.get("p_adjusted")
        cells.setdefault(a, {}).setdefault(k, []).append(
            float(p) if p is not None and np.isfinite(p) else np.nan)
    rows = []
    for a in N.order_models(list(cells)):
        row = [N.display_name(a)]
        for k in metrics:
            ps = cells[a].get(k, [])
            if not ps:
                row.append("-")
                continue
            tested = [p for p in ps if np.isfinite(p)]  # a test that could not run
            sig = sum(1 for p in tested if p < alpha)  # (identical folds) compared nothing
            worst = max(tested, default=np.nan)
            untested = len(ps) - len(tested)
            row.append(f"{sig}/{len(tested)} (max p {_p(worst)})" + (
                f", {untested} not testable" if untested else ""))
        rows.append(row)
    return _md_table(["Model", *(k.replace("hit@", "Hit@") for k in metrics)], rows)


#: Figure stem -> caption in report.md.
FIGURE_CAPTIONS: dict[str, str] = {
    "hit_at_k_boxplot": "Hit@k per fold (dots = folds, bar = mean \u00b1 1 SD of the folds "
                        "as the tables print mean (SD), orange diamond = best mean, its value "
                        "under the panel's title; "
                        "grey = baselines, blue = our models, parted by a thin solid line; "
                        "dashed line = the class prior's mean; each panel's axis starts just "
                        "below the lower quartile of our models' and the prior's folds, folds "
                        "below it are open triangles just inside its edge, and a row whose "
                        "mean is below it prints its mean there; " + STRUCTURE_NOTE + ")",
    "reliability_grid": "Reliability of every behaviour model (pooled out-of-fold "
                        "predictions): accuracy per confidence bin as bars (grey = baselines, "
                        "blue = our models), the gap from a bin's accuracy to its mean "
                        "confidence as a hatched outline (red, hatched up to the right = "
                        "over-confident; purple, hatched the other way = under-confident), "
                        "the share of points per bin in a thin "
                        "strip under each panel (its own scale, the largest share printed), "
                        "and under each panel's name the pooled ECE of its bars with n and the "
                        "fold mean (SD) ECE of the Calibration table",
    "gate_roc": "ROC of the speak gate (pooled out-of-fold p(speak); positive class = speak: "
                "TPR = share of speak turns predicted speak, FPR = share of silent turns "
                "predicted speak; the legend gives the gate table's fold mean \u00b1 SD AUC "
                "and the pooled AUC of the curve; the orange dot is the folds' median "
                "threshold, labelled with its TPR and FPR)",
}


def stale_code_note(results: Results) -> str | None:
    """Why the stored numbers may not be what this code computes, or None when the results
    were computed by this model code. The report only re-renders stored numbers, so a file
    written by another version (or before the code was recorded) says so instead of passing
    its numbers off as this version's."""
    from hibridge.evaluation.protocol import code_fingerprint

    mine = code_fingerprint()
    if results.code == mine:
        return None
    made = (f"model code {results.code}" if results.code
            else "model code it did not record: written before results files stored it")
    return (f"These numbers were computed by hibridge {results.version or '?'} ({made}); this "
            f"is hibridge {__version__} (model code {mine}). They are shown as stored; run "
            "`hibridge evaluate` again into a new --out to recompute them with this code.")


def report_markdown(results: Results, statistics: Mapping[str, Any],
                    figures: Sequence[Path], directory: Path,
                    missing_figures: Sequence[str] = ()) -> str:
    """The full ``report.md`` text."""
    models = _behaviour_models(results)
    out = ["# hibridge offline evaluation report", ""]
    code = f" (model code {results.code})" if results.code else ""
    out.append(f"Created {results.created} with hibridge {results.version}{code}.")
    stale = stale_code_note(results)
    if stale:
        out += ["", f"> **Note:** {stale}"]
    if results.dataset:
        out += ["", "## Dataset", "", dataset_markdown(results.dataset)]
    if results.settings:
        out += ["", "## Settings", "", kv_table_markdown(results.settings)]
    if results.tuned:
        out += ["", "## Hyperparameters tuned inside each training fold", "",
                "| model | fold | inner-CV score | trials | tuned values |",
                "|---|---|---|---|---|"]
        for model, folds in sorted(results.tuned.items()):
            for fold, t in sorted(folds.items(), key=lambda kv: int(kv[0])):
                shown = ", ".join(f"{k}={v}" for k, v in sorted(t.get("params", {}).items()))
                out.append(f"| {model} | {fold} | {float(t.get('value', float('nan'))):.4f} | "
                           f"{t.get('trials', '')} | {shown} |")
    out += ["", "## Behaviour prediction (Table 1 layout)", "",
            "Mean over folds with the SD in parentheses; bold = best per column; "
            "<sup>\\*</sup> p < .05, <sup>\\*\\*</sup> p < .01, <sup>\\*\\*\\*</sup> p < .001: "
            "significantly better than all baselines (least significant comparison, "
            "BH-corrected).", "", table1_markdown(results, statistics)]
    if N.GATE in results.models():
        out += ["", "## Speak gate", "",
                metric_table_markdown(results, [N.GATE], [m for m in N.GATE_METRICS
                                                          if m in results.metrics(N.GATE)],
                                      ["Balanced accuracy", "F1", "ROC-AUC"])]
    e2e = [m for m in models if N.END_TO_END in results.metrics(m)]
    if e2e:
        out += ["", "## End to end (not in the paper)", "",
                "Share of decision points where the system is right: silent when it should "
                "be, or speaking with the right top-1 behaviour (points with an unknown robot "
                "behaviour count on the speak decision only).", "",
                metric_table_markdown(results, e2e, [N.END_TO_END], ["End to end"])]
    cal = [m for m in models if any(k in results.metrics(m) for k in N.CALIBRATION_METRICS)]
    if cal:
        out += ["", "## Calibration", "", "Top-label ECE (15 bins), multi-class Brier score and "
                "NLL, mean (SD) over folds; lower is better. The reliability plots pool every "
                "fold's predictions, so each panel prints the pooled ECE of its bars and, "
                "beside it, this table's fold mean (the two differ: each fold's ECE is "
                "computed on fewer points per bin).", "",
                metric_table_markdown(results, cal, list(N.CALIBRATION_METRICS),
                                      ["ECE", "Brier", "NLL"])]
    heads = []
    summ = results.summary()
    for m in models:
        for k in results.metrics(m):
            if k.startswith(N.HEAD_PREFIX):
                s = summ[m][k]
                heads.append([N.display_name(m), k[len(N.HEAD_PREFIX):],
                              f"{_fmt(s['mean'])} ({_fmt(s['sd'])})"
                              f"{_folds_note(int(s['n']), results.n_folds)}"])
    if heads:
        out += ["", "## Accuracy of each hierarchical head", "",
                "On the decision points whose true path passes through the head.", "",
                _md_table(["Model", "Head", "Accuracy"], heads)]
    out += ["", "## Statistics (paper Sec. 5.4)", "", statistics_markdown(statistics)]
    out += ["## Settings that differ from the paper", ""]
    out += [f"- {d}" for d in results.deviations_from_paper] or ["- none"]
    if results.timings:
        out += ["", "## Timings", "", timings_markdown(results.timings)]
    out += ["", "## Figures", ""]
    for p in figures:
        rel = p.relative_to(directory).as_posix()
        caption = FIGURE_CAPTIONS.get(p.stem, p.stem.replace("_", " "))
        vectors = ", ".join(f"[{f.suffix[1:].upper()}]({f.relative_to(directory).as_posix()})"
                            for f in figure_files(p)[1:])
        out += [f"![{caption}]({rel})", "", f"*{caption}* ({vectors})", ""]
    out += [f"- {m}" for m in missing_figures]
    return "\n".join(out) + "\n"


def render_report(results_dir: str | Path, *, progress: ProgressCallback | None = None,
                  results: Results | None = None) -> list[Path]:
    """Write ``report.md``, ``table.tex`` and every figure of a results directory; return
    the written paths. Statistics come from ``results.json``; when it has none (a results
    file assembled by hand) they are computed from the per-fold numbers. ``results``: that
    directory's results when the caller has read them already."""
    d = Path(results_dir)
    results = load_results(d) if results is None else results
    pred = load_predictions(d)
    stats = statistics_of(results)
    plots = d / PLOTS_DIR
    models = _behaviour_models(results)
    steps = 4
    tick = ticker(progress, "report", steps)

    figures: list[Path] = []
    missing: list[str] = []
    box = plot_hit_boxplots(results, plots / "hit_at_k_boxplot.png")
    if box is not None:
        figures.append(box)
    tick()
    if pred is None:
        missing.append("reliability diagrams and the gate ROC need predictions.npz "
                       "(not in this results directory)")
    else:
        grid = plot_reliability_grid(pred, models, plots / "reliability_grid.png",
                                     results=results)
        if grid is not None:
            figures.append(grid)
        tick()
        roc = plot_gate_roc(pred, plots / "gate_roc.png", results=results)
        if roc is not None:
            figures.append(roc)
        else:
            missing.append("gate ROC: the speak gate was not run (--no-gate)"
                           if N.GATE not in results.models() else
                           "gate ROC: no gate predictions with both classes")
    tick()
    tex = d / "table.tex"
    atomic_write_text(tex, table1_latex(results, stats))
    md = d / "report.md"
    atomic_write_text(md, report_markdown(results, stats, figures, d, missing))
    tick()
    _remove_stale_plots(plots, figures)
    return [md, tex, *figures, *(f for p in figures for f in figure_files(p)[1:])]


def _remove_stale_plots(plots: Path, figures: Sequence[Path]) -> None:
    """Drop the per-model reliability PNGs of older versions (now one grid figure)."""
    keep = {f for p in figures for f in figure_files(p)}
    for old in plots.glob("reliability_*.png"):
        if old not in keep and old.stem != "reliability_grid":
            old.unlink(missing_ok=True)
