"""The surrogates' inputs beyond the raw features: the participation summaries, in real units,
through trees, paths, conditions, the person text, contrasts and storage (old files too)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import StubBundle, StubGate, StubModel, resign, synthetic_X  # noqa: E402

from hibridge.errors import ConfigError, DataError  # noqa: E402
from hibridge.explain.inputs import (  # noqa: E402
    N_TREE_FEATURES,
    TREE_FEATURES,
    TREE_INDEX,
    format_pair,
    format_seconds,
    format_value,
    tree_inputs,
    unit_of,
    value_of,
)
from hibridge.explain.narrate import condition_phrase, phrase, step_fact  # noqa: E402
from hibridge.explain.paths import Condition, PathStep, extract_path  # noqa: E402
from hibridge.explain.surrogates import (  # noqa: E402
    SURROGATE_DIR,
    _fit_tree,
    fit_surrogates,
    load_surrogates,
)
from hibridge.explain.trees import TreeModel  # noqa: E402
from hibridge.features import FEATURE_INDEX, FEATURE_NAMES, PARTICIPATION_FEATURES  # noqa: E402

NAMES = {"ROBOT": "robot", "part_1": "Chiara", "part_2": "Luca", "part_3": "Anna"}
#: feature identifiers of every kind (a person's text shows none)
IDENTIFIER = re.compile(r"\b(seq_chunk\w*|global_\w*|share_\w+|human_\w+|humans_spoken|group_\w+|"
                        r"seconds_spoken|part_\d|ROBOT)\b")


def point(spoken: tuple[float, float, float, float] = (10.0, 30.0, 10.0, 0.0),
          addressed: tuple[float, float, float, float] = (20.0, 20.0, 10.0, 0.0)
          ) -> np.ndarray:
    """A raw decision point whose only non-zero values are the seconds spoken/addressed."""
    x = np.zeros(158)
    for k in range(4):
        x[FEATURE_INDEX[f"global_out_degree_{k}"]] = spoken[k]
        x[FEATURE_INDEX[f"global_in_degree_{k}"]] = addressed[k]
    return x


def step(feature: str, value: float, thr: float) -> PathStep:
    return PathStep(node=0, feature=feature, value=value, threshold=thr, went_left=value <= thr,
                    numeric=True, impurity_decrease=0.1)


def test_tree_inputs_are_the_raw_features_then_the_hand_computed_summaries() -> None:
    from hibridge.explain.inputs import GROUP_FEATURES, TIMING_FEATURES

    assert TREE_FEATURES == (*FEATURE_NAMES, *PARTICIPATION_FEATURES, *GROUP_FEATURES,
                             *TIMING_FEATURES)
    assert N_TREE_FEATURES == 189
    x = point()
    z = tree_inputs(x)
    assert z.shape == (189,) and np.array_equal(z[:158], x)
    # 50 s spoken: robot 10, Chiara 30, Luca 10, Anna 0; 50 s addressed: 20, 20, 10, 0
    want = {"share_spoken_0": 0.2, "share_spoken_1": 0.6, "share_spoken_2": 0.2,
            "share_spoken_3": 0.0, "share_addressed_0": 0.4, "share_addressed_1": 0.4,
            "share_addressed_2": 0.2, "human_share_first": 0.6, "human_share_second": 0.2,
            "human_share_third": 0.0, "humans_spoken": 2.0,
            "human_spread": (30 - 10) / (40 + 1), "seconds_spoken": 50.0}
    for name, v in want.items():
        assert z[TREE_INDEX[name]] == pytest.approx(v)
        assert value_of(x, name) == pytest.approx(v)
    assert value_of(x, "global_out_degree_1") == 30.0
    Z = tree_inputs(np.stack([x, x]))
    assert Z.shape == (2, 189) and np.array_equal(tree_inputs(Z), Z)  # already inputs: as is
    assert tree_inputs(x, FEATURE_NAMES).shape == (158,)
    assert np.array_equal(tree_inputs(x, TREE_FEATURES[:172]), z[:172])  # a prefix of them
    assert np.array_equal(tree_inputs(x, TREE_FEATURES[:187]), z[:187])  # version-3 trees
    with pytest.raises(DataError, match="expected 158 raw features"):
        tree_inputs(np.zeros(10))


def test_units_and_printing() -> None:
    assert [unit_of(n) for n in ("seq_chunk_duration_5", "seconds_spoken", "share_spoken_1",
                                 "human_spread", "humans_spoken", "seq_chunk_present_0")] == \
        ["seconds", "seconds", "share", "share", "count", "flag"]
    assert format_value("share_spoken_1", 0.123) == "12.3%"
    assert format_value("humans_spoken", 3.0) == "3"
    assert format_value("seconds_spoken", 85.04) == "85.0 s"
    assert format_pair("share_spoken_1", 0.15121, 0.15139) == ("15.12%", "15.14%")
    assert format_pair("share_spoken_1", 0.151, 0.152) == ("15.1%", "15.2%")
    assert format_pair("humans_spoken", 2.0, 1.5) == ("2", "1.5")


def test_conditions_on_summaries_are_checked_against_the_raw_values() -> None:
    x = point()
    assert Condition(("share_spoken_1",), ">", 0.5).holds(x)
    assert not Condition(("share_spoken_1",), "<=", 0.5).holds(x)
    assert Condition(("humans_spoken",), "==", 2.0).holds(x)
    assert Condition(("share_spoken_2",), "<=", other=("share_spoken_1",)).holds(x)
    with pytest.raises(ConfigError, match="unknown feature"):
        Condition(("share_spoken_9",), ">", 0.5)
    x2 = point(spoken=(10.0, 5.0, 10.0, 0.0))  # the raw values decide, nothing cached
    assert not Condition(("share_spoken_1",), ">", 0.5).holds(x2)


def test_a_value_printed_rounded_down_holds_after_the_float32_cast() -> None:
    """AMI IS1003d after turn 57: D had spoken 14.849999999999994 s, printed "14.8 s"; as
    float32 (how the trees and the check read the data) it is 14.85000038, a hair more than
    0.05 from 14.8."""
    from hibridge.features import FEATURE_INDEX, N_FEATURES

    x = np.zeros(N_FEATURES)
    x[FEATURE_INDEX["global_out_degree_2"]] = 14.849999999999994
    assert format_seconds(x[FEATURE_INDEX["global_out_degree_2"]]) == "14.8 s"
    assert Condition(("global_out_degree_2",), "==", 14.8).holds(x)
    assert Condition(("global_out_degree_2",), "==", 14.9).holds(x)
    assert not Condition(("global_out_degree_2",), "==", 14.7).holds(x)
    x[FEATURE_INDEX["global_out_degree_2"]] = 1276.75  # large values keep a small slack
    assert Condition(("global_out_degree_2",), "==", 1276.7).holds(x)
    assert not Condition(("global_out_degree_2",), "==", 1276.6).holds(x)


def test_a_tree_on_the_summaries_predicts_and_renders_from_raw_rows() -> None:
    rng = np.random.default_rng(0)
    X = np.zeros((300, 158))
    out = [FEATURE_INDEX[f"global_out_degree_{k}"] for k in range(4)]
    X[:, out] = rng.exponential(20.0, size=(300, 4))
    Z = tree_inputs(X)
    y = (Z[:, TREE_INDEX["share_spoken_1"]] > 0.3).astype(np.int64)  # a ratio: one split
    tree = _fit_tree("SPEAK", X, y, None, None, 2, 0, ["ALL", "INDIVIDUAL"])
    assert tree.feature_names == TREE_FEATURES
    assert tree.feature_names[int(tree.feature[0])] == "share_spoken_1"
    assert np.array_equal(tree.predict(X), tree.predict(Z))  # raw rows get the summaries
    assert np.mean(tree.predict(X) == np.where(y == 1, "INDIVIDUAL", "ALL")) == 1.0
    x = point()  # Chiara 60 %
    p = extract_path(tree, x, head="SPEAK")
    s = p.steps[0]
    assert (s.feature, s.numeric, s.holds, s.went_left) == ("share_spoken_1", True, True, False)
    assert re.fullmatch(r"Node 0: share_spoken_1 = 60\.0% > 30\.\d% -> go right", s.render())
    assert s.condition().holds(x)


@pytest.mark.parametrize(("feature", "value", "thr", "expected"), [
    ("share_spoken_1", 0.6, 0.45, "Chiara has had 60.0% of the speaking time so far (more "
     "than 45.0%)"),
    ("share_spoken_0", 0.2, 0.25, "the robot has had 20.0% of the speaking time so far (at "
     "most 25.0%)"),
    ("share_addressed_2", 0.2, 0.3, "Luca has been spoken to, alone or with the group, for "
     "20.0% of the time anyone was addressed (at most 30.0%)"),
    ("humans_spoken", 2.0, 1.5, "2 people have spoken so far"),
    ("human_share_first", 0.6, 0.5, "Chiara, the person who has spoken most, has had 60.0% "
     "of the speaking time so far (more than 50.0%)"),
    ("human_share_third", 0.0, 0.05, "fewer than three people have spoken so far"),
    ("human_spread", 20 / 41, 0.3, "the most and the least active person's speaking times "
     "differ by 48.8% of the people's speaking time plus one second (more than 30.0%)"),
    ("seconds_spoken", 50.0, 42.25, "everyone together has spoken for 50.0 s so far (more "
     "than 42.2 s)"),
])
def test_person_words_for_every_summary_and_their_conditions_hold(
        feature: str, value: float, thr: float, expected: str) -> None:
    x = point()
    assert value_of(x, feature) == pytest.approx(value)
    s = step(feature, value_of(x, feature), thr)
    assert phrase(s, NAMES, x=x) == expected
    f = step_fact(s, NAMES, None, x)
    assert f.text == expected and not IDENTIFIER.search(f.text)
    assert f.conditions and all(c.holds(x) for c in f.conditions)


def test_rank_is_named_only_when_one_person_holds_it() -> None:
    x = point(spoken=(10.0, 20.0, 20.0, 0.0))  # Chiara and Luca tie for most
    s = step("human_share_first", value_of(x, "human_share_first"), 0.3)
    assert phrase(s, NAMES, x=x).startswith("the person who has spoken most has had 40.0%")
    f = step_fact(s, NAMES, None, x)
    assert len(f.conditions) == 1 and f.conditions[0].holds(x)
    # a named holder adds the claim that their share is the rank's, checked on the data
    x1 = point()
    f1 = step_fact(step("human_share_first", 0.6, 0.5), NAMES, None, x1)
    assert [c.features for c in f1.conditions[1:]] == [("share_spoken_1",)] * 2
    assert not all(c.holds(point(spoken=(10.0, 5.0, 30.0, 0.0))) for c in f1.conditions[1:])


def test_the_most_of_one_person_is_said_as_only_one_person() -> None:
    """"Com, the person who has spoken most" when only Com (and the robot) had spoken
    (SPRING dialogue_04 after turn 2): it is "only one person has spoken so far", checked."""
    x = point(spoken=(30.0, 5.0, 0.0, 0.0))  # the robot and Chiara only
    s = step("human_share_first", value_of(x, "human_share_first"), 0.028)
    assert phrase(s, NAMES, x=x) == ("only one person has spoken so far, Chiara, with 14.3% "
                                     "of the speaking time (more than 2.8%)")
    f = step_fact(s, NAMES, None, x)
    assert ("humans_spoken",) in [c.features for c in f.conditions]
    assert all(c.holds(x) for c in f.conditions)
    assert not all(c.holds(point(spoken=(30.0, 5.0, 1.0, 0.0))) for c in f.conditions)


@pytest.mark.parametrize(("feature", "value", "thr", "left", "expected"), [
    ("share_spoken_1", 0.6, 0.45, True, "Chiara had had at most 45.0% of the speaking time "
     "(it is 60.0%)"),
    ("humans_spoken", 2.0, 1.5, True, "at most 1 person had spoken so far (2 people have)"),
    ("humans_spoken", 2.0, 2.5, False, "at least 3 people had spoken so far (2 people have)"),
    ("seconds_spoken", 50.0, 60.0, False, "everyone together had spoken for more than 60.0 s "
     "(it is 50.0 s)"),
])
def test_contrastive_words_for_summaries(feature: str, value: float, thr: float, left: bool,
                                         expected: str) -> None:
    text = condition_phrase(step(feature, value, thr), left, NAMES)
    assert text == expected and not IDENTIFIER.search(text)


def test_llm_reply_showing_a_summary_name_is_refused() -> None:
    from hibridge.explain.llm_narrator import parse_narration

    ok = ("How did the robot decide who to address?\nChiara has had 60% of the speaking time."
          "\nHow did the robot decide what to say?\nIt answers.")
    assert parse_narration(ok)[0].startswith("Chiara")
    with pytest.raises(ValueError, match="share_spoken_1"):
        parse_narration(ok.replace("Chiara has had", "share_spoken_1 has had"))


def test_version_3_files_split_summaries_and_version_2_files_still_load(tmp_path: Path) -> None:
    X = synthetic_X(300, seed=4)
    m = StubModel("addressee-first", seed=2)
    new = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=3, seed=0)
    old = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=3, seed=0,
                         participation=False)
    assert all(t.feature_names == TREE_FEATURES for t in new.trees.values())
    assert all(t.feature_names == FEATURE_NAMES for t in old.trees.values())
    for ss, folder, version, width in ((new, tmp_path / "new", 4, 189),
                                       (old, tmp_path / "old", 2, 158)):
        ss.save(folder, plots=False)
        doc = json.loads((folder / SURROGATE_DIR / "manifest.json").read_text())
        assert (doc["version"], doc["n_features"]) == (version, width)
        back = load_surrogates(folder, m.hierarchy)
        for name, tree in back.trees.items():
            assert tree.feature_names == ss.trees[name].feature_names
            assert list(tree.predict(X)) == list(ss.trees[name].predict(X))  # 158 columns in
        assert np.array_equal(back.follow(X[:50]), ss.follow(X[:50]))
    # an old file whose feature list is not the one of its version is refused
    man = tmp_path / "old" / SURROGATE_DIR / "manifest.json"
    doc = json.loads(man.read_text())
    doc["version"] = 3
    man.write_text(json.dumps(resign(doc)))
    from hibridge.errors import BundleError

    with pytest.raises(BundleError, match="fitted on different features"):
        load_surrogates(tmp_path / "old")


def test_tree_model_feature_names_default_to_the_raw_features() -> None:
    t = TreeModel(name="t", classes=("a",), children_left=np.array([-1]),
                  children_right=np.array([-1]), feature=np.array([-2]),
                  threshold=np.array([-2.0]), value=np.array([[1.0]]),
                  n_node_samples=np.array([1]), impurity=np.array([0.0]))
    assert t.feature_names == FEATURE_NAMES
    assert list(t.predict(np.zeros((2, 158)))) == ["a", "a"]


def test_grouped_flags_are_sums_of_their_raw_columns_and_name_the_person() -> None:
    from hibridge.explain.inputs import GROUP_COLUMNS, GROUP_FEATURES

    assert len(GROUP_FEATURES) == 15 and all(n in TREE_INDEX for n in GROUP_FEATURES)
    assert GROUP_COLUMNS["group_act_5_Answer"] == tuple(
        f"seq_chunk_utterance_type_5_{a}" for a in ("Positive Answer", "Negative Answer",
                                                    "Other Answer"))
    x = point()
    for col in ("seq_chunk_speaker_5_part_2", "seq_chunk_addressee_5_part_1",
                "seq_chunk_utterance_type_5_Offer", "seq_chunk_speaker_4_ROBOT"):
        x[FEATURE_INDEX[col]] = 1.0
    assert value_of(x, "group_speaker_human_5") == 1.0
    assert value_of(x, "group_speaker_human_4") == 0.0  # the robot is not one of the people
    assert value_of(x, "group_addressee_human_5") == 1.0
    assert value_of(x, "group_act_5_Question") == 1.0 and value_of(x, "group_act_5_Answer") == 0
    assert unit_of("group_act_5_Question") == "flag"
    cases = [("group_speaker_human_5", 1.0, "Luca had just spoken"),
             ("group_speaker_human_4", 0.0, "the turn two turns ago was not by one of the "
              "people"),
             ("group_addressee_human_5", 1.0, "the last turn was addressed to Chiara alone"),
             # a follow-up question is its own leaf: the words must not call it "not a question"
             ("group_act_5_Question", 1.0, "the last turn was an opening question, offer or "
              "small talk"),
             ("group_act_5_Answer", 0.0, "the last turn was not an answer")]
    for feature, v, expected in cases:
        s = PathStep(node=0, feature=feature, value=v, threshold=0.5, went_left=v <= 0.5,
                     numeric=False)
        f = step_fact(s, NAMES, None, x)
        assert f.text == expected and not IDENTIFIER.search(f.text)
        assert all(c.holds(x) for c in f.conditions)
    # negated beside "it was a follow-up question", it must not read "not a question"
    assert phrase(PathStep(0, "group_act_5_Question", 0.0, 0.5, True, False), NAMES) == \
        "the last turn was not an opening question, offer or small talk"
    # naming the speaker claims their own flag, which the data must show
    named = step_fact(PathStep(0, "group_speaker_human_5", 1.0, 0.5, False, False), NAMES,
                      None, x)
    assert named.conditions[-1].features == ("seq_chunk_speaker_5_part_2",)
    hypo = condition_phrase(PathStep(0, "group_act_5_Answer", 0.0, 0.5, True, False), False,
                            NAMES)
    assert hypo == "the last turn had been an answer"  # an if-clause: past perfect


@pytest.mark.parametrize("feature, go_left, expected", [
    # a turn's addressee, act and speaker: "had (not) been" / "had (not) spoken" as the numeric
    # conditions beside them ("had been spoken to ... for more than 20%"), not the facts' "was"
    ("seq_chunk_addressee_5_ROBOT", False, "the last turn had been addressed to the robot"),
    ("seq_chunk_addressee_5_ROBOT", True,
     "the last turn had not been addressed to the robot"),
    ("seq_chunk_utterance_type_4_Offer", False, "the turn two turns ago had been an offer"),
    ("group_act_5_Acknowledgement", True,
     "the last turn had not been an opinion or a comment"),
    ("seq_chunk_speaker_4_part_1", False, "Chiara had spoken two turns ago"),
    ("seq_chunk_speaker_3_part_2", True, "Luca had not spoken three turns ago"),
    ("group_addressee_human_5", False, "the last turn had been addressed to one of the people "
                                       "alone"),
    ("group_speaker_human_4", True, "the turn two turns ago had not been by one of the people"),
    # already past perfect, and right in an if-clause: as before
    ("seq_chunk_speaker_5_part_1", False, "Chiara had just spoken"),
    ("seq_chunk_present_3", False, "the conversation had already had at least three turns"),
])
def test_a_counterfactual_flag_is_said_in_the_past_perfect(feature: str, go_left: bool,
                                                           expected: str) -> None:
    """"Its simplified rules would have chosen it if the last turn had not been addressed to
    the robot and the robot had been spoken to ... for at most 28.9%": a flag's condition
    reads as the hypothetical it is, in the tense of the numeric ones beside it, while the
    same flag as a reason that holds still says what the turn was."""
    hypo = PathStep(0, feature, 1.0 if go_left else 0.0, 0.5, not go_left, False)
    text = condition_phrase(hypo, go_left, NAMES)
    assert text == expected and not IDENTIFIER.search(text)
    # the point's own side, as a reason that holds, in the tense it always had
    fact = phrase(hypo, NAMES)
    assert fact != text and " had been " not in fact and " had spoken " not in fact


def test_tree_drawings_label_thresholds_in_each_inputs_unit() -> None:
    from hibridge.explain.drawing import _split_text

    def one_split(feature: str, thr: float) -> TreeModel:
        return TreeModel("t", ("a", "b"), np.array([1, -1, -1]), np.array([2, -1, -1]),
                         np.array([TREE_INDEX[feature], -2, -2]), np.array([thr, -2.0, -2.0]),
                         np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([3, 1, 2]),
                         np.zeros(3), TREE_FEATURES)

    assert _split_text(one_split("share_spoken_1", 0.25), 0) == \
        "person 1's share of the\nspeaking time \u2264 25.0%"
    assert _split_text(one_split("seq_chunk_duration_5", 1.234), 0) == \
        "length of the last turn\n\u2264 1.2 s"  # the precision the text prints
    # a count splits at k + 0.5: "at most k"
    assert _split_text(one_split("humans_spoken", 1.5), 0) == "people who have spoken\n\u2264 1"
    assert _split_text(one_split("group_act_5_Answer", 0.5), 0) == "last turn: an answer?"


def test_timing_summaries_are_hand_computed_from_the_window() -> None:
    from hibridge.explain.inputs import timing_features

    x = point()  # 50 s spoken in all
    for k, (present, dur) in enumerate([(0, 0.0), (0, 0.0), (1, 2.0), (1, 4.0), (1, 6.0),
                                        (1, 8.0)]):
        x[FEATURE_INDEX[f"seq_chunk_present_{k}"]] = present
        x[FEATURE_INDEX[f"seq_chunk_duration_{k}"]] = dur
    # last turn 8 s of 50 s; the window's 4 turns average 5 s
    assert value_of(x, "last_turn_share") == pytest.approx(8.0 / 50.0)
    assert value_of(x, "last_turn_vs_recent") == pytest.approx(8.0 / 5.0)
    assert unit_of("last_turn_share") == "share" and unit_of("last_turn_vs_recent") == "ratio"
    assert format_value("last_turn_vs_recent", 1.6) == "1.6 times"
    assert format_pair("last_turn_vs_recent", 1.612, 1.648) == ("1.61 times", "1.65 times")
    before = np.zeros(158)  # nobody has spoken: both 0, never a division by zero
    assert timing_features(before).tolist() == [[0.0, 0.0]]
    assert Condition(("last_turn_vs_recent",), ">", 1.5).holds(x)
    assert not Condition(("last_turn_share",), ">", 0.2).holds(x)
    assert phrase(step("last_turn_vs_recent", 1.6, 1.3), NAMES) == (
        "the last turn lasted 1.6 times as long as the recent turns on average (more than "
        "1.3 times)")
    assert phrase(step("last_turn_share", 0.16, 0.25), NAMES) == \
        "the last turn took 16.0% of all the speaking time so far (at most 25.0%)"
    assert condition_phrase(step("last_turn_share", 0.16, 0.25), False, NAMES) == \
        ("the last turn had taken more than 25.0% of all the speaking time so far (it took "
         "16.0%)")
    assert phrase(step("last_turn_share", 0.0, 0.25), NAMES, present=[0.0] * 6) == \
        "nobody has spoken yet"
    assert condition_phrase(step("last_turn_vs_recent", 1.6, 1.3), True, NAMES) == (
        "the last turn had lasted at most 1.3 times as long as the recent turns on average "
        "(it lasted 1.6 times)")
    for t in (phrase(step("last_turn_vs_recent", 1.6, 1.3), NAMES),
              condition_phrase(step("last_turn_vs_recent", 1.6, 1.3), True, NAMES)):
        assert not IDENTIFIER.search(t) and "last_turn" not in t


def test_version_3_files_without_the_timing_summaries_still_load(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hibridge.explain import surrogates

    X = synthetic_X(300, seed=4)
    m = StubModel("addressee-first", seed=2)
    monkeypatch.setattr(surrogates, "TREE_FEATURES", TREE_FEATURES[:187])  # as fitted before
    old = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=3, seed=0, cross_fit=False)
    monkeypatch.undo()
    assert old.version == 3
    old.save(tmp_path / "v3", plots=False)
    doc = json.loads((tmp_path / "v3" / SURROGATE_DIR / "manifest.json").read_text())
    assert (doc["version"], doc["n_features"]) == (3, 187)
    back = load_surrogates(tmp_path / "v3", m.hierarchy)
    for name, tree in back.trees.items():
        assert tree.feature_names == TREE_FEATURES[:187]
        assert list(tree.predict(X)) == list(old.trees[name].predict(X))


def test_a_threshold_that_rounds_to_zero_shows_its_digit() -> None:
    """"took 22.9% of all the speaking time so far (more than 0.0%)" (SPRING dialogue_04
    after turn 6) looked met by anything: a threshold under 0.1 of its unit is shown to one
    significant digit, and stays what the tree compares."""
    from hibridge.explain.inputs import format_pair

    assert format_pair("last_turn_share", 0.229, 0.0003) == ("22.9%", "0.03%")
    assert format_pair("last_turn_share", 0.074, 0.0009) == ("7.4%", "0.09%")
    assert format_pair("seq_chunk_duration_5", 2.0, 0.04) == ("2.0 s", "0.04 s")
    assert format_pair("seq_chunk_duration_5", 2.0, 0.25) == ("2.0 s", "0.2 s")
    assert format_pair("last_turn_share", 0.229, 0.0) == ("22.9%", "0.0%")
    s = step("last_turn_share", 0.229, 0.0003)
    assert phrase(s, NAMES) == ("the last turn took 22.9% of all the speaking time so far "
                                "(more than 0.03%)")
