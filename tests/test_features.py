"""Features: hand-computed rows, incremental == batch, decision points, Standardizer."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.features import (
    FEATURE_INDEX,
    FEATURE_NAMES,
    HUMAN_PERMUTATIONS,
    LAST_TURN_FEATURES,
    N_LAST_TURN,
    N_PARTICIPATION,
    NUMERIC_FEATURES,
    PARTICIPATION_FEATURES,
    ConversationState,
    DecisionPoints,
    FeatureEncoder,
    Standardizer,
    decision_points,
    grouped_flags,
    participation_features,
    recency_weights,
)
from hibridge.simulation import SCENARIOS, simulate
from hibridge.taxonomy import ALL, FINE_ACTS, JOINT_INDEX


def _t(i: int, spk: str, addr: str | None, act: str, start: float, end: float) -> Turn:
    return Turn(i, spk, addr, act, start, end, f"utterance {i}")


#: ann speaks first (slot 1) to bob (slot 2, addressee after speaker); cat appears only at t3
#: (slot 3). t2 overlaps t1 (silence clipped to 0); t3 has an unknown addressee.
SMALL = Conversation("small", [
    _t(0, "ann", "bob", "Opinion Question", 0.0, 1.5),
    _t(1, "bob", "robot", "Small Talk", 2.0, 3.0),
    _t(2, "robot", ALL, "Statement", 2.8, 4.8),
    _t(3, "cat", None, "Comment", 5.0, 5.5),
    _t(4, "robot", "cat", "Positive Answer", 6.0, 7.0),
    _t(5, "ann", ALL, "Follow Up", 7.0, 8.0),
    _t(6, "bob", "ann", "Opinion", 8.5, 9.0),
    _t(7, "robot", "bob", "Offer", 9.0, 10.0),
])


def _row(values: dict[str, float]) -> np.ndarray:
    out = np.zeros(len(FEATURE_NAMES))
    for name, v in values.items():
        out[FEATURE_INDEX[name]] = v
    return out


def _pos(k: int, speaker: str, addressee: str | None, act: str, dur: float,
         sil: float) -> dict[str, float]:
    d = {f"seq_chunk_speaker_{k}_{speaker}": 1.0, f"seq_chunk_utterance_type_{k}_{act}": 1.0,
         f"seq_chunk_present_{k}": 1.0, f"seq_chunk_duration_{k}": dur,
         f"seq_chunk_silence_{k}": sil}
    if addressee is not None:
        d[f"seq_chunk_addressee_{k}_{addressee}"] = 1.0
    return d


# State after t0..t2: three turns in the MOST RECENT positions 3..5, 0..2 padding.
ROW3 = _row({
    **_pos(3, "part_1", "part_2", "Opinion Question", 1.5, 0.0),
    **_pos(4, "part_2", "ROBOT", "Small Talk", 1.0, 0.5),
    **_pos(5, "ROBOT", "ALL", "Statement", 2.0, 0.0),          # overlap -> silence 0
    "global_time_edge_1_2": 1.5, "global_time_edge_2_0": 1.0,
    # robot -> ALL feeds every other participant of the conversation, cat (slot 3) included
    "global_time_edge_0_1": 2.0, "global_time_edge_0_2": 2.0, "global_time_edge_0_3": 2.0,
    "global_in_degree_0": 1.0, "global_in_degree_1": 2.0, "global_in_degree_2": 3.5,
    "global_in_degree_3": 2.0,
    "global_out_degree_0": 2.0, "global_out_degree_1": 1.5, "global_out_degree_2": 1.0,
})

# State after t0..t6: the window has shifted, position 0 = t1, position 5 = t6.
ROW7 = _row({
    **_pos(0, "part_2", "ROBOT", "Small Talk", 1.0, 0.5),
    **_pos(1, "ROBOT", "ALL", "Statement", 2.0, 0.0),
    **_pos(2, "part_3", None, "Comment", 0.5, 0.2),            # unknown addressee: no one-hot
    **_pos(3, "ROBOT", "part_3", "Positive Answer", 1.0, 0.5),
    **_pos(4, "part_1", "ALL", "Follow Up", 1.0, 0.0),
    **_pos(5, "part_2", "part_1", "Opinion", 0.5, 0.5),
    "global_time_edge_0_1": 2.0, "global_time_edge_0_2": 2.0, "global_time_edge_0_3": 3.0,
    "global_time_edge_1_0": 1.0, "global_time_edge_1_2": 2.5, "global_time_edge_1_3": 1.0,
    "global_time_edge_2_0": 1.0, "global_time_edge_2_1": 0.5,
    "global_in_degree_0": 2.0, "global_in_degree_1": 2.5, "global_in_degree_2": 4.5,
    "global_in_degree_3": 4.0,
    # cat's unknown-addressee Comment feeds no edge but counts as time spoken
    "global_out_degree_0": 3.0, "global_out_degree_1": 2.5, "global_out_degree_2": 1.5,
    "global_out_degree_3": 0.5,
})


def test_hand_computed_rows_batch() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    assert X.shape == (8, 158)
    np.testing.assert_array_equal(X[0], np.zeros(158))        # nothing seen yet
    np.testing.assert_allclose(X[3], ROW3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X[7], ROW7, rtol=0, atol=1e-12)
    # after one turn: only position 5 present
    assert X[1, FEATURE_INDEX["seq_chunk_present_5"]] == 1.0
    assert X[1, [FEATURE_INDEX[f"seq_chunk_present_{k}"] for k in range(5)]].sum() == 0


def test_hand_computed_rows_incremental() -> None:
    state = ConversationState("robot", participants=SMALL.humans)
    rows = []
    for turn in SMALL:
        rows.append(state.features())
        state.update(turn)
    np.testing.assert_allclose(rows[3], ROW3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[7], ROW7, rtol=0, atol=1e-12)
    assert state.n_turns == 8
    assert [state.slot_of(n) for n in ("robot", "ann", "bob", "cat")] == [0, 1, 2, 3]


def test_silence_counts_from_when_the_floor_was_last_free() -> None:
    """A short turn inside a long one does not free the floor: the next turn's silence runs
    from the long turn's end (AMI ES2008a has 151 such turns; the gap to the previous turn's
    end alone overstated them by up to 12.7 s)."""
    conv = Conversation("nested", [
        _t(0, "ann", ALL, "Statement", 0.0, 10.0),        # ann holds the floor 0-10 s
        _t(1, "robot", "ann", "Comment", 3.0, 4.0),       # a backchannel inside it
        _t(2, "bob", ALL, "Opinion", 9.0, 11.0),          # starts while ann still speaks
        _t(3, "ann", "bob", "Small Talk", 13.5, 14.0),    # 2.5 s after bob (the latest end)
    ])
    col = [FEATURE_INDEX["seq_chunk_silence_5"]]
    X = FeatureEncoder().encode_conversation(conv)
    # row k holds the turns before turn k: turn k-1's silence is at the last position
    assert X[1:, col].ravel().tolist() == [0.0, 0.0, 0.0]
    last = ConversationState("robot", conv.humans)
    for t in conv:
        last.update(t)
    assert last.features()[col].tolist() == [2.5]
    assert last.floor_free_at == 14.0
    np.testing.assert_array_equal(_incremental(conv), X)
    # the silences before turns 1-3 by hand: 0 (overlap), 0 (ann speaks till 10), 2.5
    from hibridge.features import silences

    assert silences([0.0, 3.0, 9.0, 13.5], [10.0, 4.0, 11.0, 14.0]).tolist() == \
        [0.0, 0.0, 0.0, 2.5]
    assert silences([], []).tolist() == [] and silences([2.0], [3.0]).tolist() == [0.0]


def test_a_refused_update_leaves_the_state_as_it_was() -> None:
    state = ConversationState("robot")
    for i, name in enumerate(["a", "b"]):
        state.update(_t(i, name, "robot", "Statement", i, i + 0.5))
    before = (state.features(), state.humans, state.n_turns, state.floor_free_at)
    bad = [(_t(2, "c", "d", "Statement", 2, 2.5),       # a 4th human as the addressee
            r"more than 3 humans \(a, b, c, d\)"),
           (_t(2, "x", "y", "Not An Act", 2, 2.5),      # a bad act from two new people
            "turn 2: unknown dialogue act 'Not An Act'"),
           (_t(2, ALL, "a", "Statement", 2, 2.5),       # ALL as a speaker
            "ALL cannot be a participant name")]
    for turn, message in bad:
        with pytest.raises(DataError, match=message):
            state.update(turn)
        np.testing.assert_array_equal(state.features(), before[0])
        assert (state.humans, state.n_turns, state.floor_free_at) == before[1:]
    state.update(_t(2, "c", ALL, "Statement", 2, 2.5))  # and it goes on as if nothing happened
    assert state.humans == ("a", "b", "c")
    assert state.features()[FEATURE_INDEX["global_time_edge_3_1"]] == 0.5


def test_all_feeds_only_known_participants_when_none_given() -> None:
    """A live robot that has not seen cat yet cannot address cat through ALL."""
    state = ConversationState("robot")
    for turn in SMALL.turns[:3]:
        state.update(turn)
    x = state.features()
    assert x[FEATURE_INDEX["global_time_edge_0_1"]] == 2.0
    assert x[FEATURE_INDEX["global_time_edge_0_2"]] == 2.0
    assert x[FEATURE_INDEX["global_time_edge_0_3"]] == 0.0
    assert state.humans == ("ann", "bob")


def test_fourth_human_is_an_error() -> None:
    state = ConversationState("robot")
    for i, name in enumerate(["a", "b", "c"]):
        state.update(_t(i, name, "robot", "Statement", i, i + 0.5))
    with pytest.raises(DataError, match=r"more than 3 humans \(a, b, c, d\)"):
        state.update(_t(3, "d", "robot", "Statement", 3, 3.5))
    conv = Conversation("big", [_t(i, n, ALL, "Statement", i, i + 1)
                                for i, n in enumerate("abcd")])
    with pytest.raises(DataError, match=r"conversation 'big' has more than 3 humans"):
        FeatureEncoder().encode_conversation(conv)


def test_decision_points_labels() -> None:
    dp = decision_points([SMALL, Conversation("empty", [])])
    assert len(dp) == 8
    assert dp.speak.tolist() == [0, 0, 1, 0, 1, 0, 0, 1]
    b = dp.behaviour.tolist()
    assert b[2] == JOINT_INDEX["Statement|ALL"]
    assert b[4] == JOINT_INDEX["Answer|INDIVIDUAL"]
    assert b[7] == JOINT_INDEX["Question|INDIVIDUAL"]
    assert [x for i, x in enumerate(b) if i not in (2, 4, 7)] == [-1] * 5
    assert dp.after_turn.tolist() == list(range(8))
    assert set(dp.conversation_id) == {"small"}
    assert [dp.behaviour_label(i) for i in (0, 2, 4)] == ["", "Statement|ALL",
                                                         "Answer|INDIVIDUAL"]
    sub = dp.subset(dp.behaviour_mask)
    assert len(sub) == 3 and sub.after_turn.tolist() == [2, 4, 7]
    np.testing.assert_array_equal(sub.X[2], dp.X[7])


def test_robot_turn_with_unknown_addressee_has_no_behaviour() -> None:
    conv = Conversation("c", [_t(0, "ann", "robot", "Factual Question", 0, 1),
                              _t(1, "robot", None, "Positive Answer", 1, 2)])
    dp = decision_points([conv])
    assert dp.speak.tolist() == [0, 1] and dp.behaviour.tolist() == [-1, -1]


def test_progress_callback() -> None:
    calls: list[tuple[str, int, int]] = []
    decision_points([SMALL, SMALL], progress=lambda *a: calls.append(a))
    assert calls == [("features", 1, 2), ("features", 2, 2)]


# ------------------------------------------------------------------ incremental == batch

_NAMES = ("robot", "h1", "h2", "h3")


@st.composite
def conversations(draw: st.DrawFn) -> Conversation:
    n = draw(st.integers(0, 15))
    n_humans = draw(st.integers(1, 3))
    people = _NAMES[: n_humans + 1]
    turns, clock = [], 0.0
    for i in range(n):
        spk = draw(st.sampled_from(people))
        addr = draw(st.sampled_from([None, ALL, *[p for p in people if p != spk]]))
        act = draw(st.sampled_from(FINE_ACTS))
        gap = draw(st.floats(-1.0, 3.0, allow_nan=False))
        dur = draw(st.floats(0.0, 8.0, allow_nan=False))
        start = max(0.0, clock + gap)
        turns.append(Turn(i, spk, addr, act, start, start + dur))
        clock = start + dur
    return Conversation("h", turns)


def _incremental(conv: Conversation, given: bool = True,
                 declared: list[str] | None = None) -> np.ndarray:
    state = ConversationState(conv.robot, declared if declared is not None
                              else conv.humans if given else None)
    rows = []
    for t in conv:
        rows.append(state.features())
        state.update(t)
    return np.array(rows).reshape(len(conv), 158)


@settings(max_examples=150, deadline=None)
@given(conversations())
def test_incremental_equals_batch(conv: Conversation) -> None:
    np.testing.assert_array_equal(_incremental(conv), FeatureEncoder().encode_conversation(conv))


@settings(max_examples=150, deadline=None)
@given(conversations(), st.randoms(use_true_random=False))
def test_incremental_equals_batch_whatever_the_declared_order(conv: Conversation,
                                                              rnd: Any) -> None:
    """People known in advance in any order: slots still go by first appearance."""
    declared = list(conv.humans)
    rnd.shuffle(declared)
    np.testing.assert_array_equal(_incremental(conv, declared=declared),
                                  FeatureEncoder().encode_conversation(conv))


def test_declared_order_is_renumbered_by_first_appearance() -> None:
    state = ConversationState("robot", ["cat", "bob", "ann"])
    assert state.humans == ("cat", "bob", "ann") and state.slot_of("ann") == 3
    rows = []
    for turn in SMALL.turns:
        rows.append(state.features())
        state.update(turn)
        if turn.turn == 0:  # ann spoke to bob: ann is part_1, bob part_2, cat still waits
            assert state.humans == ("ann", "bob", "cat") and state.slot_of("ann") == 1
    np.testing.assert_allclose(rows[3], ROW3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[7], ROW7, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rows, FeatureEncoder().encode_conversation(SMALL))


def test_a_newcomer_moves_ahead_of_a_person_not_seen_yet() -> None:
    """zed is known in advance and gets the robot's turn to ALL; amy, who was not, speaks
    first and so takes part_1: zed's edge moves to part_2 with zed."""
    state = ConversationState("robot", ["zed"])
    state.update(_t(0, "robot", ALL, "Statement", 0.0, 2.0))
    f = FEATURE_INDEX
    assert state.features()[f["global_time_edge_0_1"]] == 2.0
    state.update(_t(1, "amy", "robot", "Comment", 2.0, 3.0))
    x = state.features()
    assert state.humans == ("amy", "zed") and state.slot_of("zed") == 2
    assert (x[f["global_time_edge_0_1"]], x[f["global_time_edge_0_2"]]) == (0.0, 2.0)
    assert (x[f["global_in_degree_1"]], x[f["global_in_degree_2"]]) == (0.0, 2.0)
    assert (x[f["global_out_degree_1"]], x[f["global_time_edge_1_0"]]) == (1.0, 1.0)
    assert x[f["seq_chunk_speaker_5_part_1"]] == 1.0 and x[f["seq_chunk_speaker_5_part_2"]] == 0


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(SCENARIOS), st.integers(0, 2**32 - 1))
def test_incremental_equals_batch_on_simulated(scenario: str, seed: int) -> None:
    conv = simulate(scenario, 1, seed=seed)[0].conversations[0]
    np.testing.assert_array_equal(_incremental(conv), FeatureEncoder().encode_conversation(conv))


# ------------------------------------------------------------------ Standardizer


def test_standardizer_uses_train_rows_and_present_positions_only() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    train = X[:4]                     # rows 0..3: position 5 present in rows 1..3
    s = Standardizer().fit(train)
    k = NUMERIC_FEATURES.index("seq_chunk_duration_5")
    # durations at position 5 in rows 1..3: 1.5, 1.0, 2.0 (row 0 is padding, ignored)
    assert s.mean_[k] == pytest.approx(1.5)
    assert s.std_[k] == pytest.approx(np.std([1.5, 1.0, 2.0]))
    # position 0 never present in the training rows -> mean 0, std 1
    k0 = NUMERIC_FEATURES.index("seq_chunk_duration_0")
    assert (s.mean_[k0], s.std_[k0]) == (0.0, 1.0)
    # graph columns use every training row; a constant column gets std 1
    ke = NUMERIC_FEATURES.index("global_time_edge_3_0")
    assert (s.mean_[ke], s.std_[ke]) == (0.0, 1.0)
    ko = NUMERIC_FEATURES.index("global_out_degree_1")
    assert s.mean_[ko] == pytest.approx(np.mean([0, 1.5, 1.5, 1.5]))

    Z = s.transform(X)
    assert Z.dtype == np.float32 and Z.shape == X.shape
    # padding stays exactly 0 for numeric columns of missing positions
    for k in range(6):
        absent = X[:, FEATURE_INDEX[f"seq_chunk_present_{k}"]] == 0
        for col in (f"seq_chunk_duration_{k}", f"seq_chunk_silence_{k}"):
            assert np.all(Z[absent, FEATURE_INDEX[col]] == 0)
    # one-hots untouched
    onehot = [i for i, n in enumerate(FEATURE_NAMES) if n not in NUMERIC_FEATURES]
    np.testing.assert_array_equal(Z[:, onehot], X[:, onehot].astype(np.float32))
    # z-score of row 7's position-5 duration 0.5 s: (0.5 - 1.5) / std
    c = FEATURE_INDEX["seq_chunk_duration_5"]
    assert Z[7, c] == pytest.approx((0.5 - 1.5) / np.std([1.5, 1.0, 2.0]), rel=1e-6)
    assert s.inverse_numeric("seq_chunk_duration_5", float(Z[7, c])) == pytest.approx(0.5)


def test_standardizer_round_trip_and_errors() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    s = Standardizer().fit(X)
    d = json.loads(json.dumps(s.to_dict()))
    s2 = Standardizer.from_dict(d)
    np.testing.assert_array_equal(s2.transform(X), s.transform(X))
    with pytest.raises(ConfigError, match="not fitted"):
        Standardizer().transform(X)
    with pytest.raises(DataError, match=r"shape \(n, 158\)"):
        s.transform(X[:, :10])
    with pytest.raises(BundleError, match="not a hibridge standardizer"):
        Standardizer.from_dict({"mean": []})
    bad = dict(d, std=[0.0] * 32)
    with pytest.raises(BundleError, match="std > 0"):
        Standardizer.from_dict(bad)
    with pytest.raises(ConfigError, match="not a numeric feature"):
        s.inverse_numeric("seq_chunk_present_0", 1.0)


def test_standardizer_recency_weights_older_turns_geometrically() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    plain, rec = Standardizer().fit(X), Standardizer(recency=0.5).fit(X)
    Z, Zr = plain.transform(X), rec.transform(X)
    # the last turn (position 5) and the graph columns are untouched; position 4 is halved,
    # position 0 (five turns older) weighted 0.5**5
    for name, w in (("seq_chunk_duration_5", 1.0), ("seq_chunk_speaker_5_ROBOT", 1.0),
                    ("global_out_degree_1", 1.0), ("seq_chunk_duration_4", 0.5),
                    ("seq_chunk_addressee_4_ALL", 0.5), ("seq_chunk_present_0", 1 / 32)):
        c = FEATURE_INDEX[name]
        np.testing.assert_allclose(Zr[:, c], w * Z[:, c], rtol=1e-6)
        assert recency_weights(0.5)[c] == w
    # the same statistics; the weight travels with the description (version 2), and a
    # recency-1 description stays version 1 (readable by older hibridge)
    np.testing.assert_array_equal(rec.mean_, plain.mean_)
    d = json.loads(json.dumps(rec.to_dict()))
    assert (d["version"], d["recency"]) == (2, 0.5) and plain.to_dict()["version"] == 1
    np.testing.assert_array_equal(Standardizer.from_dict(d).transform(X), Zr)
    with pytest.raises(BundleError, match="recency 1.5 is not in"):
        Standardizer.from_dict(dict(d, recency=1.5))
    with pytest.raises(ConfigError, match=r"recency must be in \(0, 1\]"):
        Standardizer(recency=0.0)


def test_human_permutations_renumber_every_slot_column_consistently() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    assert len(HUMAN_PERMUTATIONS) == 6
    np.testing.assert_array_equal(HUMAN_PERMUTATIONS[0], np.arange(len(FEATURE_NAMES)))
    swap = X[:, HUMAN_PERMUTATIONS[2]]                 # humans 1 and 2 exchanged
    f = FEATURE_INDEX
    for a, b in (("seq_chunk_speaker_5_part_1", "seq_chunk_speaker_5_part_2"),
                 ("seq_chunk_addressee_3_part_2", "seq_chunk_addressee_3_part_1"),
                 ("global_out_degree_1", "global_out_degree_2"),
                 ("global_in_degree_2", "global_in_degree_1"),
                 ("global_time_edge_1_2", "global_time_edge_2_1"),
                 ("global_time_edge_0_1", "global_time_edge_0_2"),
                 ("global_time_edge_3_1", "global_time_edge_3_2")):
        np.testing.assert_array_equal(swap[:, f[a]], X[:, f[b]])
    for same in ("seq_chunk_speaker_5_ROBOT", "seq_chunk_addressee_4_ALL", "global_in_degree_0",
                 "global_out_degree_3", "seq_chunk_duration_5", "global_time_edge_0_3"):
        np.testing.assert_array_equal(swap[:, f[same]], X[:, f[same]])
    # a relabelling keeps every row's totals, and applying it twice is the identity
    np.testing.assert_array_equal(swap.sum(axis=1), X.sum(axis=1))
    np.testing.assert_array_equal(swap[:, HUMAN_PERMUTATIONS[2]], X)


def test_decision_points_concatenate() -> None:
    a = decision_points([SMALL])
    both = DecisionPoints.concatenate([a, a])
    assert len(both) == 16 and both.after_turn.tolist() == list(range(8)) * 2
    assert len(DecisionPoints.concatenate([])) == 0


def test_unknown_act_is_a_data_error() -> None:
    state = ConversationState()
    with pytest.raises(DataError, match="turn 4: unknown dialogue act 'Joke'"):
        state.update(_t(4, "ann", "robot", "Joke", 0, 1))
    assert state.n_turns == 0


def test_feature_table_with_a_standardizer_that_adds_inputs(tmp_path) -> None:
    import csv

    from hibridge.features import write_feature_table

    dp = decision_points(Dataset([SMALL]))
    std = Standardizer(participation=True, last_turn=True).fit(dp.X)
    write_feature_table(dp, tmp_path / "f.csv", std)
    rows = list(csv.reader((tmp_path / "f.csv").open()))
    assert rows[0][4:] == list(std.output_names)
    assert len(std.output_names) == std.n_outputs == 158 + N_PARTICIPATION + N_LAST_TURN
    np.testing.assert_allclose(np.array(rows[1:], dtype=object)[:, 4:].astype(float),
                               std.transform(dp.X), rtol=1e-6, atol=1e-6)


def test_features_cli_bad_input_writes_nothing(tmp_path, capsys) -> None:
    from hibridge.cli import main

    bad = tmp_path / "bad.csv"
    bad.write_text("conversation_id,turn,speaker,addressee,dialogue_act\nc,1,ann,robot,Joke\n")
    out = tmp_path / "f.csv"
    assert main(["features", str(bad), "--out", str(out)]) == 1
    assert "unknown dialogue act" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_participation_summaries_by_hand_and_in_the_standardizer() -> None:
    """After SMALL's first four turns the robot spoke 2 s, ann 1.5, bob 1, cat 0.5 (5 s in all);
    bob was addressed 1.5 + 2 s, ann 2 s (the robot's turn to ALL, before cat joined), the
    robot 1 s (6.5 s in all)."""
    state = ConversationState()
    for t in SMALL.turns[:4]:
        state.update(t)
    x = state.features()[None, :]
    got = dict(zip(PARTICIPATION_FEATURES, participation_features(x)[0], strict=True))
    want = {"share_spoken_0": 0.4, "share_spoken_1": 0.3, "share_spoken_2": 0.2,
            "share_spoken_3": 0.1, "share_addressed_0": 1 / 6.5, "share_addressed_1": 2 / 6.5,
            "share_addressed_2": 3.5 / 6.5, "share_addressed_3": 0.0,
            "human_share_first": 0.3, "human_share_second": 0.2, "human_share_third": 0.1,
            "humans_spoken": 3.0, "human_spread": (1.5 - 0.5) / (3.0 + 1.0),
            "seconds_spoken": 5.0}
    assert got == pytest.approx(want)
    # an empty state has no shares (no division by zero) and one human has no spread
    empty = participation_features(np.zeros((1, len(FEATURE_NAMES))))[0]
    assert not empty.any()
    one = np.zeros((1, len(FEATURE_NAMES)))
    one[0, FEATURE_INDEX["global_out_degree_2"]] = 4.0
    row = dict(zip(PARTICIPATION_FEATURES, participation_features(one)[0], strict=True))
    assert (row["human_spread"], row["humans_spoken"], row["human_share_first"]) == (0, 1, 1)
    # renumbering the humans moves their shares with them and leaves the summaries alone
    perm = participation_features(x[:, HUMAN_PERMUTATIONS[5]])[0]
    np.testing.assert_allclose(perm[1:4], participation_features(x)[0][[3, 2, 1]])
    np.testing.assert_allclose(perm[8:], participation_features(x)[0][8:])

    X = FeatureEncoder().encode_conversation(SMALL)
    s = Standardizer(recency=0.5, participation=True).fit(X)
    Z = s.transform(X)
    assert Z.shape == (len(X), s.n_outputs) == (len(X), len(FEATURE_NAMES) + N_PARTICIPATION)
    np.testing.assert_array_equal(Z[:, :len(FEATURE_NAMES)],
                                  Standardizer(recency=0.5).fit(X).transform(X))
    B = participation_features(X)
    B[:, -1] = np.log1p(B[:, -1])  # seconds spoken enter as log(1 + s)
    sd = np.where(B.std(axis=0) > 0, B.std(axis=0), 1.0)
    np.testing.assert_allclose(Z[:, len(FEATURE_NAMES):], (B - B.mean(axis=0)) / sd, atol=1e-6)
    d = json.loads(json.dumps(s.to_dict()))
    assert d["version"] == 3 and d["participation"]["columns"] == list(PARTICIPATION_FEATURES)
    np.testing.assert_array_equal(Standardizer.from_dict(d).transform(X), Z)
    bad = dict(d, participation=dict(d["participation"], std=[0.0] * N_PARTICIPATION))
    with pytest.raises(BundleError, match="participation mean/std must be 14 finite"):
        Standardizer.from_dict(bad)
    with pytest.raises(ConfigError, match="not fitted"):
        Standardizer(participation=True).transform(X)


def test_participation_summaries_of_impossible_negative_seconds_stay_finite() -> None:
    """Perturbed points (the explanations' distillation) can carry negative seconds; they
    count as 0, so the model never sees NaN."""
    x = np.zeros((1, len(FEATURE_NAMES)))
    x[0, FEATURE_INDEX["global_out_degree_0"]] = -3.0
    x[0, FEATURE_INDEX["global_out_degree_1"]] = 2.0
    x[0, FEATURE_INDEX["global_in_degree_1"]] = -1.0
    row = dict(zip(PARTICIPATION_FEATURES, participation_features(x)[0], strict=True))
    assert (row["share_spoken_0"], row["share_spoken_1"], row["seconds_spoken"]) == (0, 1, 2)
    z = Standardizer(participation=True).fit(np.vstack([x, 2 * np.abs(x)])).transform(x)
    assert np.isfinite(z).all()


def test_log_seconds_standardises_log1p_of_present_seconds_only() -> None:
    X = FeatureEncoder().encode_conversation(SMALL)
    s = Standardizer(log_seconds=True).fit(X[:4])
    k = NUMERIC_FEATURES.index("seq_chunk_duration_5")
    # position 5's durations in rows 1..3 (row 0 is padding): 1.5, 1.0, 2.0 s
    logs = np.log1p([1.5, 1.0, 2.0])
    assert (s.mean_[k], s.std_[k]) == pytest.approx((logs.mean(), logs.std()))
    Z = s.transform(X)
    c = FEATURE_INDEX["seq_chunk_duration_5"]
    assert Z[7, c] == pytest.approx((np.log1p(0.5) - logs.mean()) / logs.std(), rel=1e-6)
    # back in seconds, padding still exactly 0, one-hots untouched
    assert s.inverse_numeric("seq_chunk_duration_5", float(Z[7, c])) == pytest.approx(0.5)
    absent = X[:, FEATURE_INDEX["seq_chunk_present_5"]] == 0
    assert absent.any() and np.all(Z[absent, c] == 0)
    onehot = [i for i, n in enumerate(FEATURE_NAMES) if n not in NUMERIC_FEATURES]
    np.testing.assert_array_equal(Z[:, onehot], X[:, onehot].astype(np.float32))
    # impossible negative seconds (perturbed points) count as 0 instead of giving NaN
    neg = X[7:8].copy()
    neg[0, c] = -2.0
    assert np.isfinite(s.transform(neg)).all()
    d = json.loads(json.dumps(s.to_dict()))
    assert (d["version"], d["log_seconds"]) == (4, True)
    np.testing.assert_array_equal(Standardizer.from_dict(d).transform(X), Z)
    with pytest.raises(BundleError, match="log_seconds must be true or false"):
        Standardizer.from_dict(dict(d, log_seconds="yes"))


def test_last_turn_flags_by_hand_and_in_the_standardizer() -> None:
    """SMALL's last turn before row k is turn k - 1: row 1 follows ann's opinion question to
    bob (a person spoke, one person addressed, a question)."""
    X = FeatureEncoder().encode_conversation(SMALL)
    assert LAST_TURN_FEATURES == ("group_speaker_human_5", "group_addressee_human_5",
                                  "group_act_5_Question", "group_act_5_Answer",
                                  "group_act_5_Acknowledgement") and N_LAST_TURN == 5
    G = grouped_flags(X, LAST_TURN_FEATURES)
    assert G[0].tolist() == [0, 0, 0, 0, 0]          # nothing said yet
    assert G[1].tolist() == [1, 1, 1, 0, 0]
    # the flags do not depend on how the humans are numbered
    np.testing.assert_array_equal(grouped_flags(X[:, HUMAN_PERMUTATIONS[4]], LAST_TURN_FEATURES),
                                  G)
    with pytest.raises(ConfigError, match="'group_act_5_Joke' is not a grouped flag"):
        grouped_flags(X, ["group_act_5_Joke"])

    s = Standardizer(recency=0.5, participation=True, last_turn=True).fit(X)
    Z = s.transform(X)
    width = len(FEATURE_NAMES) + N_PARTICIPATION
    assert Z.shape == (len(X), s.n_outputs) == (len(X), width + N_LAST_TURN)
    # the participation block as without the flags, then the flags z-scored
    np.testing.assert_array_equal(
        Z[:, :width], Standardizer(recency=0.5, participation=True).fit(X).transform(X))
    sd = np.where(G.std(axis=0) > 0, G.std(axis=0), 1.0)
    np.testing.assert_allclose(Z[:, width:], (G - G.mean(axis=0)) / sd, atol=1e-6)
    d = json.loads(json.dumps(s.to_dict()))
    assert d["version"] == 4 and d["last_turn"]["columns"] == list(LAST_TURN_FEATURES)
    np.testing.assert_array_equal(Standardizer.from_dict(d).transform(X), Z)
    bad = dict(d, last_turn=dict(d["last_turn"], mean=[0.0] * 4))
    with pytest.raises(BundleError, match="last-turn mean/std must be 5 finite"):
        Standardizer.from_dict(bad)
    # only the flags: 158 + 5 columns; a reader of version 3 would refuse version 4
    only = Standardizer(last_turn=True).fit(X)
    assert only.transform(X).shape == (len(X), len(FEATURE_NAMES) + N_LAST_TURN)
    with pytest.raises(ConfigError, match="not fitted"):
        Standardizer(last_turn=True).transform(X)
