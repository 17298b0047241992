"""Cross-validation splits: hand-computed fold contents, grouping, stratification, errors."""

from __future__ import annotations

import numpy as np
import pytest

from hibridge.errors import ConfigError, DataError
from hibridge.evaluation.splits import (
    NO_BEHAVIOUR,
    fold_summary,
    strata,
    stratified_folds,
    train_validation_split,
)


def _check_partition(folds, n):
    tests = np.concatenate([te for _, te in folds])
    assert np.array_equal(np.sort(tests), np.arange(n))  # every point tested exactly once
    for tr, te in folds:
        assert np.intersect1d(tr, te).size == 0
        assert np.array_equal(np.union1d(tr, te), np.arange(n))


def test_strata_maps_unlabelled_to_own_stratum():
    assert strata([3, -1, 0, 9]).tolist() == [3, NO_BEHAVIOUR, 0, 9]
    with pytest.raises(DataError, match="-1 \\(no behaviour\\) or 0..9"):
        strata([10])


def test_turn_folds_hand_computed():
    # 10 of class 0, 10 of class 4 and 10 silent points: with 10 folds each test fold must hold
    # exactly one point of each stratum.
    labels = np.array([0] * 10 + [4] * 10 + [-1] * 10)
    rng = np.random.default_rng(1)
    labels = labels[rng.permutation(labels.size)]
    folds = stratified_folds(labels, n_folds=10, seed=3, unit="turn")
    assert len(folds) == 10
    _check_partition(folds, labels.size)
    for _, te in folds:
        assert sorted(labels[te].tolist()) == [-1, 0, 4]


def test_grouped_folds_never_share_a_conversation_and_are_stratified():
    # 20 conversations with identical composition (2 x class 1, 1 x class 7, 3 silent): a
    # 10-fold grouped split must put exactly 2 conversations in each test fold, hence exactly
    # 4 x class 1, 2 x class 7 and 6 silent points per fold.
    one = [1, 1, 7, -1, -1, -1]
    labels = np.array(one * 20)
    groups = np.repeat([f"c{i:02d}" for i in range(20)], len(one))
    folds = stratified_folds(labels, groups, n_folds=10, seed=0)
    _check_partition(folds, labels.size)
    seen: dict[str, int] = {}
    for k, (tr, te) in enumerate(folds):
        convs = set(groups[te])
        assert not convs & set(groups[tr])
        for c in convs:
            assert c not in seen, f"{c} is in folds {seen[c]} and {k}"
            seen[c] = k
        assert len(convs) == 2
        assert sorted(labels[te].tolist()) == sorted(one * 2)
    summary = fold_summary(folds, labels, groups)
    assert summary[0] == {"train": 108, "test": 12, "test_behaviour": 6,
                          "test_no_behaviour": 6, "test_conversations": 2}


def test_grouped_folds_keep_class_proportions_on_uneven_data():
    rng = np.random.default_rng(0)
    labels, groups = [], []
    for c in range(60):
        n = int(rng.integers(5, 30))
        labels += rng.choice([-1, -1, -1, 0, 2, 5], size=n).tolist()
        groups += [f"conv{c}"] * n
    labels, groups = np.array(labels), np.array(groups)
    folds = stratified_folds(labels, groups, n_folds=5, seed=1)
    _check_partition(folds, labels.size)
    overall = np.bincount(strata(labels), minlength=11) / labels.size
    for tr, te in folds:
        assert not set(groups[te]) & set(groups[tr])
        share = np.bincount(strata(labels[te]), minlength=11) / te.size
        assert np.abs(share - overall).max() < 0.08


def test_seed_changes_and_reproduces_folds():
    labels = np.array([0, 1, 2, -1] * 25)
    a = stratified_folds(labels, n_folds=5, seed=0, unit="turn")
    b = stratified_folds(labels, n_folds=5, seed=0, unit="turn")
    c = stratified_folds(labels, n_folds=5, seed=1, unit="turn")
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x[1], y[1]) for x, y in zip(a, c, strict=True))


def test_too_small_data_errors_name_the_counts():
    labels = np.array([0, -1, 1, -1] * 3)
    groups = np.repeat(["a", "b", "c"], 4)
    with pytest.raises(DataError, match="3 conversations \\(3 with a robot behaviour label\\) "
                                        "cannot fill 10 conversation-grouped folds: use fewer "
                                        "folds \\(--folds 3\\) or --split turn$"):
        stratified_folds(labels, groups, n_folds=10)
    # one conversation: no number of folds would do (the least is 2), so none is offered
    with pytest.raises(DataError, match="1 conversation \\(1 with a robot behaviour label\\) "
                                        "cannot fill 2 conversation-grouped folds: "
                                        "conversation-grouped folds need at least 2 "
                                        "conversations with a robot behaviour: give more "
                                        "data, or --split turn$"):
        stratified_folds(labels[:4], groups[:4], n_folds=2)
    with pytest.raises(DataError, match="6 decision points have a behaviour label, fewer than "
                                        "the 10 folds"):
        stratified_folds(labels, n_folds=10, unit="turn")
    with pytest.raises(ConfigError, match="needs the conversation id"):
        stratified_folds(labels, None, n_folds=2)
    with pytest.raises(ConfigError, match="unknown split unit"):
        stratified_folds(labels, groups, n_folds=2, unit="speaker")  # type: ignore[arg-type]


def test_train_validation_split_grouped_and_fallbacks():
    one = [0, 3, -1, -1]
    labels = np.array(one * 10)
    groups = np.repeat([f"c{i}" for i in range(10)], 4)
    tr, va = train_validation_split(labels, groups, fraction=0.2, seed=0)
    assert len(set(groups[va])) == 2 and not set(groups[va]) & set(groups[tr])
    assert tr.size == 32 and va.size == 8
    # 3 conversations (< 5 splits): ceil(0.2 * 3) = 1 whole conversation goes to validation
    tr, va = train_validation_split(labels[:12], groups[:12], fraction=0.2, seed=0)
    assert va.size == 4 and len(set(groups[:12][va])) == 1
    # a single conversation: falls back to a stratified turn split (1/5 of the rows)
    tr, va = train_validation_split(labels[:20], np.full(20, "only"), fraction=0.2, seed=0)
    assert va.size == 4 and tr.size == 16
    # turn unit, stratified: each stratum contributes 1/5 to validation
    tr, va = train_validation_split(np.array([0] * 10 + [-1] * 10), unit="turn", seed=2)
    assert sorted(np.array([0] * 10 + [-1] * 10)[va].tolist()) == [-1, -1, 0, 0]
    with pytest.raises(ConfigError, match="fraction"):
        train_validation_split(labels, groups, fraction=1.5)


def test_grouped_folds_on_real_spring_data(datasets_dir):
    from hibridge.data.importers.spring import import_spring
    from hibridge.features import decision_points

    root = datasets_dir / "spring-hospital"
    ds = import_spring(root / "dialogues", root / "dialogue_acts.csv")
    dp = decision_points(ds)
    folds = stratified_folds(dp.behaviour, dp.conversation_id, n_folds=10, seed=0)
    _check_partition(folds, len(dp))
    cid = np.asarray(dp.conversation_id).astype(str)
    for tr, te in folds:
        assert not set(cid[te]) & set(cid[tr])
        assert (dp.behaviour[te] >= 0).any()
