"""DialogueManager: the perception -> decision -> generation -> robot loop, live timing, and
thread safety."""

from __future__ import annotations

import dataclasses
import json
import re
import threading
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import FakeChat, trained_bundle, with_threshold

from hibridge.errors import DataError
from hibridge.runtime.generation import LLMGenerator, TemplateGenerator
from hibridge.runtime.manager import DialogueManager
from hibridge.runtime.perception import LLMPerception
from hibridge.runtime.robots import RecordingRobot
from hibridge.runtime.session import Session
from hibridge.taxonomy import FINE_TO_LEAF


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def manager(bundle: Any, names: tuple[str, ...] = ("left", "right"), **kw: Any) -> \
        DialogueManager:
    return DialogueManager(Session(bundle, list(names)), robot=RecordingRobot(),
                           generator=TemplateGenerator("mall"), scenario="mall", **kw)


def test_speaking_turn_drives_light_gaze_gesture_and_speech(det_bundle: Any) -> None:
    m = manager(with_threshold(det_bundle, 0.0))
    out = m.handle_utterance("left", "Where is the pharmacy?", 0.0, 1.5)
    assert out.human is not None and out.human.dialogue_act == "Factual Question"
    assert out.human.addressee == "robot"
    d, r = out.decision, out.robot
    assert d is not None and d.speak and r is not None
    gaze = "GROUP" if d.addressee_class == "ALL" else d.addressee
    kinds = [(c.kind, c.args.get("state") or c.args.get("target") or c.args.get("act"))
             for c in m.robot.commands]
    assert kinds == [("light", "listening"), ("light", "speaking"), ("look_at", gaze),
                     ("gesture", d.leaf), ("say", d.leaf), ("light", "listening")]
    assert m.robot.commands[4].args["text"] == r.turn.text
    assert r.turn.speaker == "robot" and r.turn.addressee == d.addressee == (
        "ALL" if d.addressee_class == "ALL" else "left")  # left addressed the robot
    assert FINE_TO_LEAF[r.turn.dialogue_act] == d.leaf
    assert r.turn.start == 3.5  # after the 2 s end-of-turn silence
    assert [t.speaker for t in m.session.transcript] == ["left", "robot"]
    assert m.turn_taking.state == "robot_floor"
    doc = json.loads(json.dumps(out.to_dict()))
    assert doc["robot"]["gaze"] == gaze and doc["human"]["perception"]["source"] == "rules"


def test_silent_decision_does_nothing(det_bundle: Any) -> None:
    m = manager(with_threshold(det_bundle, 1.01))
    out = m.handle_utterance("right", "Okay.")
    assert out.decision is not None and not out.decision.speak and out.robot is None
    assert [c.kind for c in m.robot.commands] == ["light"]
    assert len(m.session.transcript) == 1


def test_live_mode_uses_the_silence_windows(det_bundle: Any) -> None:
    m = manager(with_threshold(det_bundle, 0.0))
    seen: list[Any] = []
    unsubscribe = m.subscribe(seen.append)
    assert m.hear("left", "hello", 0.0, 1.0) == []
    assert m.tick(2.9) == []
    (o1,) = m.tick(3.0)
    assert o1.human is not None and o1.human.text == "hello" and o1.robot is not None
    assert o1.robot.turn.start == 3.0
    end = o1.robot.turn.end
    assert m.tick(end + 2.9) == []
    (o2,) = m.tick(end + 3.0)  # nobody took the floor: the robot decides again
    assert o2.human is None and o2.decision is not None and o2.decision.after_turn == 2
    # a quick speaker change: the first turn is observed without a decision
    t0 = o2.robot.turn.end + 0.5 if o2.robot else end + 3.5
    m.hear("left", "shall we go?", t0, t0 + 1.0)
    (o3,) = m.hear("right", "yes", t0 + 1.2, t0 + 1.6)
    assert o3.decision is None and o3.human is not None and o3.human.speaker == "left"
    assert seen == [o1, o2, o3]
    unsubscribe()
    m.tick(t0 + 10.0)
    assert len(seen) == 3 and len(m.outcomes) == 4


def test_a_live_utterance_after_the_floor_window_is_kept_and_observed(det_bundle: Any
                                                                     ) -> None:
    """No tick came in the robot's floor window; the next utterance reveals that the floor
    opened (the robot decides and speaks at the window's end), and the utterance itself is
    the human's next turn: kept open, then observed and decided when its silence ends."""
    m = manager(with_threshold(det_bundle, 0.0))
    m.hear("left", "Where is the pharmacy?", 0.0, 1.0)
    (o1,) = m.tick(3.0)
    assert o1.robot is not None
    window = o1.robot.turn.end + 3.0
    (o2,) = m.hear("right", "and the cafe?", window + 5.0, window + 6.0)
    assert o2.human is None and o2.robot is not None and o2.robot.turn.start == window
    assert m.turn_taking.pending is not None and m.turn_taking.state == "human_turn"
    assert m.tick(window + 7.9) == []
    (o3,) = m.tick(window + 8.0)
    assert o3.human is not None and o3.human.speaker == "right"
    assert o3.human.text == "and the cafe?" and o3.decision is not None
    assert o3.decision.after_turn == 4 and o3.robot is not None
    said = [(t.speaker, t.text) for t in m.session.transcript]
    assert said[3] == ("right", "and the cafe?") and len(said) == 5
    starts = [t.start for t in m.session.transcript]
    assert starts == sorted(starts)


def test_an_utterance_after_a_silence_is_kept_when_the_robot_answers_the_turn_before(
        det_bundle: Any) -> None:
    m = manager(with_threshold(det_bundle, 0.0))
    m.hear("left", "Where is the pharmacy?", 0.0, 1.0)
    (o1,) = m.hear("left", "hello?", 10.0, 11.0)  # 9 s later, and no tick in between
    assert o1.human is not None and o1.human.text == "Where is the pharmacy?"
    assert o1.robot is not None and o1.robot.turn.start == 3.0
    (o2,) = m.tick(13.0)
    assert o2.human is not None and o2.human.text == "hello?" and o2.decision is not None
    assert [t.text for t in m.session.transcript if t.speaker == "left"] == [
        "Where is the pharmacy?", "hello?"]
    # exactly at the end of the silence: the robot starts with it and cuts it off, but the
    # utterance is observed (before the robot's turn), not dropped
    m2 = manager(with_threshold(det_bundle, 0.0))
    m2.hear("left", "Where is the pharmacy?", 0.0, 1.0)
    cut, o = m2.hear("right", "hm", 3.0, 3.5)
    assert cut.human is not None and cut.human.text == "hm" and cut.decision is None
    assert o.robot is not None and o.robot.turn.start == 3.0
    assert [(t.speaker, t.text) for t in m2.session.transcript][:3] == [
        ("left", "Where is the pharmacy?"), ("right", "hm"), ("robot", o.robot.turn.text)]
    assert m2.turn_taking.pending is None


def test_a_complete_turn_after_a_heard_utterance_keeps_it(det_bundle: Any) -> None:
    never = with_threshold(det_bundle, 1.01)
    m = manager(never, ("Pat", "Com"))
    assert m.hear("Pat", "Where are the toilets?", 0.0, 1.5) == []
    out = m.handle_utterance("Com", "Thank you.", 2.0, 3.0)
    assert [(t.speaker, t.text) for t in m.session.transcript] == [
        ("Pat", "Where are the toilets?"), ("Com", "Thank you.")]
    first = m.outcomes[0]  # Com took the floor 0.5 s later: no decision in between
    assert first.human == m.session.transcript[0] and first.decision is None
    assert out.decision is not None and out.decision.after_turn == 2
    assert m.turn_taking.pending is None and len(m.outcomes) == 2
    # after a silence of 2 s the floor was free: the robot decided on the heard turn first
    m2 = manager(never, ("Pat", "Com"))
    m2.hear("Pat", "Hello.", 0.0, 1.0)
    m2.handle_utterance("Com", "Hi.", 5.0, 6.0)
    assert [o.decision.after_turn for o in m2.outcomes if o.decision] == [1, 2]
    # the same speaker less than 2 s later: one turn
    m3 = manager(never, ("Pat", "Com"))
    m3.hear("Pat", "Where are", 0.0, 1.0)
    m3.handle_utterance("Pat", "the toilets?", 1.5, 2.5)
    assert [(t.text, t.start, t.end) for t in m3.session.transcript] == [
        ("Where are the toilets?", 0.0, 2.5)]
    # a turn dated before the heard one is refused, and nothing changed
    m4 = manager(never, ("Pat", "Com"))
    m4.hear("Pat", "Hello.", 5.0, 6.0)
    with pytest.raises(DataError, match="before the heard utterance's start 5 s"):
        m4.handle_utterance("Com", "Hi.", 4.0, 4.5)
    assert m4.session.transcript == [] and m4.turn_taking.pending is not None


def test_a_stray_onset_in_the_robot_window_lets_the_robot_decide_again(det_bundle: Any
                                                                       ) -> None:
    from hibridge.runtime.turn_taking import ONSET_HOLD

    m = manager(with_threshold(det_bundle, 0.0))
    o1 = m.handle_utterance("left", "Where is the pharmacy?", 0.0, 1.5)
    assert o1.robot is not None
    end = o1.robot.turn.end
    assert m.speech_started("right", end + 1.0) == []   # a cough inside the 3 s window
    assert m.tick(end + 1.0 + ONSET_HOLD - 0.1) == []
    (o2,) = m.tick(end + 1.0 + ONSET_HOLD)
    assert o2.human is None and o2.decision is not None and o2.decision.after_turn == 2
    assert o2.robot is not None and o2.robot.turn.start == end + 1.0 + ONSET_HOLD


class _Always:
    """The bundle's behaviour model with all probability on one class."""

    def __init__(self, model: Any, behaviour: str):
        self._model, self._k = model, list(model.classes_).index(behaviour)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._model, name)

    def predict_uncertainty(self, X: Any) -> Any:
        p = self._model.predict_uncertainty(X)
        proba = np.zeros_like(p.proba)
        proba[:, self._k] = 1.0
        return dataclasses.replace(p, proba=proba)


def test_an_answer_goes_to_the_person_who_asked(det_bundle: Any) -> None:
    """alice asks, bob says "Okay." to the robot: the robot's answer is alice's, and it says
    it to her (not "Bob, the toilets are ...")."""
    from hibridge.runtime.addressee import ANSWERED

    b = with_threshold(det_bundle, 0.0)
    b = dataclasses.replace(b, model=_Always(b.model, "Answer|INDIVIDUAL"))
    m = DialogueManager(Session(b, ["alice", "bob"], explain=False), robot=RecordingRobot(),
                        generator=TemplateGenerator("clinic"), scenario="clinic")
    m.hear("alice", "Where are the toilets?", 0.0, 1.5)
    m.hear("bob", "Okay.", 1.6, 2.0)
    (out,) = m.tick(4.0)
    assert out.human is not None and out.human.speaker == "bob"
    assert out.human.addressee == "robot"
    assert out.decision is not None and out.robot is not None
    assert (out.decision.addressee, out.decision.addressee_reason) == ("alice", ANSWERED)
    assert out.robot.turn.addressee == "alice"
    assert out.robot.turn.text.startswith("Alice, the toilets are")
    assert m.robot.commands[2].args["target"] == "alice"  # the robot looks at her too


def test_llm_adapters_and_their_fallbacks_flow_through(det_bundle: Any) -> None:
    chat = FakeChat("Factual Question | robot", "ADDRESSEE: ALL\nUTTERANCE: Hello you two!",
                    "garbage", "garbage")
    m = DialogueManager(Session(with_threshold(det_bundle, 0.0), ["left", "right"]),
                        perception=LLMPerception(chat), generator=LLMGenerator(chat))
    out = m.handle_utterance("left", "hm, the bank?")
    assert out.perceived is not None and out.perceived.source == "llm"
    assert out.human is not None and out.human.dialogue_act == "Factual Question"
    assert out.robot is not None and out.decision is not None
    assert out.robot.turn.text == "Hello you two!" and out.robot.source == "llm"
    assert out.robot.turn.addressee == out.decision.addressee
    out2 = m.handle_utterance("right", "Okay.")
    assert out2.perceived is not None and out2.perceived.source == "rules"
    assert out2.robot is not None and out2.robot.source == "templates"
    assert "LLM generation failed" in (out2.robot.fallback_reason or "")


def test_bad_utterances(det_bundle: Any) -> None:
    m = manager(det_bundle)
    with pytest.raises(DataError, match="left: empty utterance"):
        m.handle_utterance("left", "   ")
    for blank in ("\u200b", " \ufeff\u2060 "):  # only format characters: nothing shows
        with pytest.raises(DataError, match="left: empty utterance"):
            m.handle_utterance("left", blank)
    with pytest.raises(DataError, match="an utterance needs a speaker name"):
        m.hear("\u200b", "hello", 0.0, 1.0)
    with pytest.raises(DataError, match="'robot' is the robot's name"):
        m.handle_utterance("robot", "hello")
    m3 = manager(det_bundle, ("a", "b", "c"))
    with pytest.raises(DataError, match="more than 3 people"):
        m3.handle_utterance("d", "hello")
    assert m3.session.transcript == []
    # a library caller's text that is not valid unicode (what surrogateescape makes of a
    # non-UTF-8 byte, or a lone surrogate) is refused on every way in, before anything
    # changes: it would break the table, the decisions file and the terminal later
    for call in (lambda: m.handle_utterance("left", "caf\udce9"),
                 lambda: m.hear("left", "caf\udce9", 0.0, 1.0),
                 lambda: m.speech_started("l\ud800", 0.0)):
        with pytest.raises(DataError, match=r": (the utterance: byte 0xe9 at character 4 is "
                                            r"not UTF-8|the speaker's name: lone surrogate "
                                            r"\\ud800 at character 2 is not valid unicode)$"):
            call()
    assert m.session.transcript == [] and m.turn_taking.pending is None


def test_control_characters_are_refused_on_every_way_in(det_bundle: Any) -> None:
    """A NUL prints as nothing: "le\\0ft" would be a person of their own who looks like
    "left". Tabs and line breaks stay allowed in a text; invisible format characters in a
    name are still dropped (one person, "left")."""
    m = manager(det_bundle)
    name = (r"the speaker's name has the control character U\+0000 at character 3; remove "
            r"it \(names must be printable\)$")
    text = (r"the utterance has the control character U\+001B at character 3; remove it \(of "
            r"the control characters only tabs and line breaks may be in a text\)$")
    for call, message in ((lambda: m.handle_utterance("le\0ft", "hi"), name),
                          (lambda: m.hear("le\0ft", "hi", 0.0, 1.0), name),
                          (lambda: m.speech_started("le\0ft", 0.0), name),
                          (lambda: m.handle_utterance("left", "hi\x1b[2J"), text),
                          (lambda: m.hear("left", "hi\x1b[2J", 0.0, 1.0), text)):
        with pytest.raises(DataError, match=message):
            call()
    assert m.session.transcript == [] and m.turn_taking.pending is None
    m.handle_utterance("le\u200bft", "one\ttwo\nthree\r")
    assert [(t.speaker, t.text) for t in m.session.transcript[:1]] == [
        ("left", "one\ttwo\nthree")]


def test_one_person_whatever_the_unicode_spelling_of_their_name(det_bundle: Any) -> None:
    """"Zoe" + U+0308 (as speech-to-text may send it) is "Zoë": one person, one slot, one
    spelling in the transcript, whether the name comes with the participants or a turn."""
    composed, decomposed = "Zo\u00eb", "Zoe\u0308"
    m = manager(det_bundle, (decomposed, "Max"))
    assert list(m.session.humans) == [composed, "Max"]
    m.handle_utterance(decomposed, "Hello robot!")
    m.hear(f" {decomposed} ", "And where is the bank?", 30.0, 31.5)
    assert {t.speaker for t in m.session.transcript} - {"robot"} == {composed}
    assert list(m.session.humans) == [composed, "Max"]


def test_a_look_alike_of_the_robot_is_refused_when_heard(det_bundle: Any) -> None:
    """Live input is refused when it comes, not when its turn ends (in another call)."""
    m = manager(det_bundle)
    for step in (lambda: m.hear("Robot", "hello", 0.0, 1.0),
                 lambda: m.speech_started("All", 0.0),
                 lambda: m.handle_utterance("Robot", "hello", 0.0, 1.0)):
        with pytest.raises(DataError, match="is a look-alike of"):
            step()
        assert m.turn_taking.pending is None and m.turn_taking.talking == {}
        assert m.session.transcript == [] and m.outcomes == []
    # a heard utterance of a third person and a complete turn of a fourth: refused first
    m3 = manager(det_bundle, ("a", "b"))
    m3.hear("c", "hello", 0.0, 1.0)
    with pytest.raises(DataError, match="more than 3 people"):
        m3.handle_utterance("d", "hi", 1.5, 2.0)
    with pytest.raises(DataError, match="more than 3 people"):
        m3.hear("d", "hi", 1.5, 2.0)
    assert m3.turn_taking.pending is not None and m3.session.transcript == []


def test_each_arrival_is_checked_once_and_not_again_when_its_turn_ends(
        det_bundle: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """One layer checks what comes in (text, speaker, time order), once per arrival: a heard
    utterance is checked when heard, not again when the silence closes its turn or when a
    complete turn closes it."""
    seen: list[str] = []
    check = DialogueManager._check_arrival

    def spy(self: DialogueManager, speaker: str, *args: Any, **kw: Any) -> str:
        seen.append(speaker)
        return check(self, speaker, *args, **kw)

    monkeypatch.setattr(DialogueManager, "_check_arrival", spy)
    m = manager(with_threshold(det_bundle, 1.01))
    m.hear("left", "Where is", 0.0, 1.0)
    m.tick(3.5)  # the silence closes left's turn: no second check
    assert seen == ["left"] and len(m.session.transcript) == 1
    m.speech_started("right", 4.0)
    m.hear("right", "Hello.", 4.0, 5.0)
    m.handle_utterance("left", "And the bank?", 5.5, 6.5)  # closes right's turn
    assert seen == ["left", "right", "right", "left"]
    assert [t.speaker for t in m.session.transcript] == ["left", "right", "left"]


def test_live_input_out_of_time_order_is_refused_when_it_comes(det_bundle: Any) -> None:
    """The time order of heard utterances and onsets is the manager's check (every way in,
    not only the server's): refused before anything changes."""
    m = manager(with_threshold(det_bundle, 1.01))
    m.handle_utterance("left", "Hello.", 10.0, 11.0)
    for step, msg in [(lambda: m.hear("right", "hi", 1.0, 2.0),
                       "the turn starts at 1 s, before the previous turn's start 10 s"),
                      (lambda: m.speech_started("right", 2.0),
                       "the voice onset is at 2 s, before the previous turn's start 10 s")]:
        with pytest.raises(DataError, match=msg):
            step()
    assert m.turn_taking.pending is None and m.turn_taking.talking == {}
    m.hear("right", "Where is the bank?", 20.0, 21.0)
    with pytest.raises(DataError, match="onset is at 15 s, before the heard utterance's "
                                        "start 20 s"):
        m.speech_started("left", 15.0)
    with pytest.raises(DataError, match="the turn starts at 16 s, before the heard"):
        m.hear("left", "me too", 16.0, 17.0)
    assert m.turn_taking.pending is not None and m.turn_taking.pending.text == \
        "Where is the bank?" and m.turn_taking.talking == {}
    assert len(m.session.transcript) == 1


def _state(m: DialogueManager) -> Any:
    tt = m.turn_taking
    return (list(m.session.transcript), list(m.outcomes), tt.pending, dict(tt.talking),
            tt.floor_until, m.session.state.features().tolist())


@pytest.mark.parametrize("call, message", [
    (lambda m: m.speech_started("right", float("inf")), "'t' must be"),
    (lambda m: m.speech_started("right", float("nan")), "'t' must be"),
    (lambda m: m.speech_started("right", -1.0), "'t' must be"),
    (lambda m: m.speech_started("right", "3"), "'t' must be"),
    (lambda m: m.tick(float("nan")), "'now' must be"),
    (lambda m: m.tick(-5), "'now' must be"),
    (lambda m: m.tick(float("inf")), "'now' must be"),
    (lambda m: m.tick(True), "'now' must be"),
    (lambda m: m.hear("left", "hi", 1.0, float("inf")), "'end' must be"),
    (lambda m: m.hear("left", "hi", float("nan"), 2.0), "'start' must be"),
    (lambda m: m.handle_utterance("left", "hi", 2e10), "'start' must be"),
    (lambda m: m.handle_utterance("left", "hi", 1.0, 2e10), "'end' must be"),
])
def test_times_are_checked_as_the_service_checks_them(det_bundle: Any, call: Any,
                                                      message: str) -> None:
    """A library caller's onset, tick or utterance time that is not a number of seconds in
    [0, 1e10] is refused in the words of the service's schema, before anything changes (an
    infinite onset held the floor for good: the robot never decided again)."""
    m = manager(with_threshold(det_bundle, 1.01))
    m.hear("left", "Where is the bank?", 0.5, 1.0)
    before = _state(m)
    with pytest.raises(DataError, match=f"{message} a number of seconds between 0 and "
                                        f"1e\\+10$"):
        call(m)
    assert _state(m) == before
    assert len(m.tick(3.0)) == 1  # and the session goes on: the silence closes left's turn


def test_a_session_at_the_largest_time_stays_usable(det_bundle: Any) -> None:
    """A turn at 1e10 s (accepted) made the robot's reply end past it, so every later turn,
    onset or tick was refused ("'start' must be ...", for a start nobody sent) for good. The
    reply and omitted times are placed at the limit; every stored time stays in range."""
    m = manager(with_threshold(det_bundle, 0.0))  # the robot always speaks
    out = m.handle_utterance("left", "Where is the bank?", 1e10, 1e10)
    assert out.robot is not None
    assert out.robot.turn.start == out.robot.turn.end == 1e10
    again = m.handle_utterance("right", "And the pharmacy?")  # no times: the session clock
    assert again.human is not None and again.human.start == again.human.end == 1e10
    assert all(0 <= t <= 1e10 for turn in m.session.transcript for t in (turn.start, turn.end))


@pytest.mark.parametrize("speaker, text, message", [
    ("left", None, "the utterance must be a string, got NoneType"),
    ("left", 5, "the utterance must be a string, got int"),
    (5, "hello", "the speaker's name must be a string, got int"),
    (None, "hello", "the speaker's name must be a string, got NoneType"),
])
def test_a_speaker_or_text_that_is_not_a_string_is_a_data_error(
        det_bundle: Any, speaker: Any, text: Any, message: str) -> None:
    """Not an AttributeError or a TypeError from deep inside: the single input check."""
    m = manager(det_bundle)
    before = _state(m)
    for call in (lambda: m.handle_utterance(speaker, text),
                 lambda: m.hear(speaker, text, 0.0, 1.0)):
        with pytest.raises(DataError, match=f": {message}$"):
            call()
        assert _state(m) == before
    if text == "hello":
        with pytest.raises(DataError, match=f": {message}$"):
            m.speech_started(speaker, 0.0)
        assert _state(m) == before


def test_concurrent_utterances_are_serialised(det_bundle: Any) -> None:
    m = manager(det_bundle, ("a", "b", "c"))
    errors: list[BaseException] = []

    def talk(name: str) -> None:
        try:
            for i in range(5):
                m.handle_utterance(name, f"message {i} from {name}")
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=talk, args=(n,)) for n in ("a", "b", "c")]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    tr = m.session.transcript
    assert [t.turn for t in tr] == list(range(len(tr)))
    assert all(x.start <= y.start for x, y in zip(tr, tr[1:], strict=False))
    assert sum(1 for t in tr if t.speaker != "robot") == 15 and len(m.outcomes) == 15
    assert m.session.n_turns == len(tr)


def test_onsets_waiting_for_their_words_count_towards_the_group_and_blank_words_are_refused(
        det_bundle: Any) -> None:
    """Two people declared, then onsets from carol and dave: dave's would make a fourth
    person and is refused before anything changes (it held carol's turn for 30 s before); a
    blank utterance is refused when heard, not when its turn ends."""
    from hibridge.errors import DataError

    m = manager(det_bundle)
    m.speech_started("carol", 1.0)
    before = (dict(m.turn_taking.talking), m.turn_taking.pending)
    with pytest.raises(DataError, match="would make more than 3 people"):
        m.speech_started("dave", 1.5)
    assert (dict(m.turn_taking.talking), m.turn_taking.pending) == before
    with pytest.raises(DataError, match="empty utterance"):
        m.hear("left", "   ", 2.0, 2.5)
    assert (dict(m.turn_taking.talking), m.turn_taking.pending) == before


def test_a_late_utterance_makes_the_robot_speak_at_the_clock_not_in_the_past(
        det_bundle: Any) -> None:
    """Speech-to-text delivered an utterance of 10-12 s when the clock was at 20 s: the
    deadline the service gives is the clock itself (a tick at 14 s would be refused), and the
    robot's reply starts at 20 s, when it can speak, not at 14 s in the transcript's past."""
    m = manager(with_threshold(det_bundle, 0.0))
    assert m.tick(20.0) == []
    assert m.hear("left", "Where is the pharmacy?", 10.0, 12.0) == []
    assert m.turn_taking.next_deadline() == 20.0
    (o,) = m.tick(20.0)
    assert o.decision is not None and o.robot is not None
    assert o.robot.turn.start == 20.0 and o.robot.turn.end > 20.0
    assert m.turn_taking.next_deadline() == o.robot.turn.end + m.turn_taking.robot_floor
    assert [t.start for t in m.session.transcript] == [10.0, 20.0]


class _Flaky:
    """What a user's adapter may do wrong, switched by ``mode``."""

    mode: str = "ok"


class FlakyPerception(_Flaky):
    def __init__(self) -> None:
        from hibridge.runtime.perception import RuleBasedPerception

        self.rules = RuleBasedPerception()

    def perceive(self, speaker: str, text: str, history: Any, participants: Any,
                 robot: str) -> Any:
        from hibridge.runtime.perception import Perceived

        if self.mode == "perception raises":
            raise RuntimeError("microphone unplugged")
        if self.mode == "perception returns a tuple":
            return ("Statement", None)
        if self.mode == "perception returns an unknown act":
            return Perceived("Chit-chat", None)
        if self.mode == "perception makes up an addressee":
            return Perceived("Statement", "nobody_here")
        return self.rules.perceive(speaker, text, history, participants, robot)


class FlakyGenerator(_Flaky):
    def __init__(self) -> None:
        self.templates = TemplateGenerator("mall")

    def generate(self, request: Any) -> Any:
        g = self.templates.generate(request)
        if self.mode == "generator raises":
            raise ValueError("template missing")
        if self.mode == "generator returns a string":
            return g.text
        if self.mode == "generator returns an empty text":
            return dataclasses.replace(g, text="  ")
        if self.mode == "generator makes up an addressee":
            return dataclasses.replace(g, addressee="ghost")
        return g


class FlakyRobot(RecordingRobot, _Flaky):
    def say(self, text: str, addressee: str, act: str) -> None:
        if self.mode == "robot raises":
            raise ConnectionError("speaker offline")
        super().say(text, addressee, act)


_FAILURES = {
    "perception raises": "the perception test_runtime_manager.FlakyPerception raised "
                         "RuntimeError: microphone unplugged",
    "perception returns a tuple": "FlakyPerception returned a tuple, not a "
                                  "hibridge.runtime.perception.Perceived",
    "perception returns an unknown act": "returned the dialogue act 'Chit-chat'; expected one of",
    "perception makes up an addressee": "returned the addressee 'nobody_here', who is not in "
                                        "the conversation; expected one of robot, left, right",
    "generator raises": "the generator test_runtime_manager.FlakyGenerator raised ValueError: "
                        "template missing",
    "generator returns a string": "returned a str, not a hibridge.runtime.generation.Generated",
    "generator returns an empty text": "returned an empty text for the robot to say",
    "generator makes up an addressee": "returned the addressee 'ghost', who is not in the group",
    "robot raises": "the robot test_runtime_manager.FlakyRobot raised ConnectionError: "
                    "speaker offline",
}


@pytest.mark.parametrize("failure", sorted(_FAILURES))
def test_an_adapter_that_fails_leaves_the_manager_as_it_was(det_bundle: Any,
                                                             failure: str) -> None:
    """A user's perception, generator or robot that raises, or returns what it may not, is a
    PluginError naming it and the problem; the human turn, the robot's light, the outcomes
    and the features are as before the call (before: the turn stayed in the transcript, so
    sending it again doubled it, and a made-up addressee joined the group as a person)."""
    from hibridge.errors import PluginError

    p, g, r = FlakyPerception(), FlakyGenerator(), FlakyRobot()
    m = DialogueManager(Session(with_threshold(det_bundle, 0.0), ["left", "right"]),
                        perception=p, generator=g, robot=r, scenario="mall")
    m.handle_utterance("left", "Where is the pharmacy?", 0.0, 1.5)
    turns, n_out, row = list(m.session.transcript), len(m.outcomes), m.session.decision_row()
    state, humans = m.turn_taking.state, m.session.humans
    for a in (p, g, r):
        a.mode = failure
    with pytest.raises(PluginError, match=re.escape(_FAILURES[failure])):
        m.handle_utterance("right", "And where are the toilets?", 10.0, 12.0)
    assert m.session.transcript == turns and len(m.outcomes) == n_out
    assert m.session.humans == humans and m.turn_taking.state == state
    np.testing.assert_array_equal(m.session.decision_row(), row)
    for a in (p, g, r):
        a.mode = "ok"
    m.handle_utterance("right", "And where are the toilets?", 10.0, 12.0)
    assert [t.speaker for t in m.session.transcript] == ["left", "robot", "right", "robot"]


def test_hibridges_own_adapters_errors_are_not_taken_for_a_plugins(det_bundle: Any,
                                                                   monkeypatch: Any) -> None:
    """A bug in a built-in adapter keeps its own exception (and so its traceback)."""
    from hibridge.runtime.perception import RuleBasedPerception

    def broken(*a: Any) -> Any:
        raise KeyError("bug")

    monkeypatch.setattr(RuleBasedPerception, "perceive", broken)
    m = manager(det_bundle)
    with pytest.raises(KeyError):
        m.handle_utterance("left", "hello", 0.0, 1.0)
    assert m.session.transcript == []
