"""Distillation points: continuations follow the data's own turn sequences."""

from __future__ import annotations

import numpy as np

from hibridge.data.schema import Conversation, Turn
from hibridge.explain import distill
from hibridge.explain.distill import _draw, _key, _templates_and_followers, synthesize
from hibridge.features import FEATURE_INDEX, decision_points


def conv(cid: str = "c") -> Conversation:
    """The robot asks the group, Ann answers the robot, the robot comments to Ann; twice."""
    acts = [("robot", "ALL", "Factual Question"), ("Ann", "robot", "Positive Answer"),
            ("robot", "Ann", "Comment")] * 2
    turns = [Turn(i, s, a, act, 2.0 * i, 2.0 * i + 1.5) for i, (s, a, act) in enumerate(acts)]
    return Conversation(cid, turns, "robot")


def test_followers_are_the_turns_after_each_kind_of_turn() -> None:
    c = conv()
    tpls, followers = _templates_and_followers([c])
    assert len(tpls) == 6
    assert _key(c.turns[0], c) == (True, "Question", "all")
    ask = followers[(True, "Question", "all")]
    assert [tpls[i].act for i in ask] == ["Positive Answer"] * 2  # turns 1 and 4
    assert all(not tpls[i].robot_speaks and tpls[i].to == "robot" for i in ask)
    assert [tpls[i].act for i in followers[(False, "Answer", "robot")]] == ["Comment"] * 2
    assert sorted(followers[(True, "Question")]) == sorted(ask)  # the coarse form too
    assert (True, "Acknowledgement", "human") in followers  # the comment: one follower


def test_draw_uses_followers_when_there_are_enough_else_any_turn() -> None:
    c = conv()
    tpls, followers = _templates_and_followers([c, conv("d")])  # 4 answers after a question
    rng = np.random.default_rng(0)
    after_q = {_draw(tpls, followers, (True, "Question", "all"), rng).act for _ in range(50)}
    assert after_q == {"Positive Answer"}
    # a kind never seen with enough followers: every turn can come next
    anything = {_draw(tpls, followers, (False, "Statement", "all"), rng).act
                for _ in range(200)}
    assert anything == {"Factual Question", "Positive Answer", "Comment"}
    assert {_draw(tpls, None, None, rng).act for _ in range(200)} == anything


def test_markov_continuations_answer_the_robots_question(monkeypatch) -> None:  # noqa: ANN001
    convs = [conv(f"c{k}") for k in range(3)]
    dp = decision_points(convs)
    offsets = np.array([0, 7, 14])
    seeds = np.array([1, 8, 15])  # the states right after the robot asked the group
    col = FEATURE_INDEX["seq_chunk_utterance_type_5_Positive Answer"]
    for markov, expect in ((True, 1.0), (False, None)):
        syn = synthesize(convs, offsets, seeds, n_target=60, rng=np.random.default_rng(1),
                         continuations=4, continuation_turns=1, markov=markov)
        cont = syn.kind == distill.CONTINUED
        assert set(syn.seed.tolist()) <= set(seeds.tolist()) and cont.sum() == 12
        answered = float(np.mean(syn.X[cont, col]))
        if expect is not None:
            assert answered == expect  # every one-turn continuation is Ann's answer
        else:
            assert answered < 1.0  # drawn from all turns, some are not answers
    assert dp.X.shape[1] == 158
