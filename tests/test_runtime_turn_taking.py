"""The turn segmenter: the paper's 2 s end-of-turn and 3 s robot-floor windows, by timestamps."""

from __future__ import annotations

import pytest

from hibridge.errors import ConfigError, DataError
from hibridge.runtime.turn_taking import ONSET_HOLD, FloorOpen, TurnEnded, TurnTaker, Utterance


def test_turn_ends_after_two_seconds_of_silence() -> None:
    tt = TurnTaker()
    assert tt.hear(Utterance("left", "where is", 0.0, 1.0)) == []
    assert tt.next_deadline() == 3.0
    assert tt.tick(2.99) == []
    (e,) = tt.tick(3.0)
    assert isinstance(e, TurnEnded) and e.decide and e.at == 3.0
    assert e.utterance == Utterance("left", "where is", 0.0, 1.0)
    assert tt.state == "idle" and tt.tick(10.0) == []


def test_a_tick_before_the_last_tick_is_refused_but_late_utterances_are_taken() -> None:
    """The clock does not go back: the windows a tick closed cannot reopen. Speech-to-text
    delivers late, so an utterance that started before the last tick is still heard."""
    tt = TurnTaker()
    tt.hear(Utterance("left", "where is", 0.0, 1.0))
    assert tt.tick(2.5) == []
    before = (tt.pending, tt.floor_until, dict(tt.talking), tt.last_tick)
    with pytest.raises(DataError, match=r"a tick at 1 s is before the last tick at 2\.5 s; "
                                        r"the clock cannot go back"):
        tt.tick(1.0)
    assert (tt.pending, tt.floor_until, dict(tt.talking), tt.last_tick) == before
    assert tt.tick(2.5) == []  # the same time again is no step back
    assert tt.hear(Utterance("left", "the bank?", 2.0, 2.4)) == []  # late, and taken
    (e,) = tt.tick(4.4)
    assert e.utterance.text == "where is the bank?" and e.at == 4.4


def test_same_speaker_chunks_merge_within_the_window() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("left", "where is", 0.0, 1.0))
    assert tt.hear(Utterance("left", "the pharmacy?", 2.5, 3.5)) == []  # 1.5 s pause < 2 s
    (e,) = tt.tick(5.5)
    assert e.utterance == Utterance("left", "where is the pharmacy?", 0.0, 3.5)


def test_gap_of_two_seconds_ends_the_turn_even_without_a_tick() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("left", "hello", 0.0, 1.0))
    (e,) = tt.hear(Utterance("left", "anyone?", 3.0, 4.0))
    assert e.decide and e.utterance.text == "hello" and e.at == 3.0
    assert tt.pending == Utterance("left", "anyone?", 3.0, 4.0)


def test_speaker_change_ends_the_turn_without_a_decision() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("left", "shall we go?", 0.0, 1.0))
    (e,) = tt.hear(Utterance("right", "yes", 1.5, 2.0))
    assert e == TurnEnded(Utterance("left", "shall we go?", 0.0, 1.0), False, 1.5)
    (e2,) = tt.tick(4.0)
    assert e2.decide and e2.utterance.speaker == "right"


def test_voice_onset_holds_the_timer() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("left", "so", 0.0, 1.0))
    tt.speech_started("left", 2.0)
    assert tt.tick(5.0) == [] and tt.next_deadline() == 2.0 + ONSET_HOLD
    tt.hear(Utterance("left", "what now?", 2.0, 6.0))
    (e,) = tt.tick(8.0)
    assert e.utterance.text == "so what now?"


def test_robot_floor_window_opens_after_three_silent_seconds() -> None:
    tt = TurnTaker()
    tt.robot_spoke(10.0, 12.0)
    assert tt.state == "robot_floor" and tt.next_deadline() == 15.0
    assert tt.tick(14.9) == []
    assert tt.tick(15.0) == [FloorOpen(15.0)]
    assert tt.tick(20.0) == []  # once per robot turn


def test_a_human_inside_the_window_takes_the_floor() -> None:
    tt = TurnTaker()
    tt.robot_spoke(10.0, 12.0)
    assert tt.hear(Utterance("right", "thanks", 13.0, 13.5)) == []
    (e,) = tt.tick(15.5)
    assert isinstance(e, TurnEnded) and e.decide  # no FloorOpen: the human had the floor
    assert tt.tick(30.0) == []


def test_onset_inside_the_window_cancels_the_floor() -> None:
    tt = TurnTaker()
    tt.robot_spoke(0.0, 1.0)
    tt.speech_started("left", 2.0)
    assert tt.tick(10.0) == []


def test_late_utterance_after_the_window_reports_the_open_floor_first() -> None:
    tt = TurnTaker()
    tt.robot_spoke(0.0, 1.0)
    assert tt.hear(Utterance("left", "hi", 9.0, 9.5)) == [FloorOpen(4.0)]


def test_the_robot_keeps_a_later_human_turn_open_and_closes_one_it_cut_into() -> None:
    tt = TurnTaker()
    tt.robot_spoke(0.0, 1.0)
    assert tt.hear(Utterance("left", "hi", 9.0, 9.5)) == [FloorOpen(4.0)]
    assert tt.robot_spoke(4.0, 6.0) == []  # the robot spoke at the open floor, before "hi"
    assert tt.pending == Utterance("left", "hi", 9.0, 9.5) and tt.floor_until is None
    assert tt.tick(11.5) == [TurnEnded(Utterance("left", "hi", 9.0, 9.5), True, 11.5)]
    tt.hear(Utterance("right", "so", 20.0, 21.0))
    (cut,) = tt.robot_spoke(20.5, 22.0)  # the robot cut in: that turn ends, undecided
    assert cut == TurnEnded(Utterance("right", "so", 20.0, 21.0), False, 20.5)
    assert tt.pending is None and tt.floor_until == 25.0


def test_configurable_windows_and_validation() -> None:
    tt = TurnTaker(end_of_turn=0.5, robot_floor=1.0)
    tt.hear(Utterance("a", "x", 0.0, 1.0))
    assert tt.tick(1.5)[0].at == 1.5
    with pytest.raises(ConfigError, match="end_of_turn must be a number of seconds >= 0"):
        TurnTaker(end_of_turn=-1)
    with pytest.raises(DataError, match="utterance end 1.0 < start 2.0"):
        Utterance("a", "x", 2.0, 1.0)


def test_end_turn_closes_at_once() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("a", "typed line", 0.0, 1.0))
    (e,) = tt.end_turn(1.0)
    assert e.decide and e.at == 1.0 and tt.state == "idle"


def test_an_onset_without_its_utterance_holds_the_floor_for_onset_hold_seconds() -> None:
    """A voice onset whose speech never becomes text (a cough, a lost STT result) releases
    the open turn ONSET_HOLD s after it began, with the turn ending at that moment."""
    tt = TurnTaker(onset_hold=10.0)
    tt.hear(Utterance("a", "where is the bank?", 0.0, 1.0))
    assert tt.speech_started("b", 1.5) == []
    assert tt.next_deadline() == 11.5 and tt.state == "human_turn"
    assert tt.tick(11.4) == []
    (ended,) = tt.tick(40.0)
    assert isinstance(ended, TurnEnded) and ended.decide and ended.at == 11.5
    assert ended.utterance.speaker == "a" and tt.state == "idle" and tt.talking == {}


def test_a_second_onset_of_the_same_speaker_restarts_its_hold() -> None:
    tt = TurnTaker(onset_hold=10.0)
    tt.hear(Utterance("a", "hi", 0.0, 1.0))
    tt.speech_started("b", 2.0)
    tt.speech_started("b", 9.0)
    assert tt.tick(15.0) == [] and tt.next_deadline() == 19.0
    (ended,) = tt.tick(19.0)
    assert ended.at == 19.0
    with pytest.raises(ConfigError, match="onset_hold"):
        TurnTaker(onset_hold=-1)


def test_an_onset_in_the_window_whose_utterance_never_comes_releases_the_floor() -> None:
    """A cough in the robot's window holds it; when the hold ends without an utterance the
    floor is free again (as for a stray onset in a human's turn)."""
    tt = TurnTaker(onset_hold=10.0)
    tt.robot_spoke(0.0, 2.0)                           # window until 5.0
    assert tt.speech_started("alice", 3.0) == []
    assert tt.state == "human_turn" and tt.next_deadline() == 13.0
    assert tt.tick(5.0) == [] and tt.tick(12.9) == []
    assert tt.tick(20.0) == [FloorOpen(13.0)]
    assert tt.state == "idle" and tt.next_deadline() is None and tt.tick(60.0) == []
    # a hold shorter than the window: the floor opens when the window ends
    short = TurnTaker(onset_hold=1.0)
    short.robot_spoke(0.0, 2.0)
    short.speech_started("alice", 3.0)
    assert short.tick(4.5) == [] and short.tick(6.0) == [FloorOpen(5.0)]


def test_an_onset_in_the_window_then_its_utterance_takes_the_floor() -> None:
    """The utterance of an onset heard in the window took the floor at the onset, even when
    speech-to-text dates its start after the window."""
    tt = TurnTaker()
    tt.robot_spoke(0.0, 2.0)
    tt.speech_started("alice", 4.5)
    assert tt.hear(Utterance("alice", "hi", 5.5, 6.0)) == []
    assert tt.floor_until is None
    assert tt.tick(8.0) == [TurnEnded(Utterance("alice", "hi", 5.5, 6.0), True, 8.0)]
    assert tt.tick(60.0) == []


def test_a_complete_turn_closes_the_open_utterance_as_hear_would() -> None:
    tt = TurnTaker()
    tt.hear(Utterance("Pat", "Where are the toilets?", 0.0, 1.5))
    events, u = tt.complete(Utterance("Com", "Thank you.", 2.0, 3.0))
    assert events == [TurnEnded(Utterance("Pat", "Where are the toilets?", 0.0, 1.5), False,
                                2.0)]
    assert u == Utterance("Com", "Thank you.", 2.0, 3.0) and tt.pending is None
    tt.hear(Utterance("Pat", "Hello.", 10.0, 11.0))
    events, u = tt.complete(Utterance("Com", "Hi.", 13.0, 14.0))  # after 2 s: decided
    assert events == [TurnEnded(Utterance("Pat", "Hello.", 10.0, 11.0), True, 13.0)]
    tt.hear(Utterance("Pat", "Where are", 20.0, 21.0))
    assert tt.complete(Utterance("Pat", "the toilets?", 21.5, 23.0)) == (
        [], Utterance("Pat", "Where are the toilets?", 20.0, 23.0))
    assert tt.complete(Utterance("Com", "ok", 30.0, 31.0)) == (
        [], Utterance("Com", "ok", 30.0, 31.0))


def test_a_late_utterance_is_due_at_once_not_in_the_past() -> None:
    """An utterance heard after the clock passed its silence window (speech-to-text late by
    8 s): the next deadline is the clock itself, not 14 s, which a tick could no longer be;
    a tick then closes the turn (its decision point stays the moment the silence ended)."""
    tt = TurnTaker()
    assert tt.tick(20.0) == []
    assert tt.hear(Utterance("a", "where is the pharmacy?", 10.0, 12.0)) == []
    assert tt.next_deadline() == 20.0  # 12 + 2 = 14 is behind the clock
    (e,) = tt.tick(20.0)
    assert isinstance(e, TurnEnded) and e.decide and e.at == 14.0
    tt.robot_spoke(20.0, 22.0)
    assert tt.next_deadline() == 25.0
    # an onset heard late holds only until the clock, not until a time already passed
    tt2 = TurnTaker()
    tt2.tick(100.0)
    tt2.speech_started("b", 50.0)
    assert tt2.next_deadline() == 100.0
