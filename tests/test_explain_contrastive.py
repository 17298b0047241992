"""Contrastive explanations consistent over the whole hierarchy path of the alternative.

The hand-built case: a two-head hierarchy (SPEAK decides ALL vs INDIVIDUAL, the INDIVIDUAL head
decides Answer vs Follow-up) whose two trees both split on the last turn's duration. Looking at
the parting head alone says "longer than 2.5 s", which routes the point to a third behaviour;
the joint search finds the one condition after which both trees choose the runner-up."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import (  # noqa: E402
    NAMES,
    StubBundle,
    StubModel,
    apply_contrast,
    check_contrast,
    synthetic_X,
)

from hibridge.explain import (  # noqa: E402
    Contrast,
    Decision,
    Explanation,
    TemplateNarrator,
    TreeModel,
    contrast,
    explain_features,
    extract_path,
    fit_surrogates,
    nearest_leaf,
)
from hibridge.explain.contrastive import NO_CHANGE, joint_counterfactual  # noqa: E402
from hibridge.explain.inputs import TREE_FEATURES  # noqa: E402
from hibridge.explain.paths import leaf_routes  # noqa: E402
from hibridge.explain.surrogates import SurrogateSet  # noqa: E402
from hibridge.features import FEATURE_INDEX, FEATURE_NAMES  # noqa: E402
from hibridge.taxonomy import Hierarchy  # noqa: E402

DUR, DEG = "seq_chunk_duration_5", "global_in_degree_0"
CHOSEN, RUNNER_UP, THIRD = "Answer|ALL", "Follow-up|INDIVIDUAL", "Answer|INDIVIDUAL"
HIER = Hierarchy.from_spec("toy", {"SPEAK": {"ALL": CHOSEN, "INDIVIDUAL": {
    "Answer": THIRD, "Follow-up": RUNNER_UP}}})


def tree(name: str, classes: tuple[str, ...],
         splits: dict[int, tuple[str, float, int, int]], leaves: dict[int, str],
         names: tuple[str, ...] = FEATURE_NAMES) -> TreeModel:
    """A tree from {node: (feature, threshold, left, right)} and {leaf: class}, on the inputs
    ``names`` (TREE_FEATURES for a tree that splits on a derived input)."""
    n = 1 + max([*splits, *leaves])
    left, right = np.full(n, -1), np.full(n, -1)
    feature, thr = np.full(n, -2), np.full(n, -2.0)
    value = np.zeros((n, len(classes)))
    for node, (f, t, lc, rc) in splits.items():
        feature[node], thr[node], left[node], right[node] = names.index(f), t, lc, rc
        value[node, 0] = 1.0
    for node, cls in leaves.items():
        value[node, classes.index(cls)] = 1.0
    return TreeModel(name=name, classes=classes, children_left=left, children_right=right,
                     feature=feature, threshold=thr, value=value,
                     n_node_samples=np.full(n, 10), impurity=np.zeros(n), feature_names=names)


def surrogates(individual: TreeModel) -> SurrogateSet:
    """SPEAK: duration <= 2.5 s -> ALL, else INDIVIDUAL; ``individual`` for the other head."""
    speak = tree("SPEAK", ("ALL", "INDIVIDUAL"), {0: (DUR, 2.5, 1, 2)},
                 {1: "ALL", 2: "INDIVIDUAL"})
    return SurrogateSet(hierarchy=HIER, trees={"SPEAK": speak, "INDIVIDUAL": individual},
                        reports={}, max_depth=2, seed=0, holdout=0.25, behaviour_rows="speak",
                        joint_fidelity=1.0, n_points=0)


def individual_tree() -> TreeModel:
    """duration <= 4.5 s: (in-degree <= 10.5 s -> Answer, else Follow-up); > 4.5 s: Follow-up."""
    return tree("INDIVIDUAL", ("Answer", "Follow-up"),
                {0: (DUR, 4.5, 1, 4), 1: (DEG, 10.5, 2, 3)},
                {2: "Answer", 3: "Follow-up", 4: "Follow-up"})


def under_way() -> np.ndarray:
    """A point of a conversation under way: its last two turns had, 30 s spoken so far (so
    the counterfactuals below are changes that could hold; tests at the end restrict them)."""
    x = np.zeros(len(FEATURE_NAMES))
    x[FEATURE_INDEX["seq_chunk_present_4"]] = x[FEATURE_INDEX["seq_chunk_present_5"]] = 1.0
    x[FEATURE_INDEX["global_out_degree_1"]] = 30.0
    return x


def point(duration: float, degree: float) -> np.ndarray:
    x = under_way()
    x[FEATURE_INDEX[DUR]], x[FEATURE_INDEX[DEG]] = duration, degree
    return x


def explanation(ss: SurrogateSet, x: np.ndarray) -> Explanation:
    """The explanation of a network that chose Answer|ALL with Follow-up|INDIVIDUAL second."""
    top = ((CHOSEN, 0.5), (RUNNER_UP, 0.3), (THIRD, 0.2))
    d = Decision(0.9, True, CHOSEN, top, 1.0, 0.0)
    paths = (extract_path(ss.trees["SPEAK"], x, head="SPEAK", choice="ALL"),)
    return Explanation(d, "toy", paths, ("left", "right"), NAMES,
                       extras={"x": x, "head_proba": {"SPEAK": {"ALL": 0.5, "INDIVIDUAL": 0.5}}})


def test_joint_search_avoids_the_third_class_of_the_single_head_answer() -> None:
    ss = surrogates(individual_tree())
    x = point(1.0, 9.9)
    # today's single-head answer: the nearest INDIVIDUAL leaf of SPEAK says "> 2.5 s"...
    leaf, single = nearest_leaf(ss.trees["SPEAK"], x, "INDIVIDUAL")
    assert leaf == 2 and [(s.step.feature, s.needed) for s in single] == [(DUR, "right")]
    moved = point(2.6, 9.9)
    # ... but then the INDIVIDUAL tree answers: a third behaviour
    assert HIER.classes[int(ss.follow(moved[None, :])[0])] == THIRD
    c = contrast(explanation(ss, x), ss)
    assert isinstance(c, Contrast) and c.alternative == RUNNER_UP and c.head == "SPEAK"
    # one feature (duration > 4.5 s, at the INDIVIDUAL head) beats two features
    # (duration > 2.5 s and in-degree > 10.5 s), although those are nearer (1.5 + 0.6 s < 3.5 s)
    assert [(s.head, s.step.node, s.step.feature, s.step.threshold, s.needed)
            for s in c.splits] == [("INDIVIDUAL", 0, DUR, 4.5, "right")]
    assert c.target_leaves == (("SPEAK", 2), ("INDIVIDUAL", 4)) and c.target_leaf == 2
    assert c.leaf == 1 and c.reachable
    assert c.render_text(units=False).splitlines()[-2:] == [
        "Changes that lead every head tree on the path to FOLLOW UP/INDIVIDUAL "
        "(head 'SPEAK' leaf 2, head 'INDIVIDUAL' leaf 4):",
        "Head 'INDIVIDUAL', node 0: seq_chunk_duration_5 = 1.000, would need > 4.500 "
        "-> go right"]
    d = c.to_dict()
    assert d["splits"][0]["head"] == "INDIVIDUAL" and d["splits"][0]["needed"] == "right"
    assert d["target_leaves"] == [{"head": "SPEAK", "leaf": 2},
                                  {"head": "INDIVIDUAL", "leaf": 4}]
    assert "It would have chosen the other option if " in c.narrate(NAMES)
    reached = HIER.classes[int(ss.follow(apply_contrast(c, ss, x)[None, :])[0])]
    assert reached == RUNNER_UP
    assert check_contrast(c, explanation(ss, x), ss) == "contrast_changes"


def test_conditions_from_two_heads_root_first_and_the_nearest_wins_a_tie_in_count() -> None:
    # INDIVIDUAL: Follow-up when duration <= 6.0 s and in-degree > 10.5 s, or duration > 6.0 s
    ind = tree("INDIVIDUAL", ("Answer", "Follow-up"),
               {0: (DUR, 6.0, 1, 4), 1: (DEG, 10.5, 2, 3)},
               {2: "Answer", 3: "Follow-up", 4: "Follow-up"})
    ss = surrogates(ind)
    # from (1.0 s, 20 s): one feature either way, "> 2.5 s" (SPEAK) is nearer than "> 6.0 s"
    c = contrast(explanation(ss, point(1.0, 20.0)), ss)
    assert [(s.head, s.step.node, s.needed) for s in c.splits] == [("SPEAK", 0, "right")]
    # from (1.0 s, 3.0 s): "> 6.0 s" (one feature) beats "> 2.5 s and in-degree > 10.5 s"
    c = contrast(explanation(ss, point(1.0, 3.0)), ss)
    assert [(s.head, s.step.node, s.needed) for s in c.splits] == [("INDIVIDUAL", 0, "right")]
    # an INDIVIDUAL head deciding on the in-degree only: two features, stated root first
    both = tree("INDIVIDUAL", ("Answer", "Follow-up"), {0: (DEG, 10.5, 1, 2)},
                {1: "Answer", 2: "Follow-up"})
    ss = surrogates(both)
    x = point(1.0, 3.0)
    c = contrast(explanation(ss, x), ss)
    assert [(s.head, s.step.feature, s.step.threshold, s.needed) for s in c.splits] == [
        ("SPEAK", DUR, 2.5, "right"), ("INDIVIDUAL", DEG, 10.5, "right")]
    assert HIER.classes[int(ss.follow(apply_contrast(c, ss, x)[None, :])[0])] == RUNNER_UP


def test_no_consistent_combination_is_said_plainly_and_states_no_conditions() -> None:
    # SPEAK needs duration > 2.5 s, the INDIVIDUAL head predicts Follow-up only at <= 1.5 s
    ind = tree("INDIVIDUAL", ("Answer", "Follow-up"), {0: (DUR, 1.5, 1, 2)},
               {1: "Follow-up", 2: "Answer"})
    ss = surrogates(ind)
    e = explanation(ss, point(1.0, 3.0))
    c = contrast(e, ss)
    assert c.target_leaf is None and c.splits == () and c.target_leaves == ()
    assert not c.reachable and c.never_head is None
    assert c.render_text().splitlines()[-1] == (
        "No change of the situation makes the surrogate trees choose FOLLOW UP/INDIVIDUAL: no "
        "leaves of the head trees on the path to FOLLOW UP/INDIVIDUAL that predict its "
        "branches are compatible.")
    assert c.narrate(NAMES).endswith(". " + NO_CHANGE)
    assert c.to_dict()["target_leaf"] is None and c.to_dict()["splits"] == []
    n = TemplateNarrator().narrate(e, c)
    runner = n.text[n.text.index("Why not the runner-up?"):]
    assert runner.endswith("No change of the situation makes the robot's simplified rules "
                           "choose it.")
    assert "counterfactual" not in {f.kind for f in n.facts}
    assert check_contrast(c, e, ss) == "contrast_unreachable"
    cf = joint_counterfactual(ss, point(1.0, 3.0), RUNNER_UP)
    assert not cf.found and cf.splits == ()


def test_a_head_that_never_predicts_its_branch_is_named() -> None:
    ind = tree("INDIVIDUAL", ("Answer", "Follow-up"), {0: (DUR, 1.5, 1, 2)},
               {1: "Answer", 2: "Answer"})
    ss = surrogates(ind)
    c = contrast(explanation(ss, point(1.0, 3.0)), ss)
    assert c.target_leaf is None and c.never_head == "INDIVIDUAL" and not c.splits
    assert "the surrogate of head 'INDIVIDUAL' never predicts the branch towards FOLLOW " \
           "UP/INDIVIDUAL" in c.render_text()


def test_trees_that_already_reach_the_alternative_change_nothing() -> None:
    ss = surrogates(individual_tree())
    x = point(5.0, 3.0)  # SPEAK: INDIVIDUAL; INDIVIDUAL: duration > 4.5 s -> Follow-up
    c = contrast(explanation(ss, x), ss)
    assert c.splits == () and c.target_leaves == (("SPEAK", 2), ("INDIVIDUAL", 4))
    assert c.render_text().splitlines()[-1] == (
        "The surrogate trees themselves already reach FOLLOW UP/INDIVIDUAL (head 'SPEAK' leaf "
        "2, head 'INDIVIDUAL' leaf 4).")
    assert c.narrate(NAMES).endswith("although its simplified rules lean the other way here.")
    # the third behaviour from (1.0 s, 3.0 s): duration > 2.5 s is enough, at SPEAK
    c = contrast(explanation(ss, point(1.0, 3.0)), ss, alternative=THIRD)
    assert [(s.head, s.step.node, s.needed) for s in c.splits] == [("SPEAK", 0, "right")]


def _brute_force(ss: SurrogateSet, x: np.ndarray, alternative: str
                 ) -> tuple[int, float, tuple[int, ...]] | None:
    """(features changed, distance, leaf ids) of the best combination, by enumerating them."""
    h = ss.hierarchy
    levels = []
    for head, child in h.decisions(alternative):
        t = ss.trees[head]
        label = h.nodes[h.nodes[head].children[child]].label
        levels.append([(leaf, route, t) for leaf, route in leaf_routes(t)
                       if t.node_class(leaf) == label])
    v = TreeModel._as_float32(x)
    best = None
    for combo in itertools.product(*levels):
        lo = np.full(len(v), -np.inf)
        hi = np.full(len(v), np.inf)
        for _, route, t in combo:
            for node, left in route:
                f, thr = int(t.feature[node]), float(t.threshold[node])
                if left:
                    hi[f] = min(hi[f], thr)
                else:
                    lo[f] = max(lo[f], thr)
        if np.any(lo >= hi):
            continue
        out = (v <= lo) | (v > hi)
        gap = float(np.sum(np.where(v <= lo, lo - v, 0.0)[out])
                    + np.sum(np.where(v > hi, v - hi, 0.0)[out]))
        key = (int(out.sum()), gap, tuple(leaf for leaf, _, _ in combo))
        if best is None or key < best:  # integer values, x.5 thresholds: exact distances
            best = key
    return best


def test_the_search_finds_what_enumerating_every_combination_finds() -> None:
    rng = np.random.default_rng(3)
    feats = (DUR, DEG, "seq_chunk_duration_4")
    for trial in range(60):
        trees = {}
        for head, classes in (("SPEAK", ("ALL", "INDIVIDUAL")),
                              ("INDIVIDUAL", ("Answer", "Follow-up"))):
            splits = {0: (feats[rng.integers(3)], float(rng.integers(1, 9)) + 0.5, 1, 2),
                      1: (feats[rng.integers(3)], float(rng.integers(1, 9)) + 0.5, 3, 4),
                      2: (feats[rng.integers(3)], float(rng.integers(1, 9)) + 0.5, 5, 6)}
            leaves = {n: classes[int(rng.integers(2))] for n in (3, 4, 5, 6)}
            trees[head] = tree(head, classes, splits, leaves)
        ss = SurrogateSet(hierarchy=HIER, trees=trees, reports={}, max_depth=2, seed=0,
                          holdout=0.25, behaviour_rows="speak", joint_fidelity=1.0, n_points=0)
        x = under_way()
        for f in feats:
            x[FEATURE_INDEX[f]] = float(rng.integers(0, 10))
        for alt in (RUNNER_UP, THIRD):
            cf = joint_counterfactual(ss, x, alt)
            brute = _brute_force(ss, x, alt)
            where = (trial, alt)
            if brute is None:
                assert not cf.found, where
                continue
            assert cf.found, where
            assert tuple(leaf for _, leaf in cf.leaves) == brute[2], where
            assert len(cf.splits) == brute[0], where
            assert sum(abs(s.step.value - s.step.threshold) for s in cf.splits) == \
                pytest.approx(brute[1]), where
        for alt in (RUNNER_UP, THIRD):  # and the contrast reaches it (or says it cannot)
            e = explanation(ss, x)
            check_contrast(contrast(e, ss, alternative=alt), e, ss)


@pytest.mark.parametrize("structure", ["flat", "addressee-first", "dialogue-act-first"])
def test_fitted_trees_contrasts_reach_the_alternative(structure: str) -> None:
    X = synthetic_X(400, seed=6)
    m = StubModel(structure, seed=4)
    b = StubBundle(m)
    ss = fit_surrogates(X, b, max_depth=4)
    kinds = set()
    for i in range(0, 400, 8):
        e = explain_features(X[i], b, ss, names=NAMES)
        for alt, _ in e.decision.top[1:]:
            kinds.add(check_contrast(contrast(e, ss, alternative=alt), e, ss))
    assert "contrast_changes" in kinds


# --------------------------------------------------------------------------------------
# Only changes that could hold at that point of the conversation
# --------------------------------------------------------------------------------------

EDGE_32, EDGE_21 = "global_time_edge_3_2", "global_time_edge_2_1"


def _runner_up(ss: SurrogateSet, x: np.ndarray) -> str:
    e = explanation(ss, x)
    text = TemplateNarrator().narrate(e, contrast(e, ss)).text
    return text[text.index("Why not the runner-up?"):]


def _always_follow_up() -> TreeModel:
    return tree("INDIVIDUAL", ("Answer", "Follow-up"), {}, {0: "Follow-up"})


def test_no_condition_on_a_participant_who_does_not_exist() -> None:
    # SPEAK: INDIVIDUAL if the third participant spoke to the second for more than 4.9 s, or
    # the second to the first for more than 20.5 s; the conversation has two people (NAMES)
    speak = tree("SPEAK", ("ALL", "INDIVIDUAL"),
                 {0: (EDGE_32, 4.9, 1, 2), 1: (EDGE_21, 20.5, 3, 4)},
                 {2: "INDIVIDUAL", 3: "ALL", 4: "INDIVIDUAL"})
    ss = SurrogateSet(hierarchy=HIER, trees={"SPEAK": speak, "INDIVIDUAL": _always_follow_up()},
                      reports={}, max_depth=2, seed=0, holdout=0.25, behaviour_rows="speak",
                      joint_fidelity=1.0, n_points=0)
    x = under_way()  # 30 s by the first person, 3 s by the second (to the first): 33 s
    x[FEATURE_INDEX["global_out_degree_2"]] = x[FEATURE_INDEX[EDGE_21]] = 3.0
    # the nearer change (4.9 s against 17.5 s) is about a third person: not stated
    assert _runner_up(ss, x) == (
        "Why not the runner-up? The next most likely choice, at 30% against 50%, was to "
        "address one participant on their own and continue the current topic by asking a "
        "follow-up question. Its simplified rules would have chosen it if the right "
        "participant had spoken to the left participant, alone or with the group, for more "
        "than 20.5 s in all (it was 3.0 s).")
    assert [(s.step.feature, s.needed) for s in joint_counterfactual(
        ss, x, RUNNER_UP, humans=2).splits] == [(EDGE_21, "right")]
    # seconds are bounded by those spoken so far: 17.5 + 3 = 20.5 s cannot exceed 20.5 s
    x[FEATURE_INDEX["global_out_degree_1"]] = 17.5
    assert _runner_up(ss, x).endswith(
        "question. No change of the situation makes the robot's simplified rules choose it.")
    x[FEATURE_INDEX["global_out_degree_1"]] = 17.6  # 20.6 s spoken: 20.6 s to the first is
    assert _runner_up(ss, x).endswith("for more than 20.5 s in all (it was 3.0 s).")
    # without names, the people are the slots with a trace in the point (here two)
    assert joint_counterfactual(ss, x, RUNNER_UP).splits[0].step.feature == EDGE_21
    # the third participant's slot exists with three people: the nearer change is stated
    assert joint_counterfactual(ss, x, RUNNER_UP, humans=3).splits[0].step.feature == EDGE_32


def test_no_condition_at_the_first_decision_on_what_has_not_happened_yet() -> None:
    # SPEAK: INDIVIDUAL if the second person had been spoken to for more than 146.4 s or the
    # last turn was addressed to one of the people alone; before anyone spoke, neither can hold
    speak = tree("SPEAK", ("ALL", "INDIVIDUAL"),
                 {0: ("global_in_degree_2", 146.4, 1, 2),
                  1: ("group_addressee_human_5", 0.5, 3, 4)},
                 {2: "INDIVIDUAL", 3: "ALL", 4: "INDIVIDUAL"}, TREE_FEATURES)
    ss = SurrogateSet(hierarchy=HIER, trees={"SPEAK": speak, "INDIVIDUAL": _always_follow_up()},
                      reports={}, max_depth=2, seed=0, holdout=0.25, behaviour_rows="speak",
                      joint_fidelity=1.0, n_points=0)
    first = np.zeros(len(FEATURE_NAMES))  # after turn 0
    assert _runner_up(ss, first).endswith(
        "question. No change of the situation makes the robot's simplified rules choose it.")
    e = explanation(ss, first)
    assert check_contrast(contrast(e, ss), e, ss) == "contrast_unreachable"
    # one turn of 2.0 s later, by the first person to the robot: "more than 146.4 s" still
    # cannot hold, the last turn addressed to a person alone can
    x = np.zeros(len(FEATURE_NAMES))
    for name, v in (("seq_chunk_present_5", 1.0), ("seq_chunk_speaker_5_part_1", 1.0),
                    ("seq_chunk_addressee_5_ROBOT", 1.0), ("seq_chunk_duration_5", 2.0),
                    ("global_out_degree_1", 2.0), ("global_time_edge_1_0", 2.0),
                    ("global_in_degree_0", 2.0)):
        x[FEATURE_INDEX[name]] = v
    assert _runner_up(ss, x).endswith(
        "question. Its simplified rules would have chosen it if the last turn had been "
        "addressed to one of the people alone.")
