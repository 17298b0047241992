"""Event-driven turn segmentation with the paper's fixed silence windows (Sec. 7).

- A participant's turn ends after ``end_of_turn`` seconds (default 2 s) of silence; then the
  dialogue manager decides whether the robot speaks.
- A speaker change ends the previous turn at once, without a decision (someone else already
  has the floor).
- After the robot's own turn, a ``robot_floor`` window (default 3 s) lets a human take the
  floor; if nobody speaks in it, the robot may decide again (``FloorOpen``).
- A voice onset holds the end-of-turn timer until that speaker's utterance arrives, but for at
  most ``onset_hold`` seconds (default 30 s): an onset whose speech never becomes text (a
  cough, a dropped speech-to-text result) must not silence the robot for good. An onset in
  the robot's window holds the window the same way: if its utterance never comes, the floor
  opens when the hold ends (``FloorOpen``).

Pure logic driven by timestamps (seconds on any monotonic clock), so it is tested without
sleeping: the caller feeds finalised speech-to-text utterances (``hear``), optional voice
onsets (``speech_started``), the robot's turns (``robot_spoke``) and the time (``tick``), and
acts on the returned events. Consecutive utterances of one speaker separated by less than
``end_of_turn`` seconds are merged into one turn (STT finalises on a shorter 1 s pause).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hibridge.errors import ConfigError, DataError

#: The paper's windows (seconds).
END_OF_TURN_SILENCE = 2.0
ROBOT_FLOOR_WINDOW = 3.0
#: How long a voice onset without an utterance holds the floor (not in the paper).
ONSET_HOLD = 30.0


@dataclass(frozen=True)
class Utterance:
    """A finalised human utterance (speech-to-text output, or a typed line)."""

    speaker: str
    text: str
    start: float
    end: float

    def __post_init__(self) -> None:
        if not str(self.speaker).strip():
            raise DataError("an utterance needs a speaker name")
        if not (math.isfinite(self.start) and math.isfinite(self.end)):
            raise DataError("utterance start and end must be finite numbers of seconds")
        if self.end < self.start:
            raise DataError(f"utterance end {self.end} < start {self.start}")


@dataclass(frozen=True)
class TurnEnded:
    """A human turn is over. ``decide``: the floor is free (silence), so the manager decides;
    False when another person took the floor straight away. ``at``: when it was known."""

    utterance: Utterance
    decide: bool
    at: float


@dataclass(frozen=True)
class FloorOpen:
    """Nobody took the floor within the window after the robot's turn: decide again."""

    at: float


Event = TurnEnded | FloorOpen


class TurnTaker:
    """Turn segmenter (see the module docstring). Not thread-safe on its own; the
    ``DialogueManager`` serialises calls."""

    def __init__(self, end_of_turn: float = END_OF_TURN_SILENCE,
                 robot_floor: float = ROBOT_FLOOR_WINDOW, onset_hold: float = ONSET_HOLD):
        for name, v in (("end_of_turn", end_of_turn), ("robot_floor", robot_floor),
                        ("onset_hold", onset_hold)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a number of seconds >= 0, got {v!r}")
        self.end_of_turn = float(end_of_turn)
        self.robot_floor = float(robot_floor)
        self.onset_hold = float(onset_hold)
        self.pending: Utterance | None = None
        self.floor_until: float | None = None
        #: speakers whose voice onset has not been followed by their utterance -> onset time
        self.talking: dict[str, float] = {}
        #: the time of the latest tick (None: none yet): the clock does not go back
        self.last_tick: float | None = None

    @property
    def state(self) -> str:
        """``human_turn`` (a turn is open), ``robot_floor`` (window after the robot spoke) or
        ``idle``."""
        if self.pending is not None or self.talking:
            return "human_turn"
        if self.floor_until is not None:
            return "robot_floor"
        return "idle"

    def next_deadline(self) -> float | None:
        """The time at which ``tick`` may next produce an event (None: only new input can);
        never before the last tick: after a late utterance (heard after the clock passed its
        silence window) that is the clock itself, so the caller ticks at once."""
        times: list[float] = []
        if self.talking:
            times.append(min(self.talking.values()) + self.onset_hold)
        elif self.pending is not None:
            times.append(self.pending.end + self.end_of_turn)
        elif self.floor_until is not None:
            times.append(self.floor_until)
        if not times:
            return None
        return min(times) if self.last_tick is None else max(min(times), self.last_tick)

    def speech_started(self, speaker: str, t: float) -> list[Event]:
        """A voice onset (VAD): holds the end-of-turn timer; inside the robot's window it means
        a human takes the floor once the utterance arrives, and until then (at most
        ``onset_hold`` seconds) the window stays open behind the hold: an onset whose
        utterance never comes then releases the floor to the robot (``FloorOpen``)."""
        events = self._close_if_silent(t)
        self.talking[speaker] = float(t)
        return events

    def hear(self, utterance: Utterance) -> list[Event]:
        """A finalised utterance; returns the events it causes (a previous turn ending)."""
        u = utterance
        events, turn = self._follow(u)
        if self.floor_until is not None:
            # a human took the floor when they began to speak: the utterance's start, or the
            # onset held in the window before it
            taken = min([u.start, *self.talking.values()])
            if taken <= self.floor_until:
                self.floor_until = None  # a human took the floor
            elif not events:
                events.append(FloorOpen(self.floor_until))
                self.floor_until = None
        self.pending = turn
        self.talking.pop(u.speaker, None)
        return events

    def _follow(self, u: Utterance) -> tuple[list[Event], Utterance]:
        """What ``u`` arriving does to the open utterance: after a silence of
        ``end_of_turn`` it ended with a decision (the floor was free), another person's words
        end it without one, and the same speaker resuming sooner continues it. Returns those
        events and the turn ``u`` belongs to (the open one extended, or ``u``)."""
        p = self.pending
        if p is None:
            return [], u
        if u.start - p.end >= self.end_of_turn:
            return [TurnEnded(p, True, p.end + self.end_of_turn)], u
        if u.speaker != p.speaker:
            return [TurnEnded(p, False, u.start)], u
        text = f"{p.text} {u.text}".strip() if u.text else p.text
        return [], replace(p, text=text, end=max(p.end, u.end))

    def _close_if_silent(self, now: float) -> list[Event]:
        events: list[Event] = []
        # an onset whose utterance never came stops holding the floor onset_hold s after it
        released = [t0 + self.onset_hold for t0 in self.talking.values()
                    if now - t0 >= self.onset_hold]
        self.talking = {sp: t0 for sp, t0 in self.talking.items()
                        if now - t0 < self.onset_hold}
        p = self.pending
        if p is not None and not self.talking and now - p.end >= self.end_of_turn:
            events.append(TurnEnded(p, True, max([p.end + self.end_of_turn, *released])))
            self.pending = None
        if self.pending is None and not self.talking and self.floor_until is not None \
                and now >= self.floor_until:
            # the floor is free once the window is over and every onset held in it released
            events.append(FloorOpen(max([self.floor_until, *released])))
            self.floor_until = None
        return events

    def tick(self, now: float) -> list[Event]:
        """Advance the clock to ``now``; returns the turn ends / open floors that happened.
        A tick before the last one is refused (DataError, nothing changed): the windows it
        closed cannot be reopened. Utterances and onsets that start before the last tick
        are still taken (speech-to-text delivers late)."""
        if self.last_tick is not None and now < self.last_tick:
            raise DataError(f"a tick at {now:g} s is before the last tick at "
                            f"{self.last_tick:g} s; the clock cannot go back")
        self.last_tick = float(now)
        return self._close_if_silent(now)

    def complete(self, utterance: Utterance) -> tuple[list[Event], Utterance]:
        """A complete turn arrives (a typed line, an HTTP request) while a live utterance may
        be open: that one ends as :meth:`hear` would end it — with a decision after a silence
        of ``end_of_turn`` (the floor was free), without one when another person took the
        floor — or, the same speaker's less than ``end_of_turn`` before, it becomes the start
        of this turn. Returns those events and the turn (merged), which the caller closes with
        :meth:`end_turn` once it has acted on the events. The robot's floor window is left to
        :meth:`end_turn` (the person took the floor)."""
        events, turn = self._follow(utterance)
        self.pending = None
        return events, turn

    def end_turn(self, now: float) -> list[Event]:
        """Close the open turn now, as if the silence window had passed (typed input, where a
        line is a complete turn)."""
        events: list[Event] = []
        if self.pending is not None:
            events.append(TurnEnded(self.pending, True, now))
            self.pending = None
        self.talking.clear()
        self.floor_until = None
        return events

    def robot_spoke(self, start: float, end: float) -> list[Event]:
        """The robot spoke from ``start`` to ``end``; opens the floor window after it.

        A human utterance still open that began before ``start`` (or with it) is closed
        without a decision (the robot cut in) and returned, for the caller to observe. One that
        began after ``start`` is the human's next turn (heard after the decision point that
        made the robot speak, e.g. a late utterance that revealed the open floor): it stays
        open, and since that human has the floor, no window opens."""
        events: list[Event] = []
        p = self.pending
        if p is not None and p.start <= start:
            events.append(TurnEnded(p, False, start))
            self.pending = None
        self.floor_until = None if self.pending is not None else end + self.robot_floor
        return events
