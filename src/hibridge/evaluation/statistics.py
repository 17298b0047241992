"""The paper's statistics (Sec. 5.4): proposed models vs baselines, factorial analysis of the
Bayesian and hierarchical design choices, and the post hoc comparisons.

Everything is computed from per-fold scores, ``scores[model][metric] -> sequence over folds``,
and returned as plain dataclasses whose ``to_dict()`` is strict JSON (NaN -> null).

**Test choice (two samples).** For each pair the samples' normality is checked with
Shapiro-Wilk. Welch's t-test is used when *both* samples pass Shapiro-Wilk (p > alpha);
otherwise the Mann-Whitney U test: the rule of the paper's Sec. 5.4 ("Welch's t-tests when
normality assumptions are satisfied, and Mann-Whitney U tests otherwise"). The caption of its
Table 1 also names "variance assumptions"; we do not let unequal variances send a pair to
Mann-Whitney: Welch's test is the one built for unequal variances, and Mann-Whitney is the
worse choice there (it compares whole distributions, and its type I error for a difference in
location is inflated by unequal spreads). Levene's test (``center="mean"``) is still computed
and reported for every pair. A sample with fewer than 3 values or zero range cannot be checked
for normality and counts as non-normal. NaN scores (e.g. ROC-AUC of a one-class fold) are
dropped first (``n_a`` / ``n_b`` say how many folds were used). Mann-Whitney p-values are
scipy's ``auto`` except for small samples with ties, which get the exact permutation p (see
:func:`_mwu_method`).

**Direction.** The paper asks whether a proposed model is *better* than a baseline and whether
the Bayesian variant is *better* than the deterministic one, so those tests are one-sided
(``alternative="greater"``: first sample larger). The architecture post hoc comparisons have no
expected direction and are two-sided.

**Multiple comparisons.** Benjamini-Hochberg (statsmodels ``fdr_bh``) over the whole family of
proposed x baseline x metric comparisons of one dataset (``family="all"``, default; the paper:
"All p-values are adjusted"), or per metric (``family="per-metric"``). Stars mark a proposed model
that is significantly better than *every* baseline on a metric; the number of stars comes from
the least significant (largest adjusted) of those comparisons: ``*`` p < .05, ``**`` p < .01,
``***`` p < .001.

**Factorial analysis.** A 2x3 ANOVA ``value ~ C(inference) * C(structure)`` (statsmodels OLS,
``anova_lm`` type II). Its assumptions are checked with Shapiro-Wilk on the residuals and
Levene across the cells; if either fails (p <= alpha) the Scheirer-Ray-Hare test is the result
(both are always computed and reported). Post hoc tests run only for a significant main effect
(p < alpha; the interaction is reported but not followed up, as in the paper): Bayesian >
deterministic within each structure (one-sided, unadjusted: the paper prescribes correction only
for the architecture comparisons), and the three pairwise structure comparisons within each
inference (two-sided, BH over the three).

**Paired on the same folds (not in the paper).** The paper's tests treat each model's folds
as an independent sample, although every model is scored on the same folds, and the training
parts of k folds overlap, so fold scores are neither independent between models nor within
one. :func:`compare_paired_with_baselines` adds, beside them, the corrected resampled t-test
of Nadeau and Bengio (2003): the per-fold differences ``d`` of a proposed model and a baseline,
``t = mean(d) / sqrt((1/k + n_test/n_train) var(d))`` with ``k - 1`` degrees of freedom and
``n_test/n_train = 1/(k - 1)`` for k folds (the variance inflation for overlapping training
sets), one-sided, BH-adjusted over its own family. It is reported only; the stars follow the
paper's tests.

Degenerate input (identical values, zero variance, missing cells) never raises: the test is
reported with ``applicable = False`` and a ``reason``.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from hibridge._json import finite_or_none, jsonable
from hibridge.evaluation.names import HIT_METRICS, INFERENCES, is_proposed, parse_proposed

ALPHA = 0.05
Scores = Mapping[str, Mapping[str, Sequence[float]]]

RULE = ("Welch's t-test when both samples pass Shapiro-Wilk (p > {a}), otherwise "
        "Mann-Whitney U (Levene's test is reported, not used: Welch allows unequal variances). "
        "Proposed vs baseline and Bayesian vs deterministic: one-sided (greater); architecture "
        "pairs: two-sided. Benjamini-Hochberg (fdr_bh) over {family}.")
_FAMILY_TEXT = {"all": "all proposed x baseline x metric comparisons",
                "per-metric": "the proposed x baseline comparisons of each metric"}


def stars(p: float | None) -> str:
    """``***`` p < .001, ``**`` p < .01, ``*`` p < .05, else ``""`` (also for None/NaN)."""
    if p is None or not np.isfinite(p):
        return ""
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else ""


def _clean(x: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def shapiro_p(x: np.ndarray) -> float | None:
    """Shapiro-Wilk p-value, or None when the test cannot run (n < 3 or zero range)."""
    if x.size < 3 or np.ptp(x) == 0:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return finite_or_none(stats.shapiro(x).pvalue)


def levene_p(*samples: np.ndarray) -> float | None:
    """Levene's test (center=mean) p-value, or None when it cannot run (a sample with < 2
    values, or no variance anywhere)."""
    if len(samples) < 2 or any(s.size < 2 for s in samples):
        return None
    if all(np.ptp(s) == 0 for s in samples):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return finite_or_none(stats.levene(*samples, center="mean").pvalue)


@dataclass
class TwoSampleTest:
    """One comparison ``a`` vs ``b`` on ``metric`` (``a`` is the model hoped to be better)."""

    a: str
    b: str
    metric: str
    alternative: str
    test: str | None = None            # "welch" | "mann-whitney" | None (not applicable)
    statistic: float | None = None     # t or U (U of sample a)
    p_value: float | None = None
    #: BH-adjusted p within ``family``; None for a test no correction applies to
    #: (``correction == "none"``: the Bayesian vs deterministic post hoc tests, as the paper)
    p_adjusted: float | None = None
    correction: str = "none"           # "fdr_bh" | "none"
    applicable: bool = False
    reason: str = ""
    n_a: int = 0
    n_b: int = 0
    mean_a: float | None = None
    mean_b: float | None = None
    sd_a: float | None = None
    sd_b: float | None = None
    shapiro_p_a: float | None = None
    shapiro_p_b: float | None = None
    levene_p: float | None = None
    family: str = ""
    #: effect size of the test run: Cohen's d with the average of the two variances
    #: (``(mean_a - mean_b) / sqrt((sd_a^2 + sd_b^2) / 2)``, no equal-variance assumption, as
    #: Welch) or the rank-biserial correlation of Mann-Whitney (``2 U_a / (n_a n_b) - 1``,
    #: -1..1: the share of pairs a wins minus the share it loses)
    effect_size: float | None = None
    effect_size_name: str = ""         # "cohen_d_av" | "rank_biserial"

    def to_dict(self) -> dict[str, Any]:
        return jsonable({k: getattr(self, k) for k in self.__dataclass_fields__})


#: Mann-Whitney with ties is exact (every split of the pooled values) up to this many splits.
MWU_EXACT_MAX_SPLITS = 20_000


def _mwu_method(x: np.ndarray, y: np.ndarray) -> Any:
    """scipy's ``auto`` (exact for small samples without ties, else the normal approximation
    with tie and continuity corrections, as the paper's p-values are), except for small samples
    *with* ties: there ``auto`` falls back to the normal approximation, which can give a p below
    the smallest the data allow (3 vs 3 folds, all tied within each: p = .023 although no
    arrangement is rarer than 1/20 = .05). Those get the exact permutation p."""
    from math import comb

    tied = np.unique(np.concatenate([x, y])).size < x.size + y.size
    if tied and comb(x.size + y.size, x.size) <= MWU_EXACT_MAX_SPLITS:
        return stats.PermutationMethod(n_resamples=np.inf)
    return "auto"


def compare_samples(a: Sequence[float], b: Sequence[float], *, alternative: str = "greater",
                    alpha: float = ALPHA, label_a: str = "a", label_b: str = "b",
                    metric: str = "", family: str = "") -> TwoSampleTest:
    """Welch's t or Mann-Whitney U of ``a`` vs ``b`` chosen by the module's rule."""
    if alternative not in ("greater", "less", "two-sided"):
        raise ValueError(f"alternative must be greater, less or two-sided, not {alternative!r}")
    x, y = _clean(a), _clean(b)
    r = TwoSampleTest(label_a, label_b, metric, alternative, n_a=int(x.size), n_b=int(y.size),
                      family=family)
    if x.size:
        r.mean_a = float(x.mean())
        r.sd_a = float(x.std(ddof=1)) if x.size > 1 else None
    if y.size:
        r.mean_b = float(y.mean())
        r.sd_b = float(y.std(ddof=1)) if y.size > 1 else None
    if x.size == 0 or y.size == 0:
        r.reason = f"no finite scores for {label_a if x.size == 0 else label_b}"
        return r
    both = np.concatenate([x, y])
    if np.ptp(both) == 0:
        r.reason = f"all values are identical ({both[0]:.6g}): nothing to test"
        return r
    r.shapiro_p_a, r.shapiro_p_b = shapiro_p(x), shapiro_p(y)
    r.levene_p = levene_p(x, y)
    normal = all(p is not None and p > alpha for p in (r.shapiro_p_a, r.shapiro_p_b))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if normal:
            res = stats.ttest_ind(x, y, equal_var=False, alternative=alternative)
            r.test = "welch"
            r.reason = "both samples normal (Shapiro-Wilk)"
        else:
            res = stats.mannwhitneyu(x, y, alternative=alternative, method=_mwu_method(x, y))
            r.test = "mann-whitney"
            r.reason = "normality rejected or not testable (Shapiro-Wilk)"
    r.statistic, r.p_value = finite_or_none(res.statistic), finite_or_none(res.pvalue)
    if r.test == "welch":
        r.effect_size_name = "cohen_d_av"
        r.effect_size = finite_or_none((x.mean() - y.mean())
                                       / np.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2))
    elif r.statistic is not None:
        r.effect_size_name = "rank_biserial"
        r.effect_size = 2.0 * r.statistic / (x.size * y.size) - 1.0
    r.applicable = r.p_value is not None
    if not r.applicable:
        r.test = None
        r.reason = f"the test returned no p-value ({r.reason})"
    return r


def bh_adjust(p_values: Sequence[float | None]) -> list[float | None]:
    """Benjamini-Hochberg adjusted p-values (statsmodels ``fdr_bh``); None entries (tests
    that were not applicable) stay None and do not count in the family."""
    from statsmodels.stats.multitest import multipletests

    idx = [i for i, p in enumerate(p_values) if p is not None and np.isfinite(p)]
    out: list[float | None] = [None] * len(p_values)
    if idx:
        adj = multipletests([float(p_values[i]) for i in idx], method="fdr_bh")[1]  # type: ignore[arg-type]
        for i, v in zip(idx, adj, strict=True):
            out[i] = float(v)
    return out


def _apply_bh(tests: Sequence[TwoSampleTest | PairedTest]) -> None:
    for t, adj in zip(tests, bh_adjust([t.p_value for t in tests]), strict=True):
        t.p_adjusted = adj
        t.correction = "fdr_bh"


# -- proposed vs baselines -------------------------------------------------------------------


@dataclass
class BaselineComparison:
    """Every proposed x baseline x metric test, BH-adjusted, and the Table-1 stars."""

    tests: list[TwoSampleTest]
    #: stars[model][metric] = {"stars", "p_worst", "worst_baseline", "reason"}
    stars: dict[str, dict[str, dict[str, Any]]]
    family: str
    alternative: str = "greater"

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"family": self.family, "alternative": self.alternative,
                         "tests": [t.to_dict() for t in self.tests], "stars": self.stars})


def _pairs(scores: Scores, proposed: Sequence[str], baselines: Sequence[str],
           metrics: Sequence[str], family: str) -> list[tuple[str, str, str]]:
    """(metric, proposed model, baseline) of every comparison both have scores for, in the
    report's order; ``family`` checked ("all" or "per-metric")."""
    if family not in ("all", "per-metric"):
        raise ValueError(f"family must be 'all' or 'per-metric', not {family!r}")
    return [(m, p, b) for m in metrics for p in proposed for b in baselines
            if m in scores.get(p, {}) and m in scores.get(b, {})]


def _bh_families(tests: Sequence[Any], metrics: Sequence[str], family: str) -> list[list[Any]]:
    """The tests grouped as Benjamini-Hochberg corrects them: all at once, or per metric."""
    return [list(tests)] if family == "all" else [[t for t in tests if t.metric == m]
                                                  for m in metrics]


def compare_with_baselines(scores: Scores, proposed: Sequence[str], baselines: Sequence[str],
                           metrics: Sequence[str] = HIT_METRICS, *, alpha: float = ALPHA,
                           family: str = "all") -> BaselineComparison:
    """Test every proposed model against every baseline on each metric (one-sided greater)."""
    tests = [compare_samples(scores[p][m], scores[b][m], alternative="greater", alpha=alpha,
                             label_a=p, label_b=b, metric=m, family=f"baselines {family}")
             for m, p, b in _pairs(scores, proposed, baselines, metrics, family)]
    for group in _bh_families(tests, metrics, family):
        _apply_bh(group)
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for p in proposed:
        for m in metrics:
            mine = [t for t in tests if t.a == p and t.metric == m]
            if not mine:
                continue
            entry: dict[str, Any] = {"stars": "", "p_worst": None, "worst_baseline": None,
                                     "reason": ""}
            missing = [t.b for t in mine if t.p_adjusted is None]
            if missing:
                entry["reason"] = f"not testable against {', '.join(missing)}"
            elif len(mine) < len(baselines):
                entry["reason"] = "some baselines have no scores for this metric"
            else:
                worst = max(mine, key=lambda t: t.p_adjusted)  # type: ignore[arg-type,return-value]
                entry.update(p_worst=worst.p_adjusted, worst_baseline=worst.b,
                             stars=stars(worst.p_adjusted))
            table.setdefault(p, {})[m] = entry
    return BaselineComparison(tests, table, family)


@dataclass
class PairedTest:
    """``a`` vs ``b`` on ``metric`` over the folds both were scored on, by the corrected
    resampled t-test (module docstring); one-sided, ``a`` hoped to be better."""

    a: str
    b: str
    metric: str
    n: int = 0                          # folds with a finite score for both
    mean_diff: float | None = None      # mean of a - b over those folds
    sd_diff: float | None = None
    test_train_ratio: float | None = None
    statistic: float | None = None      # the corrected t
    df: int = 0
    p_value: float | None = None
    p_adjusted: float | None = None
    correction: str = "fdr_bh"
    applicable: bool = False
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return jsonable({k: getattr(self, k) for k in self.__dataclass_fields__})


def corrected_paired_test(a: Sequence[float], b: Sequence[float], *, test_train_ratio: float,
                          label_a: str = "a", label_b: str = "b",
                          metric: str = "") -> PairedTest:
    """Nadeau and Bengio's corrected resampled t-test of ``a`` > ``b``, fold by fold
    (``a[i]`` and ``b[i]`` scored on fold i; folds where either is NaN are left out)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    r = PairedTest(label_a, label_b, metric, test_train_ratio=float(test_train_ratio))
    if x.shape != y.shape or x.ndim != 1:
        r.reason = f"the two models were scored on different folds ({x.size} and {y.size})"
        return r
    both = np.isfinite(x) & np.isfinite(y)
    d = x[both] - y[both]
    r.n = int(d.size)
    if r.n:
        r.mean_diff = float(d.mean())
    if r.n < 2:
        r.reason = f"{r.n} fold(s) with both scores: nothing to test"
        return r
    r.sd_diff, r.df = float(d.std(ddof=1)), r.n - 1
    # "the same difference on every fold" up to rounding (0.7 - 0.6 and 0.8 - 0.7 differ in
    # the 17th digit): a t of 1e16 would be the rounding's, not the data's
    if r.sd_diff <= 1e-12 * max(1.0, abs(r.mean_diff)):
        r.reason = f"every fold differs by the same {r.mean_diff:.6g}: no variance to test"
        return r
    r.statistic = r.mean_diff / (r.sd_diff * np.sqrt(1.0 / r.n + test_train_ratio))
    r.p_value = finite_or_none(stats.t.sf(r.statistic, r.df))
    r.applicable = r.p_value is not None
    r.reason = "paired folds, variance corrected for overlapping training sets"
    return r


def compare_paired_with_baselines(scores: Scores, proposed: Sequence[str],
                                  baselines: Sequence[str],
                                  metrics: Sequence[str] = HIT_METRICS, *,
                                  family: str = "all") -> list[PairedTest]:
    """:func:`corrected_paired_test` of every proposed model against every baseline on each
    metric, with ``n_test/n_train = 1/(k - 1)`` for the k folds, BH-adjusted over all of them
    (``family="all"``) or per metric, like :func:`compare_with_baselines`."""
    tests = [corrected_paired_test(scores[p][m], scores[b][m],
                                   test_train_ratio=1.0 / max(len(scores[p][m]) - 1, 1),
                                   label_a=p, label_b=b, metric=m)
             for m, p, b in _pairs(scores, proposed, baselines, metrics, family)]
    for group in _bh_families(tests, metrics, family):
        _apply_bh(group)
    return tests


# -- factorial analysis ----------------------------------------------------------------------


@dataclass
class Effect:
    """One row of an ANOVA or Scheirer-Ray-Hare table."""

    name: str                     # "inference", "structure", "inference:structure"
    sum_sq: float | None
    df: float
    statistic: float | None       # F (ANOVA) or H (Scheirer-Ray-Hare)
    p_value: float | None
    df_resid: float | None = None  # ANOVA only
    #: ANOVA: partial eta squared ``SS / (SS + SS_resid)``; Scheirer-Ray-Hare: eta squared of
    #: the ranks ``SS / SS_total = H / (N - 1)``
    eta_sq: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return jsonable({k: getattr(self, k) for k in self.__dataclass_fields__})


@dataclass
class FactorialResult:
    """The 2x3 analysis of one metric: both tables, the assumption checks and the choice."""

    metric: str
    method: str | None            # "anova" | "scheirer-ray-hare" | None
    applicable: bool
    reason: str
    n: int = 0
    cells: dict[str, int] = field(default_factory=dict)
    shapiro_residuals_p: float | None = None
    levene_p: float | None = None
    assumptions_met: bool | None = None
    anova: list[Effect] = field(default_factory=list)
    srh: list[Effect] = field(default_factory=list)
    tie_correction: float | None = None

    def chosen(self) -> list[Effect]:
        return self.anova if self.method == "anova" else self.srh

    def effect(self, name: str) -> Effect | None:
        return next((e for e in self.chosen() if e.name == name), None)

    def significant(self, name: str, alpha: float = ALPHA) -> bool:
        e = self.effect(name)
        return bool(e is not None and e.p_value is not None and e.p_value < alpha)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["anova"] = [e.to_dict() for e in self.anova]
        d["srh"] = [e.to_dict() for e in self.srh]
        return jsonable(d)


def _frame(y: np.ndarray, factors: Mapping[str, Sequence[str]]) -> tuple[Any, str, dict[str, str]]:
    import pandas as pd

    cols = {f"f{i}": np.asarray(v).astype(str) for i, v in enumerate(factors.values())}
    df = pd.DataFrame({"y": y, **cols})
    names = list(factors)
    terms = [f"C(f{i})" for i in range(len(names))]
    formula = "y ~ " + " * ".join(terms)
    rename = {t: n for t, n in zip(terms, names, strict=True)}
    if len(names) == 2:
        rename[f"{terms[0]}:{terms[1]}"] = f"{names[0]}:{names[1]}"
    return df, formula, rename


def _anova_table(y: np.ndarray, factors: Mapping[str, Sequence[str]]) -> tuple[Any, Any]:
    from statsmodels.formula.api import ols
    from statsmodels.stats.anova import anova_lm

    df, formula, rename = _frame(y, factors)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = ols(formula, data=df).fit()
        table = anova_lm(fit, typ=2)
    table = table.rename(index=rename)
    return fit, table


def scheirer_ray_hare(values: Sequence[float], factors: Mapping[str, Sequence[str]]
                      ) -> tuple[list[Effect], float]:
    """Scheirer-Ray-Hare test: a factorial analysis of variance on ranks.

    All observations are ranked together (average ranks for ties); the type II sums of squares
    of each effect are computed on the ranks by OLS (statsmodels ``anova_lm``); each effect's
    ``H = SS_effect / MS_total`` with ``MS_total = SS_total(ranks) / (N - 1)``, compared with a
    chi-square on the effect's df. Using the *observed* total SS of the ranks is exactly the tie
    correction: without ties ``MS_total = N(N+1)/12``, with ties it is that value times
    ``D = 1 - sum(t^3 - t) / (N^3 - N)``, i.e. ``H = H_uncorrected / D`` as in Kruskal-Wallis.
    Returns the effects and ``D``. With one factor ``H`` equals ``scipy.stats.kruskal``.
    """
    y = _clean(values)
    if y.size != len(values):
        raise ValueError("Scheirer-Ray-Hare needs finite values")
    n = y.size
    ranks = stats.rankdata(y)
    _, counts = np.unique(y, return_counts=True)
    d = 1.0 - float((counts.astype(np.float64) ** 3 - counts).sum()) / float(n**3 - n)
    ss_total = float(((ranks - ranks.mean()) ** 2).sum())
    ms_total = ss_total / (n - 1)
    _, table = _anova_table(ranks, factors)
    effects = []
    for name, row in table.iterrows():
        if name == "Residual":
            continue
        h = float(row["sum_sq"]) / ms_total if ms_total > 0 else float("nan")
        dfe = float(row["df"])
        p = float(stats.chi2.sf(h, dfe)) if np.isfinite(h) else float("nan")
        eta = float(row["sum_sq"]) / ss_total if ss_total > 0 else float("nan")
        effects.append(Effect(str(name), finite_or_none(row["sum_sq"]), dfe, finite_or_none(h),
                              finite_or_none(p), eta_sq=finite_or_none(eta)))
    return effects, d


def factorial_test(values: Sequence[float], inference: Sequence[str], structure: Sequence[str],
                   *, metric: str = "", alpha: float = ALPHA) -> FactorialResult:
    """The paper's 2x3 analysis (inference x structure) of one metric, long format input.

    A factor with a single level is dropped (one-way analysis of the other); with fewer than
    two levels in both, or fewer observations than cells + 1, the result is not applicable.
    """
    y = np.asarray(values, dtype=np.float64)
    inf, st = np.asarray(inference).astype(str), np.asarray(structure).astype(str)
    keep = np.isfinite(y)
    y, inf, st = y[keep], inf[keep], st[keep]
    res = FactorialResult(metric, None, False, "", n=int(y.size))
    res.cells = {f"{i}/{s}": int(((inf == i) & (st == s)).sum())
                 for i in sorted(set(inf)) for s in sorted(set(st))}
    factors: dict[str, np.ndarray] = {}
    if np.unique(inf).size >= 2:
        factors["inference"] = inf
    if np.unique(st).size >= 2:
        factors["structure"] = st
    if not factors:
        res.reason = "needs two levels of inference or of structure"
        return res
    n_cells = int(np.prod([np.unique(v).size for v in factors.values()]))
    if len(factors) == 2 and min(res.cells.values()) == 0:
        res.reason = "some inference x structure cells have no scores"
        return res
    if y.size <= n_cells:
        res.reason = f"{y.size} scores for {n_cells} cells: no residual degrees of freedom"
        return res
    if np.ptp(y) == 0:
        res.reason = f"all values are identical ({y[0]:.6g}): nothing to test"
        return res
    notes = []
    if len(factors) < 2:
        notes.append(f"one-way analysis of {next(iter(factors))} (the other factor has one level)")
    fit, table = _anova_table(y, factors)
    resid = np.asarray(fit.resid, dtype=np.float64)
    resid_ok = np.ptp(resid) > 1e-12 * max(1.0, float(np.abs(y).max()))
    for name, row in table.iterrows():
        if name == "Residual":
            continue
        F = finite_or_none(row["F"]) if resid_ok else None
        p = finite_or_none(row["PR(>F)"]) if resid_ok else None
        ss, ss_res = float(row["sum_sq"]), float(table.loc["Residual", "sum_sq"])
        eta = ss / (ss + ss_res) if resid_ok and ss + ss_res > 0 else None
        res.anova.append(Effect(str(name), finite_or_none(ss), float(row["df"]), F, p,
                                float(table.loc["Residual", "df"]), finite_or_none(eta)))
    res.shapiro_residuals_p = shapiro_p(resid) if resid_ok else None
    cell_keys = [tuple(v[i] for v in factors.values()) for i in range(y.size)]
    groups = [y[[k == c for k in cell_keys]] for c in sorted(set(cell_keys))]
    res.levene_p = levene_p(*groups)
    res.srh, res.tie_correction = scheirer_ray_hare(y, factors)
    res.assumptions_met = bool(
        resid_ok and res.shapiro_residuals_p is not None and res.shapiro_residuals_p > alpha
        and res.levene_p is not None and res.levene_p > alpha)
    res.method = "anova" if res.assumptions_met else "scheirer-ray-hare"
    res.applicable = True
    why = ("residuals normal (Shapiro-Wilk) and equal cell variances (Levene)"
           if res.assumptions_met else
           "ANOVA assumptions rejected or not testable (Shapiro-Wilk on residuals / Levene)")
    res.reason = "; ".join([why, *notes])
    return res


def factorial_from_scores(scores: Scores, metric: str, models: Sequence[str] | None = None,
                          *, alpha: float = ALPHA) -> FactorialResult:
    """:func:`factorial_test` on the proposed models' per-fold scores of ``metric``."""
    names = [m for m in (models if models is not None else scores) if is_proposed(m)]
    vals: list[float] = []
    inf: list[str] = []
    st: list[str] = []
    for m in names:
        structure, inference = parse_proposed(m)  # type: ignore[misc]
        for v in scores.get(m, {}).get(metric, ()):
            vals.append(float(v))
            inf.append(inference)
            st.append(structure)
    return factorial_test(vals, inf, st, metric=metric, alpha=alpha)


def post_hoc(scores: Scores, factorial: Mapping[str, FactorialResult], *,
             alpha: float = ALPHA) -> list[TwoSampleTest]:
    """The paper's follow-up comparisons for every metric whose main effect is significant."""
    proposed = [parse_proposed(m) for m in scores if is_proposed(m)]
    structures = sorted({s for s, _ in proposed if s}, key=lambda s: (s != "flat", s))
    inferences = [i for i in INFERENCES if any(p[1] == i for p in proposed if p)]
    out: list[TwoSampleTest] = []
    for metric, fr in factorial.items():
        if not fr.applicable:
            continue
        if fr.significant("inference", alpha):
            for s in structures:
                a, b = f"{s}-bayesian", f"{s}-deterministic"
                if metric in scores.get(a, {}) and metric in scores.get(b, {}):
                    out.append(compare_samples(scores[a][metric], scores[b][metric],
                                               alternative="greater", alpha=alpha, label_a=a,
                                               label_b=b, metric=metric,
                                               family=f"post hoc inference {metric}"))
        if fr.significant("structure", alpha):
            for inference in inferences:
                fam = []
                for s1, s2 in itertools.combinations(structures, 2):
                    a, b = f"{s1}-{inference}", f"{s2}-{inference}"
                    if metric in scores.get(a, {}) and metric in scores.get(b, {}):
                        fam.append(compare_samples(
                            scores[a][metric], scores[b][metric], alternative="two-sided",
                            alpha=alpha, label_a=a, label_b=b, metric=metric,
                            family=f"post hoc structure {inference} {metric}"))
                _apply_bh(fam)
                out.extend(fam)
    return out


@dataclass
class StatisticsReport:
    """All of Sec. 5.4 for one dataset; ``to_dict()`` is what ``results.json`` stores."""

    alpha: float
    rule: str
    baselines: BaselineComparison
    factorial: dict[str, FactorialResult]
    post_hoc: list[TwoSampleTest]
    notes: list[str] = field(default_factory=list)
    #: the paired, corrected tests beside the paper's (module docstring)
    paired: list[PairedTest] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return jsonable({
            "alpha": self.alpha, "rule": self.rule, "baselines": self.baselines.to_dict(),
            "factorial": {m: f.to_dict() for m, f in self.factorial.items()},
            "post_hoc": [t.to_dict() for t in self.post_hoc], "notes": self.notes,
            "paired": [t.to_dict() for t in self.paired]})


def run_statistics(scores: Scores, *, proposed: Sequence[str] | None = None,
                   baselines: Sequence[str] | None = None,
                   metrics: Sequence[str] = HIT_METRICS, alpha: float = ALPHA,
                   family: str = "all") -> StatisticsReport:
    """Everything of the paper's Sec. 5.4 from per-fold scores. Proposed models are recognised
    by name (``<structure>-<inference>``); every other model except ``gate`` is a baseline."""
    names = [m for m in scores if m != "gate"]
    proposed = list(proposed) if proposed is not None else [m for m in names if is_proposed(m)]
    baselines = list(baselines) if baselines is not None else [
        m for m in names if not is_proposed(m)]
    notes: list[str] = []
    if not baselines:
        notes.append("no baselines: the proposed-vs-baseline tests were skipped")
    if not proposed:
        notes.append("no proposed models: nothing to test")
    comparison = compare_with_baselines(scores, proposed, baselines, metrics, alpha=alpha,
                                        family=family)
    factorial = {m: factorial_from_scores(scores, m, proposed, alpha=alpha) for m in metrics}
    ph = post_hoc({m: scores[m] for m in proposed if m in scores}, factorial, alpha=alpha)
    rule = RULE.format(a=alpha, family=_FAMILY_TEXT[family])
    paired = compare_paired_with_baselines(scores, proposed, baselines, metrics, family=family)
    return StatisticsReport(alpha, rule, comparison, factorial, ph, notes, paired)
