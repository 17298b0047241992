"""Metrics against hand-computed values and scikit-learn."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.metrics import balanced_accuracy_score, f1_score, roc_auc_score, top_k_accuracy_score

from hibridge.errors import DataError
from hibridge.evaluation import metrics as M
from hibridge.taxonomy import JOINT_INDEX, builtin_hierarchy, ranking


def test_hit_at_k_hand_computed_ties_get_their_expected_credit():
    proba = np.array([
        [0.1, 0.5, 0.4, 0.0],    # true 0 is 3rd, no tie
        [0.25, 0.25, 0.25, 0.25],  # uniform: true 2 tied with all 4 -> credit k/4
        [0.0, 0.3, 0.3, 0.4],    # true 2: one class above, tied with class 1
    ])
    y = np.array([0, 2, 2])
    assert M.hit_at_k(proba, y, 1) == pytest.approx((0 + 1 / 4 + 0) / 3)
    assert M.hit_at_k(proba, y, 2) == pytest.approx((0 + 2 / 4 + 1 / 2) / 3)
    assert M.hit_at_k(proba, y, 3) == pytest.approx((1 + 3 / 4 + 1) / 3)
    assert M.hit_at_k(proba, y, 10) == 1.0
    # the runtime still picks one behaviour by class order
    assert ranking(proba)[1].tolist() == [0, 1, 2, 3]
    assert ranking(proba)[2].tolist() == [3, 1, 2, 0]


def test_hit_at_k_of_one_hot_and_uniform_predictions_does_not_depend_on_class_order():
    # a majority baseline is one-hot: its Hit@3 used to add whichever classes come first in
    # JOINT_CLASSES (here 0.75); the expected credit is 1 hit + 3 rows x 2 of 9 tied places
    one_hot = np.zeros((4, 10))
    one_hot[:, 0] = 1.0
    y = np.array([0, 1, 2, 5])
    assert M.hit_at_k(one_hot, y, 3) == pytest.approx((1 + 3 * 2 / 9) / 4)
    moved = np.roll(one_hot, 7, axis=1)  # the same prediction on a class at the end
    assert M.hit_at_k(moved, (y + 7) % 10, 3) == pytest.approx(M.hit_at_k(one_hot, y, 3))
    uniform = np.full((10, 10), 0.1)
    assert M.hit_at_k(uniform, np.zeros(10, dtype=int), 1) == pytest.approx(0.1)
    assert M.hit_at_k(uniform, np.arange(10), 5) == pytest.approx(0.5)
    # the reliability curve scores a tied top label the same way
    assert M.reliability_curve(uniform, np.zeros(10, dtype=int), bins=10).accuracy[0] == \
        pytest.approx(0.1)


def test_hit_at_k_with_permuted_labels():
    proba = np.array([[0.6, 0.3, 0.1], [0.2, 0.2, 0.6]])
    # column j holds class labels[j]
    assert M.hit_at_k(proba, np.array([2, 0]), 1, labels=[2, 0, 1]) == pytest.approx(0.5)
    assert M.hit_at_k(proba, np.array([2, 1]), 1, labels=[2, 0, 1]) == pytest.approx(1.0)
    with pytest.raises(DataError, match="permutation"):
        M.hit_at_k(proba, np.array([0, 1]), 1, labels=[0, 0, 1])


def test_hit_at_k_matches_sklearn_when_fold_lacks_classes():
    rng = np.random.default_rng(0)
    proba = rng.dirichlet(np.ones(10), size=200)
    y = rng.choice([0, 3, 4, 8], size=200)  # 6 of the 10 classes absent from this fold
    for k in (1, 3, 5):
        ref = top_k_accuracy_score(y, proba, k=k, labels=np.arange(10))
        assert M.hit_at_k(proba, y, k) == pytest.approx(ref)


def test_hit_at_k_rejects_unlabelled_rows():
    with pytest.raises(DataError, match="drop unlabelled"):
        M.hit_at_k(np.full((2, 10), 0.1), np.array([1, -1]), 1)


def test_ece_hand_computed():
    proba = np.array([[0.85, 0.15], [0.85, 0.15], [0.35, 0.65], [0.65, 0.35], [0.05, 0.95]])
    y = np.array([0, 1, 1, 0, 1])
    # bins of width 0.1: conf .85 -> acc .5 (gap .35, 2 rows); .65 -> acc 1 (gap .35, 2 rows);
    # .95 -> acc 1 (gap .05, 1 row). ECE = (2*.35 + 2*.35 + .05) / 5 = 0.29
    assert M.ece(proba, y, bins=10) == pytest.approx(0.29)
    curve = M.reliability_curve(proba, y, bins=10)
    assert curve.count.tolist() == [0, 0, 0, 0, 0, 0, 2, 0, 2, 1]
    assert curve.accuracy[8] == pytest.approx(0.5)
    assert np.isnan(curve.accuracy[0])
    assert M.ece(np.array([[1.0, 0.0]]), np.array([0])) == 0.0


def test_brier_and_nll_hand_computed():
    proba = np.array([[0.7, 0.2, 0.1], [0.5, 0.5, 0.0]])
    y = np.array([0, 2])
    assert M.brier(proba, y) == pytest.approx((0.14 + 1.5) / 2)
    assert M.nll(proba, y) == pytest.approx(-(math.log(0.7) + math.log(M.NLL_EPS)) / 2)
    out = M.behaviour_metrics(proba, y, ks=(1, 2))
    assert set(out) == {"hit@1", "hit@2", "ece", "brier", "nll"}
    assert out["hit@1"] == 0.5 and out["hit@2"] == 0.5


def test_head_accuracy_addressee_first():
    h = builtin_hierarchy("addressee-first")
    assert h.internal_nodes[:3] == ("SPEAK", "ALL", "INDIVIDUAL")
    y = np.array([JOINT_INDEX["Answer|INDIVIDUAL"], JOINT_INDEX["Question|ALL"],
                  JOINT_INDEX["Statement|ALL"]])
    n = y.size
    heads = {head: np.full((n, len(h.nodes[head].children)), 1.0 / len(h.nodes[head].children))
             for head in h.internal_nodes}
    # SPEAK: children (ALL, INDIVIDUAL). Rows: predict INDIVIDUAL, ALL, INDIVIDUAL -> 2/3 right
    heads["SPEAK"] = np.array([[0.2, 0.8], [0.9, 0.1], [0.4, 0.6]])
    # ALL head (INITIATIVE, RESPONSIVE): rows 1 and 2 pass; both INITIATIVE; predict I, R
    heads["ALL"] = np.array([[0.5, 0.5], [0.6, 0.4], [0.3, 0.7]])
    # ALL/INITIATIVE (Question, Statement): row 1 Question (right), row 2 Statement (wrong)
    heads["ALL/INITIATIVE"] = np.array([[0.5, 0.5], [0.8, 0.2], [0.9, 0.1]])
    acc = M.head_accuracy(heads, y, h)
    assert acc["SPEAK"] == pytest.approx(2 / 3)
    assert acc["ALL"] == pytest.approx(0.5)
    assert acc["ALL/INITIATIVE"] == pytest.approx(0.5)
    # INDIVIDUAL head: row 0 (RESPONSIVE) with a 2-way tie -> half a hit
    assert acc["INDIVIDUAL"] == pytest.approx(0.5)
    assert math.isnan(acc["ALL/RESPONSIVE"])  # no true path passes there


def test_joint_head_proba_inverts_path_products():
    h = builtin_hierarchy("dialogue-act-first")
    rng = np.random.default_rng(2)
    n = 7
    heads = {hd: rng.dirichlet(np.ones(len(h.nodes[hd].children)), size=n)
             for hd in h.internal_nodes}
    joint = np.ones((n, len(h.classes)))
    for ci, c in enumerate(h.classes):
        for head, child in h.decisions(c):
            joint[:, ci] *= heads[head][:, child]
    assert np.allclose(joint.sum(axis=1), 1.0)
    back = M.joint_head_proba(joint, h)
    for hd in h.internal_nodes:
        assert np.allclose(back[hd], heads[hd])


def test_gate_metrics_match_sklearn_and_degenerate_folds():
    rng = np.random.default_rng(3)
    speak = rng.integers(0, 2, 100)
    p = np.clip(speak * 0.3 + rng.random(100) * 0.7, 0, 1)
    pred = M.speaks(p, 0.5)
    out = M.gate_metrics(p, speak, 0.5)
    assert out["balanced_accuracy"] == pytest.approx(balanced_accuracy_score(speak, pred))
    assert out["f1"] == pytest.approx(f1_score(speak, pred))
    assert out["roc_auc"] == pytest.approx(roc_auc_score(speak, p))
    one = M.gate_metrics(np.array([0.2, 0.9]), np.array([1, 1]), 0.5)
    assert math.isnan(one["roc_auc"]) and math.isnan(one["balanced_accuracy"])
    assert one["f1"] == pytest.approx(2 / 3)
    assert M.speaks(np.array([0.5, 0.49]), 0.5).tolist() == [1, 0]


def test_end_to_end_hand_computed():
    speak = np.array([0, 0, 1, 1, 1, 1])
    y = np.array([-1, -1, 2, 5, -1, 0])
    p_speak = np.array([0.1, 0.8, 0.9, 0.7, 0.6, 0.2])
    proba = np.zeros((6, 10))
    proba[:, 0] = 1.0          # silent rows: anything
    proba[2, :] = 0.0
    proba[2, 2] = 1.0          # right behaviour
    proba[3, :] = 0.0
    proba[3, 4] = 1.0          # wrong behaviour (5 expected)
    # row 0 right (silent), row 1 wrong (spoke), row 2 right, row 3 wrong, row 4 right (spoke,
    # behaviour unknown), row 5 wrong (stayed silent although top-1 would be right) -> 3/6
    assert M.end_to_end(p_speak, 0.5, proba, speak, y) == pytest.approx(0.5)
    with pytest.raises(DataError, match="silent decision point"):
        M.end_to_end(p_speak, 0.5, proba, speak, np.array([1, -1, 2, 5, -1, 0]))


def test_fold_metrics_combines_everything_on_the_right_rows():
    h = builtin_hierarchy("addressee-first")
    rng = np.random.default_rng(9)
    n = 40
    speak = rng.integers(0, 2, n)
    behaviour = np.where(speak == 1, rng.integers(0, 10, n), -1)
    behaviour[:3] = np.where(speak[:3] == 1, -1, behaviour[:3])  # unknown robot behaviour
    heads = {hd: rng.dirichlet(np.ones(len(h.nodes[hd].children)), size=n)
             for hd in h.internal_nodes}
    proba = np.ones((n, 10))
    for ci, c in enumerate(h.classes):
        for head, child in h.decisions(c):
            proba[:, ci] *= heads[head][:, child]
    p_speak = rng.random(n)
    out = M.fold_metrics(proba, behaviour, speak, p_speak=p_speak, threshold=0.5,
                         head_proba=heads, hierarchy=h)
    lab = behaviour >= 0
    assert out["hit@3"] == M.hit_at_k(proba[lab], behaviour[lab], 3)
    assert out["nll"] == M.nll(proba[lab], behaviour[lab])
    assert out["head_acc:SPEAK"] == M.head_accuracy(
        {k: v[lab] for k, v in heads.items()}, behaviour[lab], h)["SPEAK"]
    assert out["end_to_end"] == M.end_to_end(p_speak, 0.5, proba, speak, behaviour)
    flat = M.fold_metrics(proba, behaviour, speak, head_proba={"SPEAK": proba},
                          hierarchy=builtin_hierarchy("flat"))
    assert not any(k.startswith("head_acc:") for k in flat) and "end_to_end" not in flat


def test_joint_head_proba_reads_columns_in_the_given_class_order():
    from hibridge.taxonomy import Hierarchy

    h = Hierarchy.from_spec("toy", {"R": {"A": "a", "B": {"B1": "b1", "B2": "b2"}}})
    joint = np.array([[0.5, 0.3, 0.2]])                 # a, b1, b2
    reordered = joint[:, [2, 0, 1]]                      # columns b2, a, b1
    heads = M.joint_head_proba(reordered, h, classes=("b2", "a", "b1"))
    np.testing.assert_allclose(heads["R"], [[0.5, 0.5]])
    np.testing.assert_allclose(heads["B"], [[0.6, 0.4]])  # b1 0.3 / 0.5, b2 0.2 / 0.5
    with pytest.raises(DataError, match="are not 'toy'"):
        M.joint_head_proba(joint, h, classes=("a", "b1", "c"))
