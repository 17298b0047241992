"""The LLM prompt baseline (paper Sec. 5.2): prompt, parsing, re-asking, ranking."""

from __future__ import annotations

import numpy as np
import pytest
from _llm_server import FakeLLMServer

from hibridge.baselines.llm_baseline import LLMBaseline, make_llm_baseline
from hibridge.baselines.llm_prompt import (
    CONTEXTS,
    H_ANSWER,
    H_AVOID,
    H_EXAMPLES,
    H_HISTORY,
    H_LABELS,
    H_TASK,
    parse_reply,
    rank_scores,
)
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import ConfigError, DataError, ServiceError
from hibridge.llm import LLMClient, LLMConfig
from hibridge.taxonomy import JOINT_CLASSES, JOINT_INDEX

# -- a small hand-built dataset -------------------------------------------------------------

SCRIPT = [  # (speaker, addressee, act, text)
    ("Pat", "ARI", "Factual Question", "Where is the lift?"),
    ("ARI", "Pat", "Other Answer", "The lift is on your left."),
    ("Com", "ARI", "Comment", "Thanks a lot."),
    ("ARI", "ALL", "Opinion Question", "How was your journey here?"),
    ("Pat", "ARI", "Other Answer", "It was long."),
    ("Com", "Pat", "Opinion", "It really was."),
    ("ARI", "ALL", "Comment", "I am sorry to hear that."),
    ("Pat", "ARI", "Factual Question", "Is there a cafe?"),
    ("ARI", "Pat", "Positive Answer", "Yes, on the ground floor."),
    ("Com", "ARI", "Factual Question", "When does it close?"),
    ("ARI", "Com", "Other Answer", "At six."),
    ("ARI", "ALL", "Statement", "Your appointment is at three."),
]


def conversation(cid: str) -> Conversation:
    turns = [Turn(i + 1, s, a, act, float(2 * i), float(2 * i + 1.5), f"{text} ({cid})")
             for i, (s, a, act, text) in enumerate(SCRIPT)]
    return Conversation(cid, turns, robot="ARI")


DATASET = Dataset([conversation("d1"), conversation("d2")], name="toy")


def robot_points(cids=("d1", "d2")) -> tuple[list[str], list[int], np.ndarray]:
    """Keys and labels of the robot's turns (decision point t = state before turn t)."""
    c, t, y = [], [], []
    for cid in cids:
        conv = DATASET.by_id(cid)
        for i, turn in enumerate(conv.turns):
            if turn.speaker == "ARI":
                leaf = {"Other Answer": "Answer", "Positive Answer": "Answer",
                        "Opinion Question": "Question", "Comment": "Acknowledgement",
                        "Statement": "Statement"}[turn.dialogue_act]
                c.append(cid)
                t.append(i)
                addr = "ALL" if turn.addressee == "ALL" else "INDIVIDUAL"
                y.append(JOINT_INDEX[f"{leaf}|{addr}"])
    return c, t, np.array(y)


class ScriptedLLM:
    """In-process ChatBackend: replies from a list (then a default), recording every call."""

    def __init__(self, replies=(), default="ALL | Question"):
        self.replies = list(replies)
        self.default = default
        self.calls: list[dict] = []

    def chat(self, messages, temperature=1.0, top_p=1.0, max_tokens=40):
        self.calls.append({"messages": messages, "temperature": temperature, "top_p": top_p,
                           "max_tokens": max_tokens})
        return self.replies.pop(0) if self.replies else self.default


def fitted(llm, **kw) -> LLMBaseline:
    c, t, y = robot_points(("d1",))
    return LLMBaseline(llm, DATASET, **kw).fit(None, y, keys=(c, t))


# -- prompt -------------------------------------------------------------------------------

def test_prompt_has_the_papers_five_parts():
    model = fitted(ScriptedLLM(), context="clinic")
    system, user = (m["content"] for m in model.messages("d2", 10))
    # (i) context + task, (ii) labels with definitions
    assert system.index(H_TASK) < system.index(H_LABELS)
    assert CONTEXTS["clinic"] in system
    assert "predict the robot's next turn" in system
    for label in ("ALL:", "INDIVIDUAL:", "Question:", "Statement:", "Acknowledgement:",
                  "Follow-up:", "Answer:"):
        assert f"- {label}" in system
    # (v) examples, (iii) history, (iv) answers to avoid — in this order
    positions = [user.index(h) for h in (H_EXAMPLES, H_HISTORY, H_AVOID, H_ANSWER)]
    assert positions == sorted(positions)
    examples = user[user.index(H_EXAMPLES):user.index(H_HISTORY)]
    assert [line for line in examples.splitlines() if line.startswith("Example ")] == [
        "Example 1", "Example 2", "Example 3"]
    assert examples.count("Robot's next move: ") == 3
    avoid = user[user.index(H_AVOID):user.index(H_ANSWER)]
    assert avoid.splitlines()[1] == "None."


def test_history_is_the_five_turns_before_the_point_with_roles():
    model = fitted(ScriptedLLM(), history=5)
    user = model.messages("d2", 10)[1]["content"]
    block = user[user.index(H_HISTORY):user.index(H_AVOID)].strip().splitlines()
    assert block[0] == f"{H_HISTORY} (the 5 most recent turns, oldest first)"
    assert block[1] == "Participants: Robot and 2 people (Person 1, Person 2)."
    assert block[2:] == [
        "Person 2 -> Person 1 [Opinion]: It really was. (d2)",
        "Robot -> everyone [Comment]: I am sorry to hear that. (d2)",
        "Person 1 -> Robot [Factual Question]: Is there a cafe? (d2)",
        "Robot -> Person 1 [Positive Answer]: Yes, on the ground floor. (d2)",
        "Person 2 -> Robot [Factual Question]: When does it close? (d2)",
    ]
    assert "Pat" not in user and "Com " not in user and "ARI" not in user


def test_start_of_conversation_and_custom_context():
    model = fitted(ScriptedLLM(), context="A robot greets two visitors at a museum entrance.")
    system, user = (m["content"] for m in model.messages("d2", 0))
    assert "A robot greets two visitors at a museum entrance." in system
    assert "(the conversation has not started yet)" in user
    with pytest.raises(ConfigError, match="unknown LLM context 'zoo'; use auto, mall, clinic"):
        LLMBaseline(ScriptedLLM(), DATASET, context="zoo")


def test_auto_context_from_dataset_name():
    assert LLMBaseline(ScriptedLLM(), DATASET).context_text == CONTEXTS["generic"]
    for name, key in (("sim-mall", "mall"), ("spring-hospital", "clinic"), ("ami", "meeting")):
        ds = Dataset(DATASET.conversations, name=name)
        assert LLMBaseline(ScriptedLLM(), ds).context_text == CONTEXTS[key]


def test_examples_are_deterministic_by_seed_and_cover_classes():
    c, t, y = robot_points()
    a = LLMBaseline(ScriptedLLM(), DATASET, seed=3).fit(None, y, keys=(c, t))
    b = LLMBaseline(ScriptedLLM(), DATASET, seed=3).fit(None, y, keys=(c, t))
    assert a.examples_ == b.examples_
    assert len(a.examples_) == 3
    assert len({e.label for e in a.examples_}) == 3          # one per class first
    seeds = {tuple(LLMBaseline(ScriptedLLM(), DATASET, seed=s).fit(None, y, keys=(c, t))
                   .examples_) for s in range(6)}
    assert len(seeds) > 1
    for e in a.examples_:  # each example is a real labelled training point
        i = [k for k in range(len(c)) if (c[k], t[k]) == (e.conversation_id, e.after_turn)][0]
        assert JOINT_CLASSES[y[i]] == e.label


# -- asking, re-asking, ranking -------------------------------------------------------------

def test_reasks_with_answers_to_avoid_until_top5():
    llm = ScriptedLLM(["ALL | Question", "INDIVIDUAL | Answer", "everyone, statement",
                       "Person 2 - follow-up", "ALL | Acknowledgement"])
    model = fitted(llm)
    proba = model.predict_proba(None, keys=(["d2"], [10]))
    assert model.rankings_ == [["Question|ALL", "Answer|INDIVIDUAL", "Statement|ALL",
                                "Follow-up|INDIVIDUAL", "Acknowledgement|ALL"]]
    assert len(llm.calls) == 5
    avoid_lists = []
    for call in llm.calls:
        user = call["messages"][1]["content"]
        block = user[user.index(H_AVOID):user.index(H_ANSWER)].strip().splitlines()[1:]
        avoid_lists.append([x.removeprefix("- ") for x in block if x.startswith("- ")])
    assert avoid_lists == [[], ["ALL | Question"], ["ALL | Question", "INDIVIDUAL | Answer"],
                           ["ALL | Question", "INDIVIDUAL | Answer", "ALL | Statement"],
                           ["ALL | Question", "INDIVIDUAL | Answer", "ALL | Statement",
                            "INDIVIDUAL | Follow-up"]]
    assert all((c["temperature"], c["top_p"], c["max_tokens"]) == (1.0, 1.0, 40)
               for c in llm.calls)
    expected = np.full(10, 3.0)
    for score, cls in zip((10, 9, 8, 7, 6), model.rankings_[0], strict=True):
        expected[JOINT_INDEX[cls]] = score
    np.testing.assert_allclose(proba[0], expected / 55.0)
    top = model.top_k(None, k=3, keys=(["d2"], [10]))[0]
    assert [name for name, _ in top] == ["Question|ALL", "Answer|INDIVIDUAL", "Statement|ALL"]


def test_malformed_and_repeated_replies_are_counted_and_reasked():
    llm = ScriptedLLM(["I am not sure.", "ALL | Question", "ALL | Question", "",
                       "INDIVIDUAL | Answer", "42", "nothing"], default="???")
    model = fitted(llm, max_failures=4)
    model.predict_proba(None, keys=(["d1"], [1]))
    assert model.rankings_ == [["Question|ALL", "Answer|INDIVIDUAL"]]
    assert (model.n_invalid_, model.n_repeats_) == (4, 1)
    assert model.run_stats() == {"queries": 7, "cache_hits": 0, "invalid_replies": 4,
                                 "repeated_replies": 1, "short_rankings": 1}
    assert len(llm.calls) == 7          # 2 good + 5 failures (= max_failures + the last one)
    # a malformed reply is re-asked with the same answers to avoid
    first, second = (c["messages"] for c in llm.calls[:2])
    assert first == second


def test_giving_up_gives_uniform_scores():
    model = fitted(ScriptedLLM(default="no idea"), max_failures=2)
    p = model.predict_proba(np.zeros((1, 158)), keys=(["d1"], [3]))
    np.testing.assert_allclose(p, np.full((1, 10), 0.1))
    assert model.n_invalid_ == 3


def test_cache_by_prompt_within_a_run():
    llm = ScriptedLLM(["ALL | Question", "INDIVIDUAL | Answer"], default="nonsense")
    model = fitted(llm, top_k=2)
    a = model.predict_proba(None, keys=(["d1"], [5]))
    n = len(llm.calls)
    b = model.predict_proba(None, keys=(["d1"], [5]))
    np.testing.assert_array_equal(a, b)
    assert len(llm.calls) == n and model.n_cache_hits_ == 2


@pytest.mark.parametrize(("reply", "expected"), [
    ("ALL | Question", "Question|ALL"),
    ("individual | answer", "Answer|INDIVIDUAL"),
    ("Answer|INDIVIDUAL", "Answer|INDIVIDUAL"),
    ("**INDIVIDUAL - Follow-up question**", "Follow-up|INDIVIDUAL"),
    ("everyone; Opinion Question.", "Question|ALL"),
    ("The whole group: Comment", "Acknowledgement|ALL"),
    ("Person 2 | Negative Answer", "Answer|INDIVIDUAL"),
    ("Robot's next move: ALL | Statement", "Statement|ALL"),
    ("Answer: group | small talk", "Question|ALL"),
    ("Addressee: left participant, dialogue act: offer", "Question|INDIVIDUAL"),
    ("ALL", None),
    ("Question", None),
    ("", None),
    ("I cannot answer that without more context.", None),
])
def test_parse_reply(reply, expected):
    assert parse_reply(reply) == expected


def test_rank_scores_hand_computed():
    np.testing.assert_allclose(rank_scores([]), np.full(10, 0.1))
    s = rank_scores(["Answer|ALL"])      # 10 for the ranked, (10 - 1 + 1) / 2 = 5 for the rest
    assert s[JOINT_INDEX["Answer|ALL"]] == pytest.approx(10 / 55)
    assert s[JOINT_INDEX["Question|ALL"]] == pytest.approx(5 / 55)
    assert s.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="repeated"):
        rank_scores(["Answer|ALL", "Answer|ALL"])


# -- errors and persistence -----------------------------------------------------------------

def test_clear_errors():
    with pytest.raises(ServiceError, match="set HIBRIDGE_LLM_BASE_URL and HIBRIDGE_LLM_MODEL"):
        LLMBaseline(None, DATASET)
    model = LLMBaseline(ScriptedLLM(), DATASET)
    c, t, y = robot_points()
    with pytest.raises(ConfigError, match=r"keys=\(conversation_ids, after_turns\)"):
        model.fit(np.zeros((len(y), 158)), y)
    with pytest.raises(ConfigError, match="not fitted"):
        model.predict_proba(None, keys=(["d1"], [1]))
    model.fit(None, y, keys=(c, t))
    with pytest.raises(DataError, match="conversation 'zz' is not in the dataset"):
        model.predict_proba(None, keys=(["zz"], [1]))
    with pytest.raises(DataError, match="has 12 turns, no decision point after turn 40"):
        model.predict_proba(None, keys=(["d1"], [40]))
    with pytest.raises(DataError, match="keys have 1 rows but X has 2"):
        model.predict_proba(np.zeros((2, 158)), keys=(["d1"], [1]))
    with pytest.raises(ConfigError, match="top_k must be an integer in 1..10"):
        LLMBaseline(ScriptedLLM(), DATASET, top_k=11)


def test_make_llm_baseline_without_endpoint(monkeypatch):
    monkeypatch.delenv("HIBRIDGE_LLM_BASE_URL", raising=False)
    with pytest.raises(ServiceError, match="needs an OpenAI-compatible endpoint"):
        make_llm_baseline(DATASET)


def test_protocol_constructor_uses_the_environment(monkeypatch):
    from hibridge.baselines.llm_baseline import make_llm_baseline_for

    with FakeLLMServer(default="INDIVIDUAL | Answer") as server:
        monkeypatch.setenv("HIBRIDGE_LLM_BASE_URL", server.url)
        monkeypatch.setenv("HIBRIDGE_LLM_MODEL", "env-model")
        model = make_llm_baseline_for(DATASET, seed=2, params={"top_k": 1, "context": "mall"})
        c, t, y = robot_points(("d1",))
        model.fit(np.zeros((len(y), 158), np.float32), y, keys=(np.array(c), np.array(t)))
        p = model.predict_proba(np.zeros((1, 158), np.float32), keys=(np.array(["d2"]),
                                                                     np.array([3])))
        assert server.requests[0].json["model"] == "env-model"
    assert model.seed == 2 and model.context_text == CONTEXTS["mall"]
    assert p[0].argmax() == JOINT_INDEX["Answer|INDIVIDUAL"]


def test_save_load_round_trip(tmp_path):
    model = fitted(ScriptedLLM(), context="mall", seed=4)
    model.save(tmp_path / "llm")
    back = LLMBaseline.load(tmp_path / "llm", client=ScriptedLLM(), dataset=DATASET)
    assert back.examples_ == model.examples_
    assert back.params == model.params and back.context_text == CONTEXTS["mall"]
    assert back.messages("d2", 7) == model.messages("d2", 7)


# -- end to end through the HTTP client ---------------------------------------------------

def test_end_to_end_against_local_server():
    def reply(request):
        avoid = request["messages"][1]["content"].split(H_AVOID)[1]
        return "INDIVIDUAL | Answer" if "None." in avoid else "The group. Question!"

    with FakeLLMServer(default=reply) as server:
        client = LLMClient(LLMConfig(server.url, model="gpt-test", api_key="k"))
        model = make_llm_baseline(DATASET, client=client, params={"top_k": 3, "max_failures": 1})
        c, t, y = robot_points(("d1",))
        model.fit(None, y, keys=(c, t))
        proba = model.predict_proba(None, keys=(["d2", "d2"], [8, 10]))
        assert proba.shape == (2, 10)
        np.testing.assert_allclose(proba.sum(axis=1), 1.0)
        assert model.rankings_ == [["Answer|INDIVIDUAL", "Question|ALL"]] * 2
        body = server.requests[0].json
        assert (body["model"], body["temperature"], body["top_p"], body["max_tokens"]) == (
            "gpt-test", 1.0, 1.0, 40)
        assert [m["role"] for m in body["messages"]] == ["system", "user"]
        # per point: 2 good answers, 1 repeat re-asked once, then give up = 4 requests
        assert len(server.requests) == 8 and model.n_repeats_ == 4


# -- real data (SPRING hospital) ----------------------------------------------------------

def test_real_spring_prompts_and_rankings(datasets_dir):
    from hibridge.baselines.llm_prompt import render_turn
    from hibridge.data.importers.spring import import_spring
    from hibridge.features import decision_points

    root = datasets_dir / "spring-hospital"
    ds = import_spring(root / "dialogues", root / "dialogue_acts.csv")
    dp = decision_points(ds)
    labelled = np.flatnonzero(dp.behaviour_mask)
    train, test = labelled[:150], labelled[150:170]
    options = ["INDIVIDUAL | Answer", "ALL | Statement", "INDIVIDUAL | Acknowledgement",
               "ALL | Question", "INDIVIDUAL | Follow-up"]

    def reply(request):
        avoid = request["messages"][1]["content"].split(H_AVOID)[1]
        return next(o for o in options if f"- {o}" not in avoid)

    with FakeLLMServer(default=reply) as server:
        client = LLMClient(LLMConfig(server.url, model="m"))
        model = LLMBaseline(client, ds).fit(
            None, dp.behaviour[train], keys=dp.subset(train))
        proba = model.predict_proba(None, keys=dp.subset(test))
    assert proba.shape == (20, 10)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert model.rankings_ == [[parse_reply(o) for o in options]] * 20
    assert model.n_queries_ == 100 and model.n_invalid_ == 0
    assert model.context_text == CONTEXTS["clinic"]
    for i in test[:5]:   # the prompt shows the 5 real turns before the point, as roles
        cid, t = dp.conversation_id[i], int(dp.after_turn[i])
        conv = ds.by_id(cid)
        user = model.messages(cid, t)[1]["content"]
        shown = user.split(H_HISTORY)[1].split(H_AVOID)[0].strip().splitlines()[2:]
        assert shown == [render_turn(conv, turn) for turn in conv.turns[max(0, t - 5):t]]
        assert all(line.startswith(("Robot ->", "Person 1 ->", "Person 2 ->")) for line in shown)
