"""Decision paths: equal to scikit-learn's decision_path, rendered in the paper's format (raw
units), never ending in another class than the network's choice; trees are checked on load."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.tree import DecisionTreeClassifier

from hibridge.errors import BundleError
from hibridge.explain.paths import (
    DASHES,
    Decision,
    DecisionPath,
    Explanation,
    TreeModel,
    display_label,
    extract_path,
)
from hibridge.features import FEATURE_INDEX, FEATURE_NAMES


def appendix_c_tree() -> TreeModel:
    """A hand-built tree whose path reproduces the paper's Appendix C first head."""
    n = 46
    left = np.full(n, -1)
    right = np.full(n, -1)
    feature = np.full(n, -2)
    thr = np.full(n, -2.0)
    value = np.tile([[0.0, 1.0]], (n, 1))  # leaves predict INDIVIDUAL by default
    splits = {  # node: (feature, threshold, left child, right child)
        0: ("seq_chunk_speaker_3_ROBOT", 0.5, 1, 2),
        1: ("seq_chunk_addressee_2_ALL", 0.5, 3, 35),
        35: ("seq_chunk_utterance_type_4_Follow Up", 0.5, 36, 4),
        36: ("seq_chunk_utterance_type_3_Comment", 0.5, 37, 5),
        37: ("global_in_degree_2", 12.13, 6, 45),
    }
    for node, (f, t, lc, rc) in splits.items():
        feature[node], thr[node], left[node], right[node] = FEATURE_INDEX[f], t, lc, rc
    value[45] = [0.9, 0.1]
    return TreeModel(name="SPEAK", classes=("ALL", "INDIVIDUAL"), children_left=left,
                     children_right=right, feature=feature, threshold=thr, value=value,
                     n_node_samples=np.full(n, 10), impurity=np.zeros(n))


def appendix_c_point() -> np.ndarray:
    x = np.zeros(len(FEATURE_NAMES), dtype=np.float32)
    x[FEATURE_INDEX["seq_chunk_addressee_2_ALL"]] = 1.0
    x[FEATURE_INDEX["global_in_degree_2"]] = 12.3
    return x


def test_render_matches_appendix_c_line_by_line() -> None:
    path = extract_path(appendix_c_tree(), appendix_c_point(), choice="ALL")
    assert path.render_text().splitlines() == [
        "Decision path for head 'SPEAK':",
        "Predicted class: ALL",
        "----------------------------------------",
        "Node 0: seq_chunk_speaker_3_ROBOT = 0 <= 0.5 -> go left",
        "Node 1: seq_chunk_addressee_2_ALL = 1 > 0.5 -> go right",
        "Node 35: seq_chunk_utterance_type_4_Follow Up = 0 <= 0.5 -> go left",
        "Node 36: seq_chunk_utterance_type_3_Comment = 0 <= 0.5 -> go left",
        "Node 37: global_in_degree_2 = 12.3 s > 12.1 s -> go right",
        "=> Leaf node 45: predict class ALL",
    ]
    assert DASHES == "-" * 40
    assert path.agrees and path.leaf == 45
    assert all(s.holds and s.condition().holds(appendix_c_point()) for s in path.steps)


def test_plain_numbers_without_units() -> None:
    path = extract_path(appendix_c_tree(), appendix_c_point(), choice="ALL")
    lines = path.render_text(units=False).splitlines()
    assert lines[3] == "Node 0: seq_chunk_speaker_3_ROBOT = 0.000 <= 0.500 -> go left"
    assert lines[7] == "Node 37: global_in_degree_2 = 12.300 > 12.130 -> go right"


def test_disagreeing_surrogate_shows_the_nearest_agreeing_path() -> None:
    """The network chose INDIVIDUAL but the point's own leaf (45) predicts ALL: the shown path
    goes to the nearest INDIVIDUAL leaf (6: one failed condition), says so, and marks the step
    the point does not meet."""
    x = appendix_c_point()
    path = extract_path(appendix_c_tree(), x, choice="INDIVIDUAL")
    assert not path.agrees and path.surrogate_leaf == 45 and path.surrogate_class == "ALL"
    assert path.leaf == 6 and path.leaf_class == "INDIVIDUAL"
    lines = path.render_text().splitlines()
    assert lines[1] == "Predicted class: INDIVIDUAL"
    assert lines[2].startswith("Note: the surrogate tree disagrees with the network here "
                               "(its own leaf 45 predicts ALL)")
    # never a false inequality: the unmet step says what it would need
    assert lines[-2] == ("Node 37: global_in_degree_2 = 12.3 s, would need <= 12.1 s -> go left"
                         "  (not met here)")
    assert lines[-1] == "=> Leaf node 6: predict class INDIVIDUAL"
    assert [s.holds for s in path.steps] == [True, True, True, True, False]
    assert [s.node for s in path.holding_steps] == [0, 1, 35, 36]
    assert not path.steps[-1].condition().holds(x)
    assert "predict class ALL" not in path.render_text()


def test_a_class_the_surrogate_never_predicts_shows_no_conditions() -> None:
    tree = appendix_c_tree()
    tree = TreeModel(**{**tree.__dict__, "classes": ("ALL", "INDIVIDUAL")})
    only_all = TreeModel(**{**tree.__dict__, "value": np.tile([[1.0, 0.0]], (tree.n_nodes, 1))})
    path = extract_path(only_all, appendix_c_point(), choice="INDIVIDUAL")
    assert path.steps == () and path.leaf == -1 and not path.agrees
    assert path.render_text().splitlines()[-1] == ("=> no leaf of this surrogate predicts "
                                                  "INDIVIDUAL")


def test_flat_label_and_header() -> None:
    assert display_label("Follow-up|ALL") == "FOLLOW UP/ALL"
    assert display_label("Follow-up") == "FOLLOW UP"
    assert display_label("Acknowledgement|INDIVIDUAL") == "ACKNOWLEDGEMENT/INDIVIDUAL"
    assert display_label("RESPONSIVE") == "RESPONSIVE"
    tree = appendix_c_tree()
    tree = TreeModel(**{**tree.__dict__, "classes": ("Follow-up|ALL", "Question|INDIVIDUAL")})
    p = extract_path(tree, appendix_c_point(), choice="Follow-up|ALL")
    exp = Explanation(decision=Decision(0.8, True, "Follow-up|ALL", (("Follow-up|ALL", 0.6),),
                                        1.0, 0.0),
                      structure="flat", paths=(p,), speaker_list=("left", "right", "robot"),
                      participant_names={"part_1": "left"})
    lines = exp.render_text().splitlines()
    assert lines[0] == "Predicted class: FOLLOW UP/ALL"
    assert lines[-1] == "=> Leaf node 45: predict class FOLLOW UP/ALL"


def test_hierarchical_render_blank_line_between_heads_and_json_round_trip() -> None:
    tree = appendix_c_tree()
    p1 = extract_path(tree, appendix_c_point(), choice="ALL")
    p2 = extract_path(tree, np.zeros(158), head="ALL", choice="INDIVIDUAL")
    assert p2.agrees
    exp = Explanation(decision=Decision(0.7, True, "Answer|ALL", (("Answer|ALL", 0.5),
                                                                  ("Question|ALL", 0.3)), 1.2, 0.1),
                      structure="addressee-first", paths=(p1, p2),
                      speaker_list=("left", "robot"), participant_names={"part_1": "left"},
                      conversation_id="c1", after_turn=3)
    text = exp.render_text()
    assert text == p1.render_text() + "\n\n" + p2.render_text()
    assert "Decision path for head 'ALL':" in text
    back = Explanation.from_dict(json.loads(exp.to_json()))
    assert back == exp
    assert DecisionPath.from_dict(p2.to_dict()) == p2


def test_paths_equal_sklearn_decision_path_on_fitted_trees() -> None:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(300, 158)).astype(np.float32)
    X[:, :20] = (X[:, :20] > 0).astype(np.float32)
    y = (X[:, 5] > 0.5).astype(int) * 2 + (X[:, 140] > 0.3)
    sk = DecisionTreeClassifier(max_depth=5, random_state=0).fit(X, y)
    tm = TreeModel.from_sklearn("t", sk, ["a", "b", "c", "d"])
    dp = sk.decision_path(X).toarray()
    assert np.array_equal(tm.decision_path(X), dp)
    assert np.array_equal(tm.apply(X), sk.apply(X))
    assert list(tm.predict(X)) == [["a", "b", "c", "d"][k] for k in sk.predict(X)]
    for i in range(30):
        path = extract_path(tm, X[i])
        visited = list(np.nonzero(dp[i])[0])
        assert [s.node for s in path.steps] == visited[:-1]  # the leaf is skipped
        assert path.leaf == visited[-1]
        for s, nxt in zip(path.steps, visited[1:], strict=True):
            assert s.went_left == (nxt == sk.tree_.children_left[s.node])
            assert s.went_left == (X[i, FEATURE_INDEX[s.feature]] <= s.threshold)


def test_tree_model_rejects_broken_arrays() -> None:
    tree = appendix_c_tree()
    bad = dict(tree.__dict__)
    bad["children_left"] = tree.children_left.copy()
    bad["children_left"][0] = 99
    with pytest.raises(BundleError, match="broken child links"):
        TreeModel(**bad)
    bad = dict(tree.__dict__)
    bad["value"] = tree.value[:, :1]
    with pytest.raises(BundleError, match="value has shape"):
        TreeModel(**bad)


@pytest.mark.parametrize(("node", "side", "child", "message"), [
    (37, "children_right", 1, "the child links loop or join"),    # back to an ancestor
    (36, "children_left", 36, "the child links loop or join"),    # to itself
    (35, "children_left", 4, "the child links loop or join"),     # both children node 4
    (37, "children_left", -1, "broken child links"),              # out of range
    (37, "children_right", 46, "broken child links"),
])
def test_looping_or_out_of_range_children_are_refused(node: int, side: str, child: int,
                                                      message: str) -> None:
    tree = appendix_c_tree()
    bad = dict(tree.__dict__)
    bad[side] = getattr(tree, side).copy()
    bad[side][node] = child
    with pytest.raises(BundleError, match=message):
        TreeModel(**bad)


def test_nan_thresholds_are_refused() -> None:
    tree = appendix_c_tree()
    bad = dict(tree.__dict__)
    bad["feature"] = tree.feature.copy()
    bad["feature"][3] = 0  # node 3 becomes a split whose children are two unused leaves
    bad["children_left"], bad["children_right"] = tree.children_left.copy(), \
        tree.children_right.copy()
    bad["children_left"][3], bad["children_right"][3] = 7, 8
    bad["threshold"] = tree.threshold.copy()
    bad["threshold"][3] = 0.5
    TreeModel(**bad)  # still a tree: fine
    bad["threshold"][3] = float("nan")
    with pytest.raises(BundleError, match="non-finite"):
        TreeModel(**bad)


def test_truncated_tree_cuts_and_drops_useless_splits() -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 158)).astype(np.float32)
    y = (X[:, 140] > 0).astype(int) + (X[:, 141] > 1.0)
    sk = DecisionTreeClassifier(max_depth=8, random_state=0).fit(X, y)
    tm = TreeModel.from_sklearn("t", sk, ["a", "b", "c"])
    for d in (1, 2, 3, 5):
        cut = tm.truncated(d)
        assert cut.depth <= d
        sk_d = DecisionTreeClassifier(max_depth=d, random_state=0).fit(X, y)
        # same greedy splits: the cut tree predicts like a tree grown to depth d
        assert np.mean(cut.predict(X) == np.asarray(["a", "b", "c"], dtype=object)[
            sk_d.predict(X)]) > 0.98
        for node in range(cut.n_nodes):  # no split whose two leaves predict the same class
            lc, rc = cut.children_left[node], cut.children_right[node]
            if lc >= 0 and cut.is_leaf(lc) and cut.is_leaf(rc):
                assert cut.node_class(lc) != cut.node_class(rc)


def test_split_modules_keep_the_old_import_paths() -> None:
    import hibridge.explain.paths as paths
    from hibridge.explain import explanation, trees

    for name in ("Decision", "Explanation", "Narration", "Narrator", "WHO_HEADING",
                 "WHAT_HEADING"):
        assert getattr(paths, name) is getattr(explanation, name)
    assert paths.TreeModel is trees.TreeModel
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        _ = paths.Nope


def test_contributions_decompose_the_leafs_share_and_rank_the_reasons() -> None:
    """Each step's contribution is what it adds to the share of the path's class (its child's
    share minus its node's), so they sum to the leaf's share minus the root's
    (treeinterpreter's decomposition). The narrators state the steps that lead towards the
    class first: a root split on the path of both outcomes is no reason for either."""
    from hibridge.explain.narrate import _top

    rng = np.random.default_rng(5)
    X = rng.normal(size=(400, 158)).astype(np.float32)
    y = (X[:, 7] > 0.2).astype(int) + (X[:, 150] > -0.5)
    sk = DecisionTreeClassifier(max_depth=4, random_state=0).fit(X, y)
    tm = TreeModel.from_sklearn("t", sk, ["a", "b", "c"])
    share = tm.value / tm.value.sum(axis=1, keepdims=True)
    for i in range(40):
        path = extract_path(tm, X[i])
        k = tm.classes.index(path.surrogate_class or path.predicted)
        total = sum(s.contribution for s in path.steps)
        assert total == pytest.approx(share[path.leaf, k] - share[0, k], abs=1e-12)
        chosen = _top(path.steps, 2)
        toward = sorted((s for s in path.steps if s.contribution > 0),
                        key=lambda s: -s.contribution)
        if toward:
            assert chosen == toward[:2] and all(s.contribution > 0 for s in chosen)
    # by hand: "b" has 50 % at the root, 80 % at node 1 (+0.3), then 95 % at leaf 4 (+0.15)
    # or 60 % at leaf 3 (-0.2: that split leads away from "b")
    left, right = np.array([1, 3, -1, -1, -1]), np.array([2, 4, -1, -1, -1])
    feature = np.array([FEATURE_INDEX["seq_chunk_present_5"],
                        FEATURE_INDEX["seq_chunk_present_4"], -2, -2, -2])
    thr = np.array([0.5, 0.5, -2.0, -2.0, -2.0])
    value = np.array([[0.5, 0.5], [0.2, 0.8], [0.9, 0.1], [0.4, 0.6], [0.05, 0.95]])
    hand = TreeModel(name="G", classes=("a", "b"), children_left=left, children_right=right,
                     feature=feature, threshold=thr, value=value,
                     n_node_samples=np.array([100, 50, 50, 20, 30]),
                     impurity=np.array([0.5, 0.32, 0.18, 0.48, 0.095]))
    x = np.zeros(len(FEATURE_NAMES), dtype=np.float32)
    x[FEATURE_INDEX["seq_chunk_present_4"]] = 1.0  # node 0 left, node 1 right: leaf 4, "b"
    steps = extract_path(hand, x).steps
    assert [round(s.contribution, 6) for s in steps] == [0.3, 0.15]
    assert [s.node for s in _top(steps, 2)] == [0, 1]
    y_ = np.zeros(len(FEATURE_NAMES), dtype=np.float32)  # node 0 left, node 1 left: leaf 3
    steps = extract_path(hand, y_).steps
    assert [round(s.contribution, 6) for s in steps] == [0.3, -0.2]
    assert [s.node for s in _top(steps, 2)] == [0]  # the split that leads away is not said
