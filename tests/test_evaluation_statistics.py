"""The paper's statistics against scipy / statsmodels on fixed data."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.formula.api import ols
from statsmodels.stats.anova import anova_lm
from statsmodels.stats.multitest import multipletests

from hibridge.evaluation import statistics as S

# Fixed samples (10 folds each).
NORMAL_A = np.array([0.61, 0.64, 0.58, 0.66, 0.63, 0.60, 0.65, 0.62, 0.59, 0.67])
NORMAL_B = np.array([0.55, 0.58, 0.52, 0.60, 0.57, 0.54, 0.59, 0.56, 0.53, 0.61])
SKEWED = np.array([0.50, 0.50, 0.51, 0.50, 0.52, 0.50, 0.50, 0.51, 0.50, 0.90])


def test_welch_chosen_for_normal_equal_variance_samples():
    assert stats.shapiro(NORMAL_A).pvalue > 0.05 and stats.shapiro(NORMAL_B).pvalue > 0.05
    assert stats.levene(NORMAL_A, NORMAL_B, center="mean").pvalue > 0.05
    r = S.compare_samples(NORMAL_A, NORMAL_B, alternative="greater", label_a="ours",
                          label_b="base", metric="hit@1")
    ref = stats.ttest_ind(NORMAL_A, NORMAL_B, equal_var=False, alternative="greater")
    assert r.test == "welch" and r.applicable
    assert r.statistic == pytest.approx(ref.statistic)
    assert r.p_value == pytest.approx(ref.pvalue)
    assert r.shapiro_p_a == pytest.approx(stats.shapiro(NORMAL_A).pvalue)
    assert r.levene_p == pytest.approx(stats.levene(NORMAL_A, NORMAL_B, center="mean").pvalue)
    assert r.mean_a == pytest.approx(NORMAL_A.mean()) and r.sd_b == pytest.approx(
        NORMAL_B.std(ddof=1))


def test_mann_whitney_chosen_when_normality_fails():
    assert stats.shapiro(SKEWED).pvalue <= 0.05
    r = S.compare_samples(NORMAL_A, SKEWED, alternative="greater")
    ref = stats.mannwhitneyu(NORMAL_A, SKEWED, alternative="greater", method="auto")
    assert r.test == "mann-whitney"
    assert r.statistic == pytest.approx(ref.statistic)
    assert r.p_value == pytest.approx(ref.pvalue)
    assert "Shapiro" in r.reason


def test_welch_kept_when_normal_samples_have_unequal_variances():
    # Welch's test is the one made for unequal variances: Levene rejecting them must not send
    # a pair of normal samples to Mann-Whitney (it did, against the paper's Sec. 5.4 rule)
    rng = np.random.default_rng(4)
    wide = np.round(rng.normal(0.5, 0.2, 10), 4)
    narrow = np.round(rng.normal(0.5, 0.01, 10), 4)
    assert stats.shapiro(wide).pvalue > 0.05 and stats.shapiro(narrow).pvalue > 0.05
    assert stats.levene(wide, narrow, center="mean").pvalue <= 0.05
    r = S.compare_samples(wide, narrow, alternative="two-sided")
    assert r.test == "welch" and "Levene" not in r.reason
    assert r.levene_p == pytest.approx(stats.levene(wide, narrow, center="mean").pvalue)
    # Welch by hand: t = diff / sqrt(s1^2/n1 + s2^2/n2), Welch-Satterthwaite df
    va, vb = wide.var(ddof=1) / 10, narrow.var(ddof=1) / 10
    t = (wide.mean() - narrow.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / 9 + vb ** 2 / 9)
    assert r.statistic == pytest.approx(t)
    assert r.p_value == pytest.approx(2 * stats.t.sf(abs(t), df))


def test_effect_sizes_hand_computed():
    r = S.compare_samples(NORMAL_A, NORMAL_B)
    d = (NORMAL_A.mean() - NORMAL_B.mean()) / math.sqrt(
        (NORMAL_A.var(ddof=1) + NORMAL_B.var(ddof=1)) / 2)
    assert r.test == "welch" and r.effect_size_name == "cohen_d_av"
    assert r.effect_size == pytest.approx(d)
    # Mann-Whitney: a beats b in 9 of 9 pairs -> U = 9, rank-biserial 2*9/9 - 1 = 1
    m = S.compare_samples([0.8, 0.8, 0.8], [0.7, 0.7, 0.7])
    assert m.effect_size_name == "rank_biserial" and m.effect_size == pytest.approx(1.0)
    # a wins 4 of 16 pairs (its 0.9), loses 12: U = 4 -> 2*4/16 - 1 = -0.5
    m = S.compare_samples([0.1, 0.1, 0.1, 0.9], [0.2] * 4, alternative="two-sided")
    assert m.test == "mann-whitney" and m.statistic == 4.0
    assert m.effect_size == pytest.approx(-0.5)
    assert S.compare_samples([0.5] * 4, [0.5] * 4).effect_size is None


def test_factorial_eta_squared_hand_computed():
    rng = np.random.default_rng(7)
    inf = np.repeat(["bayesian", "deterministic"], 15)
    st = np.tile(np.repeat(["flat", "addressee-first", "dialogue-act-first"], 5), 2)
    y = np.round(rng.normal(0.6, 0.03, 30), 4) + np.where(inf == "bayesian", 0.04, 0.0)
    fr = S.factorial_test(y, inf, st)
    grand = y.mean()
    ss_inf = sum(15 * (y[inf == i].mean() - grand) ** 2 for i in set(inf))
    ss_res = sum(((y[(inf == i) & (st == s)] - y[(inf == i) & (st == s)].mean()) ** 2).sum()
                 for i in set(inf) for s in set(st))
    by = {e.name: e for e in fr.anova}
    assert by["inference"].df_resid == 24
    assert by["inference"].eta_sq == pytest.approx(ss_inf / (ss_inf + ss_res))
    ranks = stats.rankdata(y)
    srh = {e.name: e for e in fr.srh}
    assert srh["inference"].eta_sq == pytest.approx(srh["inference"].statistic / 29)
    ss_rank = sum(15 * (ranks[inf == i].mean() - ranks.mean()) ** 2 for i in set(inf))
    assert srh["inference"].eta_sq == pytest.approx(
        ss_rank / ((ranks - ranks.mean()) ** 2).sum())


def test_mann_whitney_with_ties_in_small_samples_is_exact():
    # 3 folds each, all tied within a sample: the best split of the 6 values has probability
    # 1 / C(6, 3) = .05; the normal approximation said .023
    r = S.compare_samples([0.8, 0.8, 0.8], [0.7, 0.7, 0.7])
    assert r.test == "mann-whitney" and r.statistic == 9.0
    assert r.p_value == pytest.approx(1 / math.comb(6, 3))
    # 5 vs 5 folds with ties, against every split of the pooled values enumerated
    a = np.array([0.61, 0.64, 0.60, 0.66, 0.63])
    b = np.array([0.55, 0.55, 0.55, 0.55, 0.60])  # skewed: Shapiro rejects
    pooled = np.concatenate([a, b])
    u_obs = stats.mannwhitneyu(a, b).statistic
    import itertools

    us = [stats.mannwhitneyu(pooled[list(ix)], np.delete(pooled, list(ix))).statistic
          for ix in itertools.combinations(range(10), 5)]
    r = S.compare_samples(a, b, alternative="greater")
    assert stats.shapiro(b).pvalue <= 0.05 and r.test == "mann-whitney"
    assert r.p_value == pytest.approx(np.mean(np.array(us) >= u_obs))


def test_degenerate_samples_do_not_crash():
    same = S.compare_samples([0.5] * 10, [0.5] * 10)
    assert not same.applicable and same.test is None and "identical" in same.reason
    # constant but different: normality not testable -> Mann-Whitney still works
    diff = S.compare_samples([0.8] * 10, [0.5] * 10)
    assert diff.test == "mann-whitney" and diff.applicable
    assert diff.p_value == pytest.approx(stats.mannwhitneyu([0.8] * 10, [0.5] * 10,
                                                            alternative="greater").pvalue)
    empty = S.compare_samples([float("nan")] * 3, [0.5, 0.6])
    assert not empty.applicable and "no finite scores" in empty.reason
    json.dumps(same.to_dict(), allow_nan=False)


def test_bh_matches_statsmodels_and_skips_not_applicable():
    p = [0.01, 0.04, None, 0.03, 0.2, 0.001]
    ref = multipletests([0.01, 0.04, 0.03, 0.2, 0.001], method="fdr_bh")[1]
    out = S.bh_adjust(p)
    assert out[2] is None
    assert np.allclose([out[i] for i in (0, 1, 3, 4, 5)], ref)


def _scores():
    rng = np.random.default_rng(7)
    sc: dict[str, dict[str, np.ndarray]] = {}
    for s in ("flat", "addressee-first", "dialogue-act-first"):
        for inf, mu in (("deterministic", 0.50), ("bayesian", 0.60)):
            sc[f"{s}-{inf}"] = {f"hit@{k}": np.round(rng.normal(mu + 0.1 * j, 0.03, 10), 4)
                                for j, k in enumerate((1, 3, 5))}
    sc["gillet"] = {f"hit@{k}": np.round(rng.normal(0.48 + 0.1 * j, 0.03, 10), 4)
                    for j, k in enumerate((1, 3, 5))}
    sc["majority"] = {f"hit@{k}": np.full(10, 0.2 + 0.1 * j) for j, k in enumerate((1, 3, 5))}
    return sc


def test_baseline_comparison_family_bh_and_stars():
    sc = _scores()
    cmp = S.compare_with_baselines(sc, [m for m in sc if S.is_proposed(m)],
                                   ["gillet", "majority"])
    assert len(cmp.tests) == 6 * 2 * 3
    raw = [t.p_value for t in cmp.tests]
    ref = multipletests(raw, method="fdr_bh")[1]
    assert np.allclose([t.p_adjusted for t in cmp.tests], ref)
    for model, by_metric in cmp.stars.items():
        for metric, entry in by_metric.items():
            mine = [t for t in cmp.tests if t.a == model and t.metric == metric]
            worst = max(t.p_adjusted for t in mine)
            assert entry["p_worst"] == pytest.approx(worst)
            assert entry["stars"] == S.stars(worst)
    # per-metric families: each metric's 12 tests corrected alone
    per = S.compare_with_baselines(sc, [m for m in sc if S.is_proposed(m)],
                                   ["gillet", "majority"], family="per-metric")
    h1 = [t for t in per.tests if t.metric == "hit@1"]
    assert np.allclose([t.p_adjusted for t in h1],
                       multipletests([t.p_value for t in h1], method="fdr_bh")[1])


def test_stars_thresholds():
    assert [S.stars(p) for p in (0.0005, 0.001, 0.009, 0.049, 0.05, None)] == [
        "***", "**", "**", "*", "", ""]


def test_srh_one_factor_equals_kruskal_with_ties():
    y = np.array([3, 1, 4, 1, 5, 9, 2, 6, 5, 3, 5, 8, 9, 7, 9, 3, 2, 3, 8, 4], dtype=float)
    g = np.array(list("aaaaaaabbbbbbbcccccc"))
    effects, d = S.scheirer_ray_hare(y, {"g": g})
    ref = stats.kruskal(*(y[g == k] for k in "abc"))
    assert len(effects) == 1
    assert effects[0].statistic == pytest.approx(ref.statistic)
    assert effects[0].p_value == pytest.approx(ref.pvalue)
    _, counts = np.unique(y, return_counts=True)
    assert d == pytest.approx(1 - (counts**3 - counts).sum() / (y.size**3 - y.size))
    assert d < 1


def test_srh_two_factors_hand_computed_balanced():
    # balanced 2x3 with 2 per cell, no ties: H_effect = SS_effect(ranks) / (N(N+1)/12)
    y = np.array([1.0, 2, 5, 6, 9, 10, 3, 4, 7, 8, 11, 12])
    a = np.array(["d"] * 6 + ["b"] * 6)
    b = np.array(["x", "x", "y", "y", "z", "z"] * 2)
    effects, d = S.scheirer_ray_hare(y, {"inference": a, "structure": b})
    r = stats.rankdata(y)
    n = y.size
    ms = n * (n + 1) / 12
    ss_a = sum(6 * (r[a == k].mean() - r.mean()) ** 2 for k in "db")
    ss_b = sum(4 * (r[b == k].mean() - r.mean()) ** 2 for k in "xyz")
    by = {e.name: e for e in effects}
    assert d == 1.0
    assert by["inference"].statistic == pytest.approx(ss_a / ms)
    assert by["structure"].statistic == pytest.approx(ss_b / ms)
    assert by["inference"].p_value == pytest.approx(stats.chi2.sf(ss_a / ms, 1))
    assert by["structure"].df == 2 and by["inference:structure"].df == 2


def _long(sc, metric):
    rows = []
    for m, by in sc.items():
        parsed = S.parse_proposed(m)
        if parsed:
            rows += [(v, parsed[1], parsed[0]) for v in by[metric]]
    return pd.DataFrame(rows, columns=["y", "inf", "st"])


def test_factorial_anova_matches_statsmodels_and_post_hoc():
    sc = _scores()
    fr = S.factorial_from_scores(sc, "hit@1")
    df = _long(sc, "hit@1")
    ref = anova_lm(ols("y ~ C(inf) * C(st)", data=df).fit(), typ=2)
    fit = ols("y ~ C(inf) * C(st)", data=df).fit()
    assert fr.applicable and fr.n == 60 and set(fr.cells.values()) == {10}
    by = {e.name: e for e in fr.anova}
    assert by["inference"].statistic == pytest.approx(ref.loc["C(inf)", "F"])
    assert by["structure"].p_value == pytest.approx(ref.loc["C(st)", "PR(>F)"])
    assert by["inference:structure"].sum_sq == pytest.approx(ref.loc["C(inf):C(st)", "sum_sq"])
    assert fr.shapiro_residuals_p == pytest.approx(stats.shapiro(fit.resid).pvalue)
    cells = [g["y"].to_numpy() for _, g in df.groupby(["inf", "st"])]
    assert fr.levene_p == pytest.approx(stats.levene(*cells, center="mean").pvalue)
    assert fr.method == ("anova" if fr.assumptions_met else "scheirer-ray-hare")
    assert fr.significant("inference")
    # post hoc: Bayesian > deterministic within each of the 3 structures (one-sided)
    ph = S.post_hoc({m: v for m, v in sc.items() if S.is_proposed(m)}, {"hit@1": fr})
    inf_tests = [t for t in ph if t.family.startswith("post hoc inference")]
    assert len(inf_tests) == 3
    t = next(t for t in inf_tests if t.a == "flat-bayesian")
    ref_t = S.compare_samples(sc["flat-bayesian"]["hit@1"], sc["flat-deterministic"]["hit@1"])
    assert t.b == "flat-deterministic" and t.p_value == pytest.approx(ref_t.p_value)
    assert t.alternative == "greater"
    # no correction is applied to these, so none is claimed (the report's "p adj. (BH)"
    # column showed the raw p for them)
    assert all(t.p_adjusted is None and t.correction == "none" for t in inf_tests)
    from hibridge.evaluation.report import statistics_markdown

    rep = {"post_hoc": [t.to_dict() for t in inf_tests], "baselines": {"tests": []}}
    rows = [r for r in statistics_markdown(rep).splitlines() if r.startswith("| Flat Bayesian")]
    assert len(rows) == 1 and "| unadjusted |" in rows[0]
    legacy = [dict(t.to_dict(), p_adjusted=t.p_value) for t in inf_tests]
    for d in legacy:
        del d["correction"]
    assert "| unadjusted |" in statistics_markdown({"post_hoc": legacy})


def test_structure_post_hoc_three_pairs_bh_within_inference():
    rng = np.random.default_rng(11)
    sc = {}
    for s, mu in (("flat", 0.4), ("addressee-first", 0.6), ("dialogue-act-first", 0.8)):
        v = np.round(rng.normal(mu, 0.02, 10), 4)
        for inf in ("deterministic", "bayesian"):  # same scores: no inference effect
            sc[f"{s}-{inf}"] = {"hit@1": v}
    fr = S.factorial_from_scores(sc, "hit@1")
    assert fr.significant("structure") and not fr.significant("inference")
    ph = S.post_hoc(sc, {"hit@1": fr})
    assert len(ph) == 6 and all(t.alternative == "two-sided" for t in ph)
    det = [t for t in ph if t.family == "post hoc structure deterministic hit@1"]
    assert len(det) == 3
    assert np.allclose([t.p_adjusted for t in det],
                       multipletests([t.p_value for t in det], method="fdr_bh")[1])
    assert all(t.correction == "fdr_bh" for t in ph)


def test_srh_used_when_assumptions_fail():
    rng = np.random.default_rng(5)
    vals, inf, st = [], [], []
    for i in ("deterministic", "bayesian"):
        for s in ("flat", "addressee-first", "dialogue-act-first"):
            v = rng.exponential(0.05, 10) + (0.1 if i == "bayesian" else 0.0)
            v[0] += 1.0  # an outlier in every cell: residuals far from normal
            vals += v.tolist()
            inf += [i] * 10
            st += [s] * 10
    fr = S.factorial_test(vals, inf, st, metric="hit@3")
    assert fr.method == "scheirer-ray-hare" and not fr.assumptions_met
    assert fr.effect("inference") is fr.srh[0]


def test_factorial_degenerate_inputs():
    same = S.factorial_test([0.5] * 12, ["d", "b"] * 6, ["x", "y", "z"] * 4)
    assert not same.applicable and "identical" in same.reason
    missing = S.factorial_test([0.1, 0.2, 0.3, 0.4], ["d", "d", "b", "b"], ["x", "x", "y", "y"])
    assert not missing.applicable and "cells" in missing.reason
    one_level = S.factorial_test([0.1, 0.2, 0.3, 0.5, 0.6, 0.7], ["d"] * 6, list("xxxyyy"))
    assert one_level.applicable and [e.name for e in one_level.srh] == ["structure"]
    assert one_level.srh[0].statistic == pytest.approx(
        stats.kruskal([0.1, 0.2, 0.3], [0.5, 0.6, 0.7]).statistic)
    # every cell constant but cells differ: no residual variance -> ANOVA n/a, SRH chosen
    const = S.factorial_test([0.1] * 3 + [0.2] * 3 + [0.3] * 3 + [0.4] * 3,
                             ["d"] * 6 + ["b"] * 6, (["x"] * 3 + ["y"] * 3) * 2)
    assert const.method == "scheirer-ray-hare" and const.anova[0].statistic is None
    json.dumps(const.to_dict(), allow_nan=False)


def test_run_statistics_serialises_to_strict_json():
    sc = _scores()
    sc["gate"] = {"roc_auc": np.full(10, 0.8)}
    rep = S.run_statistics(sc)
    d = rep.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert "gate" not in {t["b"] for t in d["baselines"]["tests"]}
    assert set(d["factorial"]) == {"hit@1", "hit@3", "hit@5"}
    assert d["baselines"]["stars"]["flat-bayesian"]["hit@1"]["stars"] in ("*", "**", "***")
    assert math.isfinite(json.loads(text)["alpha"])
    # no baselines at all: a note, no crash
    only = S.run_statistics({m: v for m, v in sc.items() if S.is_proposed(m)})
    assert only.baselines.tests == [] and any("no baselines" in n for n in only.notes)


def test_a_listed_model_without_scores_is_left_out_of_every_step():
    """An interrupted run's results name a model no fold finished: its tests are skipped, as
    the baseline tests and the factorial analysis already skipped it, not a KeyError."""
    sc = _scores()
    missing = "flat-deterministic"
    del sc[missing]
    rep = S.run_statistics(sc, proposed=[*(m for m in sc if S.is_proposed(m)), missing])
    assert missing not in {t["a"] for t in rep.to_dict()["baselines"]["tests"]}
    assert {t["a"] for t in rep.to_dict()["baselines"]["tests"]} == {
        m for m in sc if S.is_proposed(m)}


def test_corrected_paired_t_hand_computed():
    """Nadeau and Bengio on 4 folds: d = (.1, .1, .03, .1), mean .0825, SD .035 (by hand:
    squared deviations 3 x .0175^2 + .0525^2 = .003675, / 3 = .001225), k = 4 so
    n_test/n_train = 1/3: t = .0825 / (.035 sqrt(1/4 + 1/3)) = 3.0862, 3 df."""
    a, b = [0.6, 0.7, 0.65, 0.8], [0.5, 0.6, 0.62, 0.7]
    t = S.corrected_paired_test(a, b, test_train_ratio=1 / 3, label_a="m", label_b="base",
                                metric="hit@1")
    assert t.applicable and (t.n, t.df) == (4, 3)
    assert t.mean_diff == pytest.approx(0.0825) and t.sd_diff == pytest.approx(0.035)
    assert t.statistic == pytest.approx(0.0825 / (0.035 * math.sqrt(7 / 12)))
    assert t.statistic == pytest.approx(3.0862, abs=1e-4)
    assert t.p_value == pytest.approx(stats.t.sf(t.statistic, 3))
    assert 0.026 < t.p_value < 0.028
    # the correction only widens: the plain paired t-test of the same folds is more confident
    assert t.p_value > stats.ttest_rel(a, b, alternative="greater").pvalue
    # a fold without a score for one model is left out of both; unequal fold counts and
    # differences without spread are not testable, with the reason
    t = S.corrected_paired_test([0.6, np.nan, 0.65, 0.8, 0.7], [0.5, 0.6, 0.62, 0.7, np.nan],
                                test_train_ratio=0.25)
    assert t.n == 3 and t.mean_diff == pytest.approx((0.1 + 0.03 + 0.1) / 3)
    assert not S.corrected_paired_test([0.1, 0.2], [0.1], test_train_ratio=1).applicable
    same = S.corrected_paired_test([0.6, 0.7], [0.5, 0.6], test_train_ratio=1)
    assert not same.applicable and "differs by the same 0.1" in same.reason
    # the same up to rounding (an SD of 1e-17, which would give t = 1e16) is the same
    b10 = np.array([0.51, 0.54, 0.48, 0.56, 0.53, 0.50, 0.55, 0.52, 0.49, 0.57])
    assert 0 < np.std(NORMAL_A - b10, ddof=1) < 1e-15
    rounded = S.corrected_paired_test(NORMAL_A, b10, test_train_ratio=1 / 9)
    assert not rounded.applicable and rounded.p_value is None


def test_paired_tests_beside_the_papers_in_the_report():
    """run_statistics pairs every proposed x baseline x metric on its folds with 1/(k - 1)
    for k folds, BH over them all, and the report shows them after the paper's tests; a
    results file of an older hibridge without them gets them computed from its folds."""
    rng = np.random.default_rng(0)
    base = rng.uniform(0.5, 0.6, 10)
    sc = {"flat-bayesian": {"hit@1": base + 0.05 + rng.normal(0, 0.01, 10)},
          "logreg": {"hit@1": base}, "prior": {"hit@1": base - 0.1 + rng.normal(0, 0.05, 10)}}
    rep = S.run_statistics(sc, metrics=("hit@1",))
    paired = rep.paired
    assert [(t.a, t.b) for t in paired] == [("flat-bayesian", "logreg"), ("flat-bayesian", "prior")]
    assert all(t.test_train_ratio == pytest.approx(1 / 9) for t in paired)
    ref = [S.corrected_paired_test(sc["flat-bayesian"]["hit@1"], sc[b]["hit@1"],
                                   test_train_ratio=1 / 9).p_value for b in ("logreg", "prior")]
    assert [t.p_value for t in paired] == pytest.approx(ref)
    assert [t.p_adjusted for t in paired] == pytest.approx(
        list(multipletests(ref, method="fdr_bh")[1]))
    d = rep.to_dict()
    assert json.loads(json.dumps(d))["paired"][0]["df"] == 9
    from hibridge.evaluation.report import statistics_markdown

    md = statistics_markdown(d)
    head = "### Paired on the same folds, corrected for overlapping training sets"
    assert md.index(head) > md.index("### Proposed models vs baselines")
    section = md[md.index(head):].split("\n### ")[0]
    row = next(r for r in section.splitlines() if r.startswith("| Flat Bayesian NN | Logistic"))
    assert f"| {paired[0].n} |" in row and "(9)" in row
