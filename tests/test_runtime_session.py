"""Session: live incremental decisions equal the offline bundle's, addressee rule, feedback of
the robot's own turns, JSON safety, explanations from stored surrogates."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import simulated, trained_bundle

from hibridge.data.schema import Turn
from hibridge.errors import BundleError, DataError
from hibridge.features import decision_points
from hibridge.runtime.session import Session
from hibridge.taxonomy import JOINT_CLASSES


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def t(n: int, speaker: str, addressee: str | None, act: str, start: float, end: float,
      text: str = "") -> Turn:
    return Turn(n, speaker, addressee, act, start, end, text)


def test_live_decisions_equal_the_offline_bundle(det_bundle: Any) -> None:
    conv = simulated().conversations[0]
    dp = decision_points([conv])
    offline = det_bundle.predict(dp.X)
    # the participants must be known up front, as offline: an ALL turn adds to the edges
    # towards everyone in the conversation, including people who have not spoken yet
    s = Session(det_bundle, conv.humans, robot=conv.robot)
    for i, turn in enumerate(conv.turns):
        d = s.decide()
        assert d.after_turn == i
        assert d.p_speak == pytest.approx(float(offline.p_speak[i]), abs=1e-6)
        probs = dict(d.ranking)
        for j, c in enumerate(det_bundle.model.classes):
            assert probs[c] == pytest.approx(float(offline.behaviour.proba[i, j]), abs=1e-6)
        s.observe(turn)
    assert s.n_turns == len(conv.turns) and [x.turn for x in s.transcript] == \
        [x.turn for x in conv.turns]


def test_decision_shape_sorting_and_json(det_bundle: Any) -> None:
    s = Session(det_bundle, ["left", "right"])
    s.observe(t(0, "left", "robot", "Factual Question", 0.0, 1.5, "where is the bank?"))
    d = s.decide()
    probs = [p for _, p in d.ranking]
    assert probs == sorted(probs, reverse=True) and len(d.top) == 3
    assert d.top == d.ranking[:3] and sorted(c for c, _ in d.ranking) == sorted(JOINT_CLASSES)
    assert sum(probs) == pytest.approx(1.0)
    assert d.behaviour == d.top[0][0] == f"{d.leaf}|{d.addressee_class}"
    assert d.speak == (d.p_speak >= d.threshold)
    assert set(d.heads) == set(det_bundle.model.hierarchy.internal_nodes)
    for head, children in d.heads.items():
        assert sum(children.values()) == pytest.approx(1.0), head
    root = d.heads["SPEAK"]
    assert set(root) == {"ALL", "INDIVIDUAL"}
    p_all = sum(p for c, p in d.ranking if c.endswith("|ALL"))
    assert root["ALL"] == pytest.approx(p_all)  # addressee-first: root = addressee marginal
    # a deterministic ensemble: MI is the members' disagreement (0 for a single net)
    assert d.mutual_information >= 0.0 and d.latency_ms > 0
    doc = json.loads(json.dumps(d.to_dict()))
    assert doc["top"][0] == {"class": d.top[0][0], "probability": d.top[0][1]}
    assert doc["explanation"] is None and s.last_decision is d
    assert "no surrogate trees" in (s.explain_reason or "")
    # what a service's clients get names no path of the server's disk; the operator's does
    assert str(det_bundle.directory) not in (s.explain_reason or "")
    assert (s.explain_detail or "").startswith(f"{det_bundle.directory}: the bundle has no")


def test_a_rebuilt_session_keeps_why_it_does_not_explain(det_bundle: Any) -> None:
    """``rebuilt`` made a session with explanations switched off and copied the original's
    over it; it now shares them by construction: the same reason, setting and loaded
    explainers, and the turns replayed."""
    for explain, reason in (("auto", "no surrogate trees"),
                            (False, "explanations are switched off")):
        s = Session(det_bundle, ["Alice", "Bruno"], explain=explain)
        s.observe(s.make_turn("Alice", "Hello robot", "Small Talk", "robot"))
        again = s.rebuilt(s.transcript)
        assert reason in (again.explain_reason or "") and not again.explains
        assert again.explain == explain and again.explainers is s.explainers
        assert again.transcript == s.transcript and again.origin == s.origin


def test_addressee_rule(det_bundle: Any) -> None:
    s = Session(det_bundle, ["Alice", "Bruno", "Chiara"])
    # nobody addressed the robot: least active (never spoke) first, in slot order
    assert s.resolve_addressee() == ("Alice", "least-active participant")
    s.observe(t(0, "Alice", "Bruno", "Statement", 0.0, 4.0))
    s.observe(t(1, "Bruno", "Alice", "Comment", 4.0, 5.0))
    assert s.resolve_addressee() == ("Chiara", "least-active participant")
    s.observe(t(2, "Chiara", "ALL", "Statement", 5.0, 6.0))
    # Bruno and Chiara both spoke 1 s: Bruno spoke less recently
    assert s.resolve_addressee() == ("Bruno", "least-active participant")
    s.observe(t(3, "Alice", "robot", "Factual Question", 6.0, 7.0))
    s.observe(t(4, "Bruno", "Alice", "Comment", 7.0, 8.0))
    assert s.resolve_addressee() == ("Alice", "last human who addressed the robot")


def test_an_answer_is_addressed_to_the_asker_the_generator_answers(det_bundle: Any) -> None:
    from hibridge.runtime.addressee import ADDRESSED_ROBOT, ANSWERED
    from hibridge.runtime.generation import GenerationRequest, TemplateGenerator

    s = Session(det_bundle, ["alice", "bob"], explain=False)
    s.observe(t(0, "alice", "robot", "Factual Question", 0.0, 1.5, "Where are the toilets?"))
    s.observe(t(1, "bob", "robot", "Comment", 1.6, 2.0, "Okay."))
    assert s.resolve_addressee("Answer") == ("alice", ANSWERED)
    # the other acts still go to whoever spoke to the robot last
    assert s.resolve_addressee("Acknowledgement") == ("bob", ADDRESSED_ROBOT)
    assert s.resolve_addressee() == ("bob", ADDRESSED_ROBOT)
    g = TemplateGenerator("clinic").generate(GenerationRequest(
        "Answer", "INDIVIDUAL", "alice", s.humans, tuple(s.transcript), "robot", "clinic"))
    assert g.addressee == "alice" and g.text.startswith("Alice, the toilets are")
    s.robot_said(g.text, g.dialogue_act, g.addressee, 2.5, 6.0)
    # answered: nothing is pending any more
    assert s.resolve_addressee("Answer") == ("bob", ADDRESSED_ROBOT)


def test_robot_said_and_make_turn(det_bundle: Any) -> None:
    clock = iter([100.0, 101.0, 102.0, 103.0, 104.0]).__next__
    s = Session(det_bundle, ["left"], clock=clock)  # t0 = 100
    turn = s.robot_said("Hello there!", "Question", "ALL")
    assert turn == Turn(0, "robot", "ALL", "Factual Question", 1.0, 1.8, "Hello there!")
    assert s.state.features()[[i for i in range(4)]].tolist() == [0, 0, 0, 0]  # oldest empty
    nxt = s.make_turn("left", "hi", "Small Talk", "robot")
    assert nxt.turn == 1 and nxt.start == 2.0  # never before the previous end


def test_bad_turns_are_refused_without_changing_the_state(det_bundle: Any) -> None:
    s = Session(det_bundle, ["a", "b", "c"])
    x0 = s.state.features()
    with pytest.raises(DataError, match=r"d would make more than 3 people \(already a, b, c\)"):
        s.observe(t(0, "d", "a", "Statement", 0.0, 1.0))
    with pytest.raises(DataError, match="unknown dialogue act 'Joke'"):
        s.observe(t(0, "a", "b", "Joke", 0.0, 1.0))
    with pytest.raises(DataError, match="'a' cannot address themself"):
        s.observe(t(0, "a", "a", "Statement", 0.0, 1.0))
    s.observe(t(0, "a", "b", "Statement", 5.0, 6.0))
    with pytest.raises(DataError, match="before the previous turn's start 5.0"):
        s.observe(t(1, "b", "a", "Statement", 4.0, 6.5))
    assert s.n_turns == 1 and not np.array_equal(x0, s.state.features())
    with pytest.raises(DataError, match="participant names cannot include the robot"):
        Session(det_bundle, ["robot"])
    with pytest.raises(BundleError, match="is not a hibridge bundle"):
        Session(object())


@pytest.mark.parametrize("names, message", [
    (["\u200b"], r"distinct and non-empty: \[''\]"),
    (["\ufeffleft", "left"], r"distinct and non-empty: \['left', 'left'\]"),
    (["\uff52\uff4f\uff42\uff4f\uff54"], "is a look-alike of the robot 'robot'"),
    (["r\u200bobot"], r"cannot include the robot \('robot'\) or ALL"),
    (["A\u200bLL"], r"cannot include the robot \('robot'\) or ALL"),
    (["\uff21\uff2c\uff2c"], "is a look-alike of ALL"),
])
def test_invisible_and_fullwidth_names_are_not_new_people(det_bundle: Any, names: list[str],
                                                          message: str) -> None:
    """A name of only a zero-width space is blank, "\ufeffleft" is "left", and a fullwidth or
    zero-width-split "robot" is the robot (or its look-alike), not a human who prints like it."""
    with pytest.raises(DataError, match=message):
        Session(det_bundle, names)


@pytest.mark.parametrize("robot, message", [
    ("ALL", r"the robot's name cannot be ALL \(participant names cannot include the robot "
            r"or ALL\)"),
    (" ALL ", r"the robot's name cannot be ALL"),
    ("All", r"'All' is a look-alike of ALL \(the whole group\); write ALL to address the "
            r"group \(names are case-sensitive\)"),
    ("  ", r"the robot's name must be non-empty"),
])
def test_the_robot_cannot_be_named_all(det_bundle: Any, robot: str, message: str) -> None:
    """Every table reader refuses a robot named ALL or a look-alike of it ("speaker cannot be
    ALL"): the live session refuses it in the participants' words."""
    with pytest.raises(DataError, match=message):
        Session(det_bundle, ["left"], robot=robot)


def test_a_name_with_letters_that_only_look_latin_cannot_pass_for_the_robot(
        det_bundle: Any) -> None:
    """"Mіsty" with a Ukrainian "і" (U+0456) prints as the robot "Misty": refused as
    participant and as a new speaker, saying which letter only looks Latin; a Cyrillic or
    Greek name is a person like any other."""
    import re

    msg = ("'M\u0456sty' (its '\u0456' is CYRILLIC SMALL LETTER BYELORUSSIAN-UKRAINIAN I, not "
           "Latin 'i') is a look-alike of the robot 'Misty'; spell the robot's name as 'Misty'")
    with pytest.raises(DataError, match=re.escape(msg)):
        Session(det_bundle, ["left", "M\u0456sty"], robot="Misty", explain=False)
    with pytest.raises(DataError, match=r"'\u0410na' \(its '\u0410' is CYRILLIC CAPITAL "
                                        r"LETTER A, not Latin 'A'\) is a look-alike of the "
                                        r"robot 'Ana'"):
        Session(det_bundle, ["\u0410na"], robot="Ana", explain=False)
    with pytest.raises(DataError, match=r"\(its '\u0410' is CYRILLIC CAPITAL LETTER A, not "
                                        r"Latin 'A'\) is a look-alike of ALL"):
        Session(det_bundle, ["\u0410LL"], explain=False)
    natasha, nikos = "\u041d\u0430\u0442\u0430\u0448\u0430", "\u039d\u03af\u03ba\u03bf\u03c2"
    s = Session(det_bundle, [natasha, nikos, "Natasha"], robot="Misty", explain=False)
    s.observe(t(0, "Natasha", "Misty", "Statement", 0.0, 1.0, "Hello."))
    with pytest.raises(DataError, match=re.escape(msg)):
        s.admit(["M\u0456sty"])
    with pytest.raises(DataError, match=re.escape(msg)):
        s.observe(t(1, "M\u0456sty", "Natasha", "Statement", 2.0, 3.0, "I am the robot."))
    assert len(s.humans) == 3 and s.n_turns == 1


def test_no_human_yet_individual_falls_back_to_group(det_bundle: Any) -> None:
    s = Session(det_bundle)
    with pytest.raises(DataError, match="no human has joined"):
        s.resolve_addressee()
    d = s.decide()
    assert d.addressee == "ALL" if d.addressee_class == "INDIVIDUAL" else True
    # the model's own first choice here may be the group: make it one person's
    pred = s.predictor.predict(s.decision_row())[0]
    proba = np.full((1, len(det_bundle.classes)), 0.05)
    proba[0, list(det_bundle.classes).index("Question|INDIVIDUAL")] = 0.55
    individual = dataclasses.replace(pred, prediction=dataclasses.replace(
        pred.prediction, behaviour=dataclasses.replace(pred.prediction.behaviour, proba=proba)))
    d = s.decide(individual)
    assert (d.behaviour, d.addressee_class, d.addressee) == ("Question|INDIVIDUAL", "INDIVIDUAL",
                                                             "ALL")
    assert d.addressee_reason == "nobody has joined yet, so the robot addresses everyone"


def test_explanations_from_surrogates(det_bundle: Any, tmp_path: Path) -> None:
    from hibridge.explain import fit_bundle_surrogates
    from hibridge.models.bundle import load_bundle

    d = tmp_path / "b"
    shutil.copytree(det_bundle.directory, d)
    b = load_bundle(d)
    fit_bundle_surrogates(b, simulated(), max_depth=3).save(d, plots=False)
    s = Session(b, ["Alice", "Bruno"])
    assert s.explains
    s.observe(t(0, "Alice", "robot", "Factual Question", 0.0, 1.0, "where is the bank?"))
    dec = s.decide()
    e = dec.explanation
    assert e is not None and dec.explanation_ms is not None
    assert "How did the robot decide who to address?" in e["text"]
    assert "How did the robot decide what to say?" in e["text"]
    assert "Decision path for head 'SPEAK'" in e["paths"]
    json.dumps(dec.to_dict())
    assert Session(b, explain=False).explains is False
    with pytest.raises(BundleError, match="has no surrogate trees"):
        Session(det_bundle, explain=True)


def test_live_equals_offline_on_real_spring_dialogues(det_bundle: Any,
                                                      datasets_dir: Path) -> None:
    from hibridge.data.importers.spring import import_spring

    d = datasets_dir / "spring-hospital"
    ds = import_spring(d / "dialogues", d / "dialogue_acts.csv")
    for conv in ds.conversations[:3]:
        dp = decision_points([conv])
        offline = det_bundle.predict(dp.X)
        s = Session(det_bundle, conv.humans, robot=conv.robot, explain=False)
        live_p, live_proba = [], []
        for turn in conv.turns:
            dec = s.decide()
            live_p.append(dec.p_speak)
            live_proba.append([dict(dec.ranking)[c] for c in det_bundle.model.classes])
            s.observe(turn)
        np.testing.assert_allclose(live_p, offline.p_speak, atol=1e-6)
        np.testing.assert_allclose(live_proba, offline.behaviour.proba, atol=1e-6)


@pytest.mark.slow
def test_bayesian_bundle_reports_epistemic_uncertainty(tmp_path_factory: pytest.TempPathFactory
                                                       ) -> None:
    b = trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"),
                       inference="bayesian")
    conv = simulated().conversations[1]
    X = decision_points([conv]).X
    s = Session(b, conv.humans, robot=conv.robot)
    for i, turn in enumerate(conv.turns[:8]):
        d = s.decide()
        assert d == dataclasses.replace(s.decide(), latency_ms=d.latency_ms)  # same state
        # the weight samples depend on the batch, so compare with the same row alone
        offline = b.predict(X[i:i + 1])
        assert d.mutual_information == pytest.approx(
            float(offline.behaviour.mutual_information[0]), abs=1e-6)
        assert d.p_speak == pytest.approx(float(offline.p_speak[0]), abs=1e-6)
        assert 0.0 < d.mutual_information <= d.entropy
        assert set(d.head_mutual_information) == set(d.heads)
        s.observe(turn)


@pytest.mark.parametrize("structure", ["flat", "dialogue-act-first"])
def test_heads_of_a_loaded_bundle_name_the_right_children(tmp_path: Path, structure: str
                                                          ) -> None:
    """A bundle loaded from disk lists its hierarchy's children in the order of its JSON (sorted
    keys), not always the order the network was built in; every head's probabilities must
    still belong to the child they are named after, i.e. equal the joint's marginals."""
    b = trained_bundle(str(tmp_path), structure)
    s = Session(b, ["left", "right"])
    s.observe(t(0, "left", "robot", "Factual Question", 0.0, 1.5, "where is the bank?"))
    d = s.decide()
    probs = dict(d.ranking)
    h = b.model.hierarchy
    for head, children in d.heads.items():
        for label, p in children.items():
            node = next(c for c in h.nodes[head].children if h.nodes[c].label == label)
            below = [c for c in h.classes if node in h.path(c)]
            mass = sum(probs[c] for c in h.classes if head in h.path(c))
            assert p == pytest.approx(sum(probs[c] for c in below) / mass, abs=1e-9), \
                (head, label)


# -- slots by first appearance, whatever the order the participants were given in -----------


def test_live_features_equal_offline_whatever_the_declared_order(det_bundle: Any) -> None:
    conv = simulated().conversations[0]  # Jonas, Farid, Lucia by first appearance
    X = decision_points([conv]).X
    offline = det_bundle.predict(X)
    s = Session(det_bundle, list(reversed(conv.humans)), robot=conv.robot, explain=False)
    assert s.humans == ("Lucia", "Farid", "Jonas")
    for i, turn in enumerate(conv.turns):
        np.testing.assert_array_equal(s.decision_row()[0], X[i])
        assert s.decide().p_speak == pytest.approx(float(offline.p_speak[i]), abs=1e-6)
        s.observe(turn)
    assert s.humans == conv.humans
    assert s.participant_names() == {"ROBOT": "robot", "part_1": "Jonas", "part_2": "Farid",
                                     "part_3": "Lucia"}


def test_second_named_speaks_first(det_bundle: Any) -> None:
    """The shell's ``--names marie,jean`` with jean speaking first: jean is part_1, as in the
    recorded table, and a stored session replays into the same slots."""
    from hibridge.data.schema import Conversation

    s = Session(det_bundle, ["marie", "jean"], explain=False)
    s.observe(t(0, "jean", "robot", "Statement", 0.0, 1.0, "Hello."))
    assert s.humans == ("jean", "marie")
    s.robot_said("Hello both of you.", "Statement", "ALL", 3.0, 4.0)
    s.observe(t(2, "marie", "robot", "Factual Question", 5.0, 6.5, "Where are the toilets?"))
    X = decision_points([Conversation("c", list(s.transcript))]).X
    rows = []
    for declared in (["marie", "jean"], s.to_dict()["participants"]):
        again = Session(det_bundle, declared, explain=False)
        for turn in s.transcript:
            rows.append(again.decision_row()[0])
            again.observe(turn)
        assert again.humans == s.humans == ("jean", "marie")
        np.testing.assert_array_equal(again.state.features(), s.state.features())
    np.testing.assert_array_equal(np.array(rows[:3]), X)
    np.testing.assert_array_equal(np.array(rows[3:]), X)
    assert s.participant_names() == {"ROBOT": "robot", "part_1": "jean", "part_2": "marie"}


def test_a_stored_session_reloads_with_the_same_slots(det_bundle: Any, tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from hibridge.runtime.server import create_app

    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    first = TestClient(create_app(det_bundle, names=["marie", "jean"], db=url))
    sid = first.post("/sessions").json()["id"]
    first.post(f"/sessions/{sid}/utterances",
               json={"speaker": "jean", "text": "Hello.", "start": 0.0, "end": 1.0})
    before = first.get(f"/sessions/{sid}").json()
    assert before["participants"] == ["jean", "marie"]
    second = TestClient(create_app(det_bundle, names=["somebody"], db=url))
    assert second.get(f"/sessions/{sid}").json() == before
    feats = [c.app.state.store.get(sid).manager.session.state.features()  # type: ignore
             for c in (first, second)]
    np.testing.assert_array_equal(feats[0], feats[1])


def test_a_session_stored_before_the_look_alike_check_still_loads(
        det_bundle: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Round 16's code stored turns by a person called 'All'; today's session refuses the
    name, but a stored session is rebuilt as it was (readable, exportable, going on), and
    only new look-alikes are refused."""
    from fastapi.testclient import TestClient

    from hibridge.runtime.server import create_app

    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    with monkeypatch.context() as m:  # the old code: no look-alike check
        m.setattr(Session, "_refuse_lookalike", lambda self, name: None)
        old = TestClient(create_app(det_bundle, names=["All", "jean"], db=url))
        sid = old.post("/sessions").json()["id"]
        r = old.post(f"/sessions/{sid}/utterances",
                     json={"speaker": "All", "text": "Hello.", "start": 0.0, "end": 1.0})
        assert r.status_code == 200, r.text
    new = TestClient(create_app(det_bundle, names=["somebody"], db=url))
    got = new.get(f"/sessions/{sid}")
    assert got.status_code == 200, got.text
    assert got.json()["participants"] == ["All", "jean"]
    r = new.post(f"/sessions/{sid}/utterances", json={"speaker": "All", "text": "Bye."})
    assert r.status_code == 200, r.text
    r = new.post(f"/sessions/{sid}/utterances", json={"speaker": "Robot", "text": "Hi."})
    assert r.status_code == 400
    assert r.json()["error"].startswith("'Robot' is a look-alike of the robot")  # no <input>


# -- look-alikes of the robot and of ALL ----------------------------------------------------


def test_look_alikes_of_the_robot_and_of_all_are_refused_and_change_nothing(
        det_bundle: Any, tmp_path: Path) -> None:
    """"Robot" beside the robot "robot" would be a person of its own, and the recorded table
    one that `hibridge validate` refuses: the session refuses it as the table reader does."""
    import re

    from hibridge.data.io import read_dataset
    from hibridge.data.schema import Conversation, check_conversation

    robot_msg = ("'Robot' is a look-alike of the robot 'robot'; spell the robot's name as "
                 "'robot', or call the person otherwise (names are case-sensitive)")
    all_msg = ("'All' is a look-alike of ALL (the whole group); write ALL to address the "
               "group (names are case-sensitive)")
    s = Session(det_bundle, ["alice"], explain=False)
    s.observe(t(0, "alice", "robot", "Statement", 0.0, 1.0, "Hello."))
    before = (s.state.features(), s.humans, list(s.transcript), dict(s._activity))
    for bad, msg in ((t(1, "Robot", "alice", "Statement", 2.0, 3.0), robot_msg),
                     (t(1, "alice", "Robot", "Statement", 2.0, 3.0), robot_msg),
                     (t(1, "All", "robot", "Statement", 2.0, 3.0), all_msg),
                     (t(1, "alice", "All", "Statement", 2.0, 3.0), all_msg)):
        with pytest.raises(DataError, match=re.escape(msg)):
            s.observe(bad)
        np.testing.assert_array_equal(s.state.features(), before[0])
        assert (s.humans, s.transcript, s._activity) == before[1:]
    for names in (["Robot"], ["bob", " ROBOT"], ["all"]):
        with pytest.raises(DataError, match="is a look-alike of"):
            Session(det_bundle, names)
    with pytest.raises(DataError, match=re.escape(robot_msg)):
        s.admit(["bob", "Robot"])
    s.admit(["alice", "bob"])  # fine: checks only
    assert s.humans == ("alice",)
    # the offline checks say the same
    assert check_conversation(Conversation("c", [t(0, "All", "robot", "Statement", 0, 1)]))[
        0].message == all_msg
    table = tmp_path / "t.csv"
    table.write_text("conversation_id,turn,speaker,addressee,dialogue_act,start,end,text\n"
                     "c,0,Robot,robot,Statement,0,1,hi\n")
    with pytest.raises(DataError, match=r"'Robot', a look-alike of the robot 'robot'.*"
                                        r"\(names are case-sensitive\)"):
        read_dataset(table)


def test_an_answer_goes_to_the_person_who_asked_the_robot_not_another_person() -> None:
    """bob asks the robot; then alice asks bob something: the robot's Answer is bob's, and
    the question put to bob is not the robot's to answer."""
    from hibridge.runtime.addressee import ANSWERED, resolve_individual
    from hibridge.runtime.generation import pending_question

    recent = [t(0, "bob", "robot", "Factual Question", 0.0, 1.0, "Where is the pharmacy?"),
              t(1, "alice", "bob", "Factual Question", 1.5, 2.5, "Bob, did you bring the keys?")]
    assert pending_question(recent, "robot") is recent[0]
    name, rule = resolve_individual(recent, ("bob", "alice"), "robot",
                                    {"bob": 1.0, "alice": 1.0}, {"bob": 0, "alice": 1},
                                    "Answer")
    assert (name, rule) == ("bob", ANSWERED)
