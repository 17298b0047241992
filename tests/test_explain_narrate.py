"""Template narrator and contrastive explanations."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import NAMES, StubBundle, StubGate, StubModel, synthetic_X  # noqa: E402
from test_explain_paths import appendix_c_point, appendix_c_tree  # noqa: E402

from hibridge.errors import DataError  # noqa: E402
from hibridge.explain import (  # noqa: E402
    WHAT_HEADING,
    WHO_HEADING,
    Decision,
    Explanation,
    Narrator,
    PathStep,
    TemplateNarrator,
    contrast,
    explain_features,
    extract_path,
    fit_surrogates,
    nearest_leaf,
)
from hibridge.explain.contrastive import feasible_ranges, joint_counterfactual  # noqa: E402
from hibridge.explain.inputs import TREE_INDEX  # noqa: E402
from hibridge.explain.narrate import phrase  # noqa: E402
from hibridge.explain.paths import Condition  # noqa: E402
from hibridge.features import FEATURE_INDEX, FEATURE_NAMES  # noqa: E402

#: Words the text must never show (model labels, feature names, slots).
FORBIDDEN = re.compile(r"\b(SPEAK|INITIATIVE|RESPONSIVE|INDIVIDUAL|ALL|ROBOT|part_\d|"
                       r"seq_chunk\w*|global_\w*|[A-Z]{2,}/[A-Z]+)\b")


def step(feature: str, value: float, thr: float = 0.5, decrease: float = 0.1,
         depth: int = 0) -> PathStep:
    numeric = feature.startswith(("seq_chunk_duration", "seq_chunk_silence", "global_"))
    return PathStep(node=depth, feature=feature, value=value, threshold=thr,
                    went_left=value <= thr, numeric=numeric, impurity_decrease=decrease,
                    depth=depth)


@pytest.mark.parametrize(("feature", "value", "thr", "expected"), [
    ("seq_chunk_speaker_5_part_2", 1.0, 0.5, "the right participant had just spoken"),
    ("seq_chunk_speaker_5_ROBOT", 0.0, 0.5, "the robot itself had not just spoken"),
    ("seq_chunk_speaker_4_part_1", 1.0, 0.5, "the left participant spoke two turns ago"),
    ("seq_chunk_addressee_5_ROBOT", 1.0, 0.5, "the last turn was addressed to the robot"),
    ("seq_chunk_addressee_3_ALL", 0.0, 0.5,
     "the turn three turns ago was not addressed to the whole group"),
    ("seq_chunk_utterance_type_5_Follow Up", 0.0, 0.5,
     "the last turn was not a follow-up question"),
    ("seq_chunk_utterance_type_4_Comment", 1.0, 0.5, "the turn two turns ago was a comment"),
    ("seq_chunk_present_0", 1.0, 0.5, "the conversation had already had at least six turns"),
    ("seq_chunk_present_3", 0.0, 0.5, "the conversation had had fewer than three turns"),
    ("seq_chunk_duration_5", 6.25, 3.1, "the last turn lasted 6.2 s (more than 3.1 s)"),
    ("seq_chunk_silence_5", 0.2, 0.45, "the pause before the last turn was 0.2 s (at most "
     "0.5 s)"),
    ("seq_chunk_duration_5", 1.6, 1.59, "the last turn lasted 1.60 s (more than 1.59 s)"),
    ("global_time_edge_0_2", 12.0, 20.0,
     "the robot has spoken to the right participant, alone or with the group, for 12.0 s in all "
     "(at most 20.0 s)"),
    ("global_in_degree_0", 80.0, 41.5,
     "the robot has been spoken to, alone or with the group, for 80.0 s in all (more than "
     "41.5 s)"),
    ("global_out_degree_1", 30.0, 30.5,
     "the left participant has spoken for 30.0 s in all (at most 30.5 s)"),
])
def test_phrase_for_every_feature_family(feature: str, value: float, thr: float,
                                         expected: str) -> None:
    s = step(feature, value, thr)
    assert phrase(s, NAMES) == expected
    x = np.zeros(158)
    x[FEATURE_INDEX[feature]] = value
    assert s.condition().holds(x)  # the phrase states a condition true of the point


def test_names_as_the_user_calls_them() -> None:
    s = step("seq_chunk_speaker_5_part_1", 1.0)
    assert phrase(s, {"part_1": "Pat"}) == "Pat had just spoken"
    assert phrase(s, {}) == "the first participant had just spoken"


def test_missing_window_position_is_not_called_usual() -> None:
    s = step("seq_chunk_duration_1", 0.0)
    assert phrase(s, NAMES, present=[0, 0, 1, 1, 1, 1]) == "there have not been five turns yet"


def hand_explanation(flat: bool = False) -> Explanation:
    """An addressee-first explanation with known paths (or its flat counterpart)."""
    who = (step("seq_chunk_addressee_2_ALL", 1.0, decrease=0.05, depth=1),
           step("global_in_degree_2", 41.0, 30.5, decrease=0.2, depth=4),
           step("seq_chunk_speaker_3_ROBOT", 0.0, decrease=0.01, depth=0))
    act1 = (step("global_in_degree_0", 80.0, 12.25, decrease=0.3, depth=1),
            step("seq_chunk_speaker_3_part_2", 1.0, decrease=0.02, depth=6))
    act2 = (step("seq_chunk_utterance_type_4_Follow Up", 0.0, decrease=0.01, depth=0),
            step("seq_chunk_speaker_5_part_2", 1.0, decrease=0.15, depth=1),
            step("seq_chunk_duration_4", 2.4, 3.0, decrease=0.12, depth=3))
    from hibridge.explain.paths import DecisionPath
    top = (("Follow-up|ALL", 0.6), ("Answer|ALL", 0.2), ("Question|ALL", 0.1))
    d = Decision(0.9, True, "Follow-up|ALL", top, 1.1, 0.05)
    if flat:
        p = DecisionPath("SPEAK", "FOLLOW UP/ALL", "Follow-up|ALL", who + act1 + act2, 99,
                         "FOLLOW UP/ALL")
        return Explanation(d, "flat", (p,), ("left", "right", "robot"), NAMES)
    paths = (DecisionPath("SPEAK", "ALL", "ALL", who, 45, "ALL"),
             DecisionPath("ALL", "RESPONSIVE", "RESPONSIVE", act1, 17, "RESPONSIVE"),
             DecisionPath("ALL/RESPONSIVE", "FOLLOW UP", "Follow-up", act2, 7, "FOLLOW UP"))
    return Explanation(d, "addressee-first", paths, ("left", "right", "robot"), NAMES,
                       extras={"head_proba": {"SPEAK": {"ALL": 0.7, "INDIVIDUAL": 0.3},
                                              "ALL": {"INITIATIVE": 0.2, "RESPONSIVE": 0.8}}})


def test_paper_text_hand_checked() -> None:
    n = TemplateNarrator(style="paper").narrate(hand_explanation())
    assert isinstance(TemplateNarrator(), Narrator)
    assert n.source == "template" and n.fallback_reason is None
    assert n.text.splitlines() == [
        WHO_HEADING,
        "The robot decided to address both participants because the right participant has "
        "been spoken to, alone or with the group, for 41.0 s in all (more than 30.5 s) and the "
        "turn four turns ago was addressed to the whole group.",
        "",
        WHAT_HEADING,
        "The robot decided to continue the current topic by asking a follow-up question because "
        "the robot has been spoken to, alone or with the group, for 80.0 s in all (more than "
        "12.2 s) and the right participant had just spoken.",
    ]
    assert WHO_HEADING == "How did the robot decide who to address?"
    assert WHAT_HEADING == "How did the robot decide what to say?"
    assert n.stated == {"behaviour": "Follow-up|ALL", "speak": True, "act": "Follow-up",
                        "addressee": "ALL"}
    assert [f.conditions[0].features[0] for f in n.facts] == [
        "global_in_degree_2", "seq_chunk_addressee_2_ALL", "global_in_degree_0",
        "seq_chunk_speaker_5_part_2"]


def test_person_text_hand_checked() -> None:
    n = TemplateNarrator().narrate(hand_explanation())
    assert n.text.splitlines() == [
        "Who? The robot speaks now (its model gives 90% for speaking; it speaks at 50% or more). "
        "The "
        "robot speaks to everyone (the left participant and the right participant). It "
        "addresses the group rather than one person because the right participant has been "
        "spoken to, alone or with the group, for 41.0 s in all (more than 30.5 s) and the turn "
        "four turns ago was addressed to the whole group.",
        "What? It will continue the current topic by asking a follow-up question. Its model "
        "chose this because the robot has been spoken to, alone or with the group, for 80.0 s "
        "in all (more than 12.2 s) and the right participant had just spoken.",
        "Why not the runner-up? The next most likely choice, at 20% against 60%, was to address "
        "both participants and respond with an answer.",
    ]
    assert not FORBIDDEN.search(n.text)


def test_flat_text_splits_addressee_features_to_who() -> None:
    who, what = TemplateNarrator().select(hand_explanation(flat=True))
    assert [s.feature for s in who] == ["global_in_degree_0", "global_in_degree_2"]
    assert [s.feature for s in what] == ["seq_chunk_speaker_5_part_2", "seq_chunk_duration_4"]


def test_disagreeing_head_is_said_plainly_and_unmet_steps_are_not_reasons() -> None:
    """Where a head's tree disagrees with the model, the steps of the nearest agreeing path
    that hold are no reason (they lead the point to the other choice); the text says what that
    path needs that does not hold, as a counterfactual fact that is false here."""
    e = hand_explanation()
    from dataclasses import replace
    # the right participant was spoken to for 20 s: the agreeing path needs more than 30.5 s
    unmet = replace(e.paths[0].steps[1], value=20.0, holds=False)
    bad = replace(e.paths[0], agrees=False, steps=(e.paths[0].steps[0], unmet,
                                                   e.paths[0].steps[2]))
    e = replace(e, paths=(bad, *e.paths[1:]))
    need = ("On whether to address the group or one person, its simplified rules disagree "
            "with its model here: they would make its choice only if the right participant had "
            "been spoken to, alone or with the group, for more than 30.5 s in all (it was "
            "20.0 s).")
    for style in ("person", "paper"):
        n = TemplateNarrator(style=style).narrate(e)
        who = [ln for ln in n.text.splitlines()
               if ln.startswith(("Who?", "The robot decided to address"))][0]
        assert need in who, who
        assert "whole group" not in who  # a holding step of the disagreeing path: no reason
        what = [ln for ln in n.text.splitlines() if "follow-up question because" in ln
                or "follow-up question. Its" in ln][0]
        assert "disagree" not in what
        (cf,) = [f for f in n.facts if f.kind == "counterfactual"]
        assert cf.conditions == (Condition(("global_in_degree_2",), "<=", 30.5),)


@pytest.mark.parametrize("structure", ["flat", "addressee-first", "dialogue-act-first"])
def test_narrator_states_only_holding_path_conditions_and_no_labels(structure: str) -> None:
    X = synthetic_X(400, seed=5)
    b = StubBundle(StubModel(structure, seed=3), StubGate())
    ss = fit_surrogates(X, b, max_depth=5)
    narrator = TemplateNarrator()
    for i in range(0, 400, 20):
        e = explain_features(X[i], b, ss, names=NAMES)
        who, what = narrator.select(e)
        on_path = {s for p in e.paths for s in p.steps}
        assert set(who) | set(what) <= on_path
        assert all(s.holds for s in (*who, *what))
        assert len(who) <= 2 and len(what) <= 2
        n = narrator.narrate(e)
        assert n.stated["behaviour"] == e.decision.behaviour
        lines = n.text.splitlines()
        assert [ln.split("?")[0] for ln in lines] == ["Who", "What", "Why not the runner-up"]
        assert not FORBIDDEN.search(n.text), n.text
        for f in n.facts:
            assert f.text in n.text
            # a counterfactual ("only if ... (it is 20.0 s)") states the point's own side
            assert all(c.holds(X[i]) for c in f.conditions), f
        for f in FEATURE_NAMES:
            assert f not in n.text
        for p in e.paths:  # a shown path never ends in another class than the decision
            assert p.leaf < 0 or p.leaf_class == p.predicted


def test_contrast_on_hand_built_tree() -> None:
    tree = appendix_c_tree()
    leaf, splits = nearest_leaf(tree, appendix_c_point(), "INDIVIDUAL")
    # flipping node 37 (1.163 > 1.065) is the cheapest way to an INDIVIDUAL leaf
    assert leaf == 6
    assert [(s.step.node, s.needed) for s in splits] == [(37, "left")]
    assert splits[0].render() == ("Node 37: global_in_degree_2 = 12.3 s, would need <= 12.1 s "
                                  "-> go left")
    leaf, splits = nearest_leaf(tree, appendix_c_point(), "NOBODY")
    assert leaf is None and splits == []


@pytest.mark.parametrize("structure", ["flat", "addressee-first", "dialogue-act-first"])
def test_contrast_flips_lead_to_the_runner_up(structure: str) -> None:
    X = synthetic_X(400, seed=6)
    m = StubModel(structure, seed=4)
    ss = fit_surrogates(X, StubBundle(m), max_depth=4)
    h = m.hierarchy
    for i in range(0, 400, 40):
        e = explain_features(X[i], StubBundle(m), ss, names=NAMES)
        c = contrast(e, ss)
        assert c.chosen == e.decision.top[0][0] and c.alternative == e.decision.top[1][0]
        assert c.p_chosen >= c.p_alternative
        da, db = h.decisions(c.chosen), h.decisions(c.alternative)
        parting = next(a[0] for a, b in zip(da, db, strict=False) if a != b)
        assert c.head == parting
        if structure == "flat":
            assert c.head == "SPEAK"
        tree = ss.trees[c.head]
        if c.target_leaf is None:
            # the trees never reach the alternative, or only by a change that cannot hold at
            # this point (a turn not had yet, more seconds than spoken: feasible_ranges)
            free = joint_counterfactual(ss, X[i], c.alternative, ranges={})
            ranges = feasible_ranges(X[i], len(NAMES) - 1)
            assert not free.found or any(
                (s.step.threshold < ranges[s.step.feature][0]) if s.needed == "left" else
                (s.step.threshold >= ranges[s.step.feature][1])
                for s in free.splits if s.step.feature in ranges), (structure, i)
            continue
        x = tree.inputs(X[i]).copy()  # in the tree's inputs (raw + participation summaries)
        for s in c.splits:  # apply the flips: the point must land in the target leaf
            f = TREE_INDEX[s.step.feature]
            x[f] = s.step.threshold - 0.01 if s.needed == "left" else s.step.threshold + 0.01
        assert tree.node_path(x)[-1] == c.target_leaf
        assert tree.node_class(c.target_leaf) == c.alternative_branch
        text = c.narrate(NAMES)
        assert not FORBIDDEN.search(text), text
        assert c.render_text().startswith("Why ")


def test_contrast_errors() -> None:
    e = hand_explanation()
    X = synthetic_X(100, seed=1)
    b = StubBundle(StubModel("addressee-first"))
    ss = fit_surrogates(X, b, max_depth=2)
    with pytest.raises(DataError, match="carries no feature vector"):
        contrast(e, ss)
    e2 = explain_features(X[0], b, ss)
    with pytest.raises(DataError, match="unknown behaviour 'Nope'"):
        contrast(e2, ss, alternative="Nope")
    with pytest.raises(DataError, match="is the chosen behaviour"):
        contrast(e2, ss, alternative=e2.decision.behaviour)


def test_explanation_from_features_uses_argmax_path() -> None:
    X = synthetic_X(300, seed=2)
    m = StubModel("dialogue-act-first", seed=1)
    ss = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=3)
    e = explain_features(X[7], StubBundle(m, StubGate()), ss, names=NAMES, k=3)
    proba = m.predict_proba(X[7:8])[0]
    best = m.classes[int(np.argmax(proba))]
    assert e.decision.behaviour == best
    assert [p.head for p in e.paths] == [h for h, _ in m.hierarchy.decisions(best)]
    assert e.decision.top[0] == (best, pytest.approx(float(proba.max())))
    assert len(e.decision.top) == 3
    assert e.gate_path is not None and e.gate_path.head == "GATE"
    p_speak = float(StubGate().predict_proba(X[7:8])[0])
    assert e.decision.p_speak == pytest.approx(p_speak)
    assert e.decision.mutual_information == pytest.approx(0.05 * e.decision.entropy)
    first = e.paths[0]
    if first.agrees:
        assert extract_path(ss.trees[first.head], X[7]).steps == first.steps


def test_user_hierarchy_with_participants_names_the_person() -> None:
    from hibridge.taxonomy import participant_hierarchy

    m = StubModel(participant_hierarchy(("part_1", "part_2")), seed=0)
    X = synthetic_X(300, seed=9)
    ss = fit_surrogates(X, StubBundle(m), max_depth=3)
    seen = set()
    for i in range(40):
        e = explain_features(X[i], StubBundle(m), ss, names=NAMES)
        addr = e.decision.behaviour.split("|")[1]
        seen.add(addr)
        who_line = TemplateNarrator(style="paper").narrate(e).text.splitlines()[1]
        expected = {"ALL": "address both participants", "part_1": "address the left participant",
                    "part_2": "address the right participant"}[addr]
        assert who_line.startswith(f"The robot decided to {expected}")
        # a reason, or (where the tree disagrees) what its nearest agreeing rule needs
        assert who_line.startswith(f"The robot decided to {expected} because ") or \
            "its simplified rules disagree with its model here" in who_line, who_line
        assert not FORBIDDEN.search(who_line)
    assert len(seen) >= 2


def test_first_turn_phrase() -> None:
    s = step("seq_chunk_silence_5", 0.0)
    assert phrase(s, NAMES, present=[0] * 6) == "nobody has spoken yet"


def test_a_one_leaf_tree_for_whom_is_said_as_always() -> None:
    from dataclasses import replace

    from hibridge.explain.paths import DecisionPath

    e = hand_explanation()
    act = (step("seq_chunk_speaker_5_part_2", 1.0, decrease=0.15),)
    d = Decision(0.9, True, "Follow-up|ALL", (("Follow-up|ALL", 0.7), ("Answer|ALL", 0.2)),
                 1.1, 0.05)
    # dialogue act first: the act head decides, then whom; that tree is one leaf (ALL)
    paths = (DecisionPath("SPEAK", "RESPONSIVE", "RESPONSIVE", act, 3, "RESPONSIVE"),
             DecisionPath("RESPONSIVE", "FOLLOW UP", "Follow-up", (), 2, "FOLLOW UP"),
             DecisionPath("RESPONSIVE/Follow-up", "ALL", "ALL", (), 0, "ALL"))
    e2 = replace(e, decision=d, structure="dialogue-act-first", paths=paths,
                 extras={"head_proba": {"RESPONSIVE/Follow-up": {"ALL": 1.0,
                                                                 "INDIVIDUAL": 0.0}}})
    who = TemplateNarrator().narrate(e2).text.split("\n")[0]
    assert who.endswith("It addresses the group rather than one person: its simplified rules "
                        "always do so when it asks a follow-up question.")
    # the root deciding whom with one leaf (addressee first): no act to tie it to
    e3 = replace(e, paths=(DecisionPath("SPEAK", "ALL", "ALL", (), 0, "ALL"), *e.paths[1:]))
    who3 = TemplateNarrator().narrate(e3).text.split("\n")[0]
    assert who3.endswith("It addresses the group rather than one person: its simplified rules "
                         "always do so.")
    # a disagreeing one-leaf tree is not "always"
    e4 = replace(e3, paths=(DecisionPath("SPEAK", "ALL", "ALL", (), -1, "ALL", agrees=False),
                            *e.paths[1:]))
    assert "its simplified rules disagree with its model here: none of them makes the " \
        "model's choice." in TemplateNarrator().narrate(e4).text


def test_turns_and_amounts_that_have_not_happened_are_said_so() -> None:
    """A split on a window turn the conversation has not had, or on an amount that is 0 because
    nothing happened yet, is said as such ("nobody has spoken yet"), not as "the last turn was
    not a comment" or "0.0 s in all"; its fact also states the absence."""
    from hibridge.explain.narrate import step_fact

    one_turn = [0, 0, 0, 0, 0, 1]
    s = step("seq_chunk_utterance_type_4_Comment", 0.0)
    assert phrase(s, NAMES, present=one_turn) == "there have not been two turns yet"
    fact = step_fact(s, NAMES, one_turn)
    assert [c.features for c in fact.conditions] == [("seq_chunk_utterance_type_4_Comment",),
                                                     ("seq_chunk_present_4",)]
    assert phrase(step("seq_chunk_addressee_5_ROBOT", 0.0), NAMES, present=[0] * 6) == \
        "nobody has spoken yet"
    assert phrase(step("global_out_degree_0", 0.0, 0.5), NAMES) == "the robot has not spoken yet"
    assert phrase(step("global_time_edge_1_2", 0.0, 0.2), NAMES) == \
        "the left participant has not spoken to the right participant yet"
    x = np.zeros(len(FEATURE_NAMES))
    x[FEATURE_INDEX["global_out_degree_1"]] = 3.08  # only the left participant has spoken
    spread = step("human_spread", 0.0, 0.3)
    assert phrase(spread, NAMES, x=x) == "only one person has spoken so far"
    assert step_fact(spread, NAMES, None, x).conditions[-1].holds(x)
    shared = step("share_addressed_1", 0.0, 0.9)
    assert phrase(shared, NAMES, x=x) == "nobody has been spoken to yet"
    assert all(c.holds(x) for c in step_fact(shared, NAMES, None, x).conditions)


def test_a_reason_said_in_the_same_words_is_given_once() -> None:
    """At a first decision, splits on different columns of the turn not had yet (whom it was
    addressed to, whether it was an answer) are all "nobody has spoken yet", and it implies every
    other "not yet" (nobody spoken to, fewer than two turns): one reason, in one tense, said
    once ("nobody has spoken yet and nobody had spoken yet" was said before); the What
    paragraph gives it as the same reason. The facts are the reasons said."""
    from hibridge.explain.paths import DecisionPath

    who = (step("seq_chunk_addressee_5_ROBOT", 0.0, decrease=0.3, depth=0),
           step("group_act_5_Answer", 0.0, decrease=0.2, depth=1),
           step("global_in_degree_1", 0.0, decrease=0.1, depth=2))
    act1 = (step("seq_chunk_utterance_type_5_Comment", 0.0, decrease=0.3, depth=0),
            step("seq_chunk_speaker_5_part_1", 0.0, decrease=0.25, depth=1),
            step("global_out_degree_0", 0.0, decrease=0.2, depth=2))
    act2 = (step("seq_chunk_silence_4", 0.0, decrease=0.1, depth=0),)
    top = (("Question|ALL", 0.9), ("Statement|ALL", 0.04))
    d = Decision(0.99, True, "Question|ALL", top, 0.4, 0.01)
    paths = (DecisionPath("SPEAK", "ALL", "ALL", who, 3, "ALL"),
             DecisionPath("ALL", "INITIATIVE", "INITIATIVE", act1, 3, "INITIATIVE"),
             DecisionPath("ALL/INITIATIVE", "QUESTION", "Question", act2, 1, "QUESTION"))
    e = Explanation(d, "addressee-first", paths, (), NAMES,
                    extras={"present": [0.0] * 6, "x": [0.0] * len(FEATURE_NAMES),
                            "head_proba": {"SPEAK": {"ALL": 0.9, "INDIVIDUAL": 0.1},
                                           "ALL": {"INITIATIVE": 0.95, "RESPONSIVE": 0.05}}})
    n = TemplateNarrator().narrate(e)
    assert n.text.splitlines()[:2] == [
        "Who? The robot speaks now (its model gives 99% for speaking; it speaks at 50% or "
        "more). The robot speaks to everyone (the left participant and the right "
        "participant). It addresses the group rather than one person because nobody has "
        "spoken yet.",
        "What? It will start a new topic by asking a question. Its model chose this for the "
        "same reason: nobody has spoken yet."]
    assert [(f.text, f.conditions[0].features) for f in n.facts] == [
        ("nobody has spoken yet", ("seq_chunk_addressee_5_ROBOT",))]
    x = np.zeros(len(FEATURE_NAMES))
    assert all(c.holds(x) for f in n.facts for c in f.conditions)
    paper = TemplateNarrator(style="paper").narrate(e).text.splitlines()
    assert paper[1] == ("The robot decided to address both participants because nobody has "
                        "spoken yet.")
    assert paper[4] == ("The robot decided to start a new topic by asking a question for the "
                        "same reason: nobody has spoken yet.")


def test_reasons_about_one_turn_share_its_subject_and_names_keep_their_case() -> None:
    from hibridge.explain.narrate import _cap, _merge_subjects
    from hibridge.explain.paths import Fact

    a = Fact("the last turn was not a comment", ())
    b = Fact("the last turn was addressed to the robot", ())
    c = Fact("everyone together has spoken for 9.0 s so far (more than 3.6 s)", ())
    (ab, c2) = _merge_subjects([a, b, c])
    assert ab.text == "the last turn was not a comment and was addressed to the robot"
    assert c2 == c
    assert _cap("a was the last person to speak") == "a was the last person to speak"
    assert _cap("the left participant spoke") == "The left participant spoke"


def test_a_silent_decision_is_said_in_the_conditional() -> None:
    e = hand_explanation()
    from dataclasses import replace
    silent = replace(e, decision=replace(e.decision, p_speak=0.2, speak=False))
    who = TemplateNarrator().narrate(silent).text.splitlines()[0]
    assert who.startswith("Who? The robot stays silent now (its model gives 20% for speaking; "
                          "it speaks at 50% or more). If it spoke, the robot would speak to")
    assert "It would address the group rather than one person because" in who


def test_a_turn_not_by_a_person_is_the_robots() -> None:
    from hibridge.explain.narrate import step_fact

    s = step("group_speaker_human_5", 0.0)
    assert phrase(s, NAMES, present=[1] * 6) == "the robot itself had just spoken"
    assert phrase(step("group_speaker_human_3", 0.0), NAMES, present=[1] * 6) == \
        "the robot itself spoke three turns ago"
    assert [c.features for c in step_fact(s, NAMES, [1] * 6).conditions] == [
        ("group_speaker_human_5",), ("seq_chunk_present_5",)]


def _answer_to_left(turns: list) -> tuple:
    """(the one whom-fact, the raw features) of an Answer to the left participant, resolved
    by the runtime's Answer rule, after ``turns`` of a left/right conversation."""
    from hibridge.explain.narrate import whom_facts
    from hibridge.features import ConversationState
    from hibridge.runtime.addressee import ANSWERED

    state = ConversationState("robot", ["left", "right"])
    for t in turns:
        state.update(t)
    x = state.features()
    top = (("Answer|INDIVIDUAL", 0.8), ("Answer|ALL", 0.2))
    e = Explanation(Decision(0.9, True, "Answer|INDIVIDUAL", top, 0.5, 0.0), "addressee-first",
                    (), ("left", "right"), NAMES, extras={"x": [float(v) for v in x]},
                    addressee_slot="part_1", addressee_rule=ANSWERED)
    (fact,) = whom_facts(e)
    return fact, x


def test_whom_an_answer_goes_to_is_the_person_who_asked() -> None:
    """The runtime's Answer rule: the explanation names the asker and their question, and
    every condition of the fact holds on the decision's features."""
    from hibridge.data.schema import Turn

    fact, x = _answer_to_left([Turn(0, "left", "robot", "Factual Question", 0.0, 1.5),
                               Turn(1, "right", "robot", "Comment", 1.6, 2.0)])
    # it ended 0.1 s of silence + right's 0.4 s turn ago
    assert fact.text == ("the left participant asked the question the robot answers, two "
                         "turns (0.5 s) ago (a factual question)")
    assert all(c.holds(x) for c in fact.conditions)


def test_how_long_ago_is_about_when_a_pause_of_zero_may_hide_an_overlap() -> None:
    """A 0 s pause may be a turn inside another one (its end is not in the features), so
    the sum of the later pauses and turns is then only "about" the elapsed time."""
    from hibridge.data.schema import Turn
    from hibridge.explain.narrate import _since
    from hibridge.features import ConversationState
    from hibridge.taxonomy import ALL

    def since(turns: list[Turn], k: int) -> str:
        state = ConversationState("robot", ["a", "b", "c"])
        for t in turns:
            state.update(t)
        return _since(state.features(), k)[1]

    gaps = [Turn(0, "a", ALL, "Statement", 0.0, 1.0), Turn(1, "b", ALL, "Comment", 1.5, 2.0),
            Turn(2, "c", ALL, "Comment", 2.5, 3.0)]
    # b's turn (position 4) ended 0.5 s of pause + c's 0.5 s turn ago, and both pauses > 0
    assert since(gaps, 4) == ", 1.0 s ago"
    # the first turn of a conversation has no pause before it, and needs none
    assert since(gaps, 3) == ", 2.0 s ago"
    # b's turn inside a's long one: the later pause runs from a's end, so the sum (2.0 s)
    # understates the 9 s since b ended; said as "about"
    nested = [Turn(0, "a", ALL, "Statement", 0.0, 10.0), Turn(1, "b", ALL, "Comment", 2.0, 3.0),
              Turn(2, "c", ALL, "Comment", 11.0, 12.0)]
    assert since(nested, 4) == ", about 2.0 s ago"
    # SPRING's estimated timings lay turns end to end (every pause 0): "about" too
    ends = [Turn(0, "a", ALL, "Statement", 0.0, 1.0), Turn(1, "b", ALL, "Comment", 1.0, 2.0),
            Turn(2, "c", ALL, "Comment", 2.0, 3.0)]
    assert since(ends, 4) == ", about 1.0 s ago"


class _AnswerStub(StubModel):
    """The stand-in, always answering one person."""

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        p = np.full((len(X), len(self.hierarchy.classes)), 1e-3)
        p[:, self.hierarchy.classes.index("Answer|INDIVIDUAL")] = 1.0
        return p / p.sum(axis=1, keepdims=True)


def test_an_offline_explanation_names_the_asker_of_the_answered_question() -> None:
    """explain_point resolves the person as the live session does once it knows the act."""
    from hibridge.data.schema import Conversation, Turn
    from hibridge.explain import explain_point
    from hibridge.runtime.addressee import ADDRESSED_ROBOT, ANSWERED

    b = StubBundle(_AnswerStub(), StubGate())
    ss = fit_surrogates(synthetic_X(300), b, max_depth=3)
    conv = Conversation("c", [
        Turn(0, "alice", "robot", "Factual Question", 0.0, 1.5, "Where are the toilets?"),
        Turn(1, "bob", "robot", "Comment", 1.6, 2.0, "Okay."),
        Turn(2, "robot", "alice", "Positive Answer", 2.5, 5.0, "Alice, the toilets are ...")])
    e = explain_point(b, [conv], "c", 2, surrogates=ss)
    assert e.decision.behaviour == "Answer|INDIVIDUAL"
    assert (e.addressee_slot, e.addressee_rule) == ("part_1", ANSWERED)
    assert e.extras["individual_slot"] == "part_1"
    # answered already: bob spoke to the robot last
    e3 = explain_point(b, [conv], "c", 3, surrogates=ss)
    assert (e3.addressee_slot, e3.addressee_rule) == ("part_2", ADDRESSED_ROBOT)


def test_an_offline_explanation_resolves_its_person_once(monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """explain_point resolves the addressed person once, with the decision's act: the
    person it names and the one resolved for the decision cannot disagree."""
    import hibridge.runtime.addressee as addressee
    from hibridge.data.schema import Conversation, Turn
    from hibridge.explain import explain_point

    calls: list[str | None] = []
    resolve = addressee.resolve_individual

    def spy(*args: Any, **kw: Any) -> tuple[str, str]:
        calls.append(args[5] if len(args) > 5 else kw.get("leaf"))
        return resolve(*args, **kw)

    monkeypatch.setattr(addressee, "resolve_individual", spy)
    b = StubBundle(_AnswerStub(), StubGate())
    ss = fit_surrogates(synthetic_X(300), b, max_depth=3)
    conv = Conversation("c", [
        Turn(0, "alice", "robot", "Factual Question", 0.0, 1.5, "Where are the toilets?"),
        Turn(1, "bob", "robot", "Comment", 1.6, 2.0, "Okay.")])
    e = explain_point(b, [conv], "c", 2, surrogates=ss)
    assert e.decision.behaviour == "Answer|INDIVIDUAL" and e.addressee_slot == "part_1"
    assert calls == ["Answer"]


def test_small_talk_the_robot_answers_is_not_called_a_question() -> None:
    """The runtime answers small talk and offers too (pending_question), but they ask
    nothing: the text says the person spoke to the robot and the robot answers that turn."""
    from hibridge.data.schema import Turn

    fact, x = _answer_to_left([Turn(0, "left", "right", "Comment", 0.0, 1.0),
                               Turn(1, "right", "left", "Comment", 1.2, 1.4),
                               Turn(2, "left", "robot", "Small Talk", 1.5, 2.5)])
    assert fact.text == ("the left participant spoke to the robot in the last turn (small "
                         "talk), and the robot answers that turn")
    assert all(c.holds(x) for c in fact.conditions)
    assert any(c.features == ("seq_chunk_addressee_5_ROBOT",) for c in fact.conditions)


def test_seconds_spoken_to_a_person_say_that_turns_to_the_group_count() -> None:
    """A turn to the whole group feeds the edge from its speaker to everyone and everyone's
    in-degree (hibridge.features): "Lucia had spoken to Greta for 1.86 s" was said of a turn
    Lucia put to the group (mall-00003 after turn 13)."""
    from hibridge.data.schema import Turn
    from hibridge.explain.narrate import condition_phrase
    from hibridge.features import ConversationState
    from hibridge.taxonomy import ALL

    state = ConversationState("robot", ["left", "right"])
    state.update(Turn(0, "left", ALL, "Follow Up", 1.0, 2.86))
    state.update(Turn(1, "right", "robot", "Comment", 3.0, 3.5))
    x = state.features()
    assert x[FEATURE_INDEX["global_time_edge_1_2"]] == pytest.approx(1.86)  # never to right
    s = step("global_time_edge_1_2", float(x[FEATURE_INDEX["global_time_edge_1_2"]]), 1.95)
    assert condition_phrase(s, False, NAMES) == (
        "the left participant had spoken to the right participant, alone or with the group, "
        "for more than 1.95 s in all (it was 1.86 s)")
    s = step("global_in_degree_2", float(x[FEATURE_INDEX["global_in_degree_2"]]), 1.0)
    assert phrase(s, NAMES) == ("the right participant has been spoken to, alone or with the "
                                "group, for 1.9 s in all (more than 1.0 s)")


def test_a_flat_tree_whose_reasons_are_under_who_does_not_say_no_reason() -> None:
    """One tree decides both whom and what in a flat model: when Who? has given all its
    reasons, What? says so instead of "the simplified rules give no reason" (mall flat,
    mall-00012 after turn 24)."""
    from hibridge.explain.paths import DecisionPath

    steps = (step("seq_chunk_addressee_5_ROBOT", 1.0, decrease=0.3, depth=0),
             step("global_in_degree_0", 30.0, 12.25, decrease=0.2, depth=1))
    top = (("Answer|INDIVIDUAL", 0.8), ("Statement|INDIVIDUAL", 0.1))
    d = Decision(0.99, True, "Answer|INDIVIDUAL", top, 0.4, 0.01)
    p = DecisionPath("SPEAK", "ANSWER/INDIVIDUAL", "Answer|INDIVIDUAL", steps, 9,
                     "ANSWER/INDIVIDUAL")
    e = Explanation(d, "flat", (p,), ("left", "right", "robot"), NAMES)
    same = ("The same simplified rules decide what it says and whom it addresses, for the "
            "reasons given above.")
    what = TemplateNarrator().narrate(e).text.splitlines()[1]
    assert what == f"What? It will respond with an answer. {same}"
    paper = TemplateNarrator(style="paper").narrate(e).text.splitlines()
    assert paper[4] == f"The robot decided to respond with an answer. {same}"


def test_a_near_tie_is_not_shown_as_equal_percentages() -> None:
    """0.199 against 0.203 was "at 20% against 20%" (SPRING dialogue_04 after turn 2): a
    decimal more while they print the same, in the person text and the contrast's words."""
    from dataclasses import replace

    from hibridge.explain.narrate import percent_pair

    assert percent_pair(0.199, 0.203) == ("19.9%", "20.3%")
    assert percent_pair(0.2164, 0.2171) == ("21.6%", "21.7%")
    assert percent_pair(0.2, 0.6) == ("20%", "60%") and percent_pair(0.5, 0.5) == ("50%", "50%")
    e = hand_explanation()
    top = (("Follow-up|ALL", 0.203), ("Answer|ALL", 0.199), ("Question|ALL", 0.1))
    e = replace(e, decision=replace(e.decision, top=top))
    assert TemplateNarrator().narrate(e).text.splitlines()[2] == (
        "Why not the runner-up? The next most likely choice, at 19.9% against 20.3%, was to "
        "address both participants and respond with an answer.")


def test_whom_facts_say_ago_once_and_the_name_once() -> None:
    """"two turns ago (a statement), 2.7 s ago" and "Greta was the last person to speak to
    the robot, three turns ago (an opinion) and Greta last spoke in the last turn" (mall-00003
    after turns 5 and 13): one "ago", and the person's second fact says "they"."""
    from hibridge.data.schema import Turn
    from hibridge.explain.narrate import whom_facts
    from hibridge.features import ConversationState
    from hibridge.runtime.addressee import ADDRESSED_ROBOT
    from hibridge.taxonomy import ALL

    def facts(turns: list[Turn]) -> tuple[list[str], np.ndarray]:
        state = ConversationState("robot", ["left", "right"])
        for t in turns:
            state.update(t)
        x = state.features()
        top = (("Acknowledgement|INDIVIDUAL", 0.8), ("Answer|ALL", 0.2))
        e = Explanation(Decision(0.9, True, "Acknowledgement|INDIVIDUAL", top, 0.5, 0.0),
                        "addressee-first", (), ("left", "right"), NAMES,
                        extras={"x": [float(v) for v in x]}, addressee_slot="part_1",
                        addressee_rule=ADDRESSED_ROBOT)
        fs = whom_facts(e)
        assert all(c.holds(x) for f in fs for c in f.conditions)
        return [f.text for f in fs], x

    texts, _ = facts([Turn(0, "left", "robot", "Statement", 0.0, 1.0),
                      Turn(1, "right", ALL, "Comment", 1.5, 2.7)])
    assert texts == ["the left participant was the last person to speak to the robot, two "
                     "turns (1.7 s) ago (a statement)"]
    texts, _ = facts([Turn(0, "left", "robot", "Opinion", 0.0, 1.0),
                      Turn(1, "right", ALL, "Comment", 1.5, 2.7),
                      Turn(2, "left", ALL, "Comment", 3.0, 4.0)])
    assert texts == ["the left participant was the last person to speak to the robot, three "
                     "turns ago (an opinion); they last spoke in the last turn, to the whole "
                     "group"]


def test_not_to_the_group_nor_to_a_person_alone_is_said_as_what_it_was() -> None:
    """"the last turn was not addressed to the whole group and was not addressed to one of the
    people alone" (mall-00003 after turns 7 and 13) is what the data tells: to the robot, or
    to nobody in particular; one fact whose conditions hold."""
    from hibridge.data.schema import Turn
    from hibridge.explain.narrate import _merge_addressees, step_fact
    from hibridge.features import ConversationState

    for to, words in (("robot", "was addressed to the robot"),
                      (None, "was addressed to nobody in particular")):
        state = ConversationState("robot", ["left", "right"])
        state.update(Turn(0, "left", to, "Comment", 0.0, 1.0))
        x = state.features()
        fs = [step_fact(step(f, 0.0), NAMES, [1.0] * 6, x)
              for f in ("seq_chunk_addressee_5_ALL", "group_addressee_human_5")]
        assert [f.text for f in fs] == ["the last turn was not addressed to the whole group",
                                        "the last turn was not addressed to one of the people "
                                        "alone"]
        (merged,) = _merge_addressees(fs, x)
        assert merged.text == f"the last turn {words}"
        assert all(c.holds(x) for c in merged.conditions)


def test_a_speak_probability_at_the_threshold_is_not_shown_equal_to_it() -> None:
    """p(speak) 0.497 against a 0.50 threshold read "gives 50% for speaking; it speaks at 50%
    or more" while the robot stays silent: a decimal more, as for the runner-up."""
    from dataclasses import replace

    e = hand_explanation()
    silent = replace(e, decision=replace(e.decision, p_speak=0.497, speak=False))
    assert TemplateNarrator().narrate(silent).text.startswith(
        "Who? The robot stays silent now (its model gives 49.7% for speaking; it speaks at "
        "50.0% or more).")


def test_a_count_of_seconds_cannot_fall_below_the_window_turns_it_holds() -> None:
    """"If Com had spoken to the robot for at most 0.1 s in all" while the last turn was Com's
    2 s to the robot (SPRING dialogue_05 after turn 10): the runner-up's conditions had upper
    bounds only. Every graph count and the seconds spoken are now at least what the window's
    turns put into them, hand-computed here."""
    from hibridge.data.schema import Turn
    from hibridge.features import ConversationState

    st = ConversationState("robot", ["Pat", "Com"])
    for k, (who, to, a, b) in enumerate([("Pat", "robot", 0.0, 3.0), ("robot", "ALL", 3.0, 7.0),
                                         ("Com", "Pat", 7.0, 8.0), ("Com", "robot", 8.0, 10.0)],
                                        start=1):
        st.update(Turn(k, who, to, "Statement", a, b, "x"))
    r = feasible_ranges(st.features(), 2)
    # slots: robot 0, Pat 1, Com 2
    assert r["seconds_spoken"][0] == pytest.approx(10.0)
    assert r["global_time_edge_2_0"][0] == pytest.approx(2.0)   # Com -> robot
    assert r["global_time_edge_2_1"][0] == pytest.approx(1.0)   # Com -> Pat
    assert r["global_time_edge_0_1"][0] == pytest.approx(4.0)   # robot -> ALL: Pat ...
    assert r["global_time_edge_0_2"][0] == pytest.approx(4.0)   # ... and Com
    assert r["global_out_degree_2"][0] == pytest.approx(3.0)
    assert r["global_in_degree_0"][0] == pytest.approx(5.0)     # Pat's 3 s + Com's 2 s
    assert r["global_in_degree_1"][0] == pytest.approx(5.0)     # robot's 4 s + Com's 1 s
    assert r["global_time_edge_1_2"][0] == float("-inf")        # nobody: no floor
    x = st.features()
    assert all(lo <= x[FEATURE_INDEX[name]] <= hi for name, (lo, hi) in r.items()
               if name.startswith("global_"))  # the point itself stays feasible
