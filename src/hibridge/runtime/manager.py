"""The dialogue manager loop (paper Sec. 7, HARMONI-style): perception -> state -> speak gate ->
behaviour model -> utterance generation -> robot.

Two ways in:

- ``handle_utterance(speaker, text)``: one complete human turn (a typed line, an HTTP request):
  the turn is perceived, observed, and the manager decides at once (the line's end stands for
  the 2 s end-of-turn silence);
- ``hear(...)`` + ``tick(now)``: a live stream of finalised speech-to-text utterances with
  timestamps; the ``TurnTaker`` decides when a turn is over (2 s silence) and when the floor
  is open again after the robot spoke (3 s window), and the manager acts on its events.

When the robot speaks: chest light red -> gaze (the addressee, or the group midpoint) ->
the act's gesture -> speech -> light green; the robot's turn is fed back into the session.
All public methods are thread-safe (one lock per manager), and a call that raises (a refused
turn, a perception, generator or robot that failed) leaves the manager as it was before it.

Each public step also exists as a generator (``handle_utterance_steps``, ``hear_steps``,
``speech_started_steps``, ``tick_steps``) that yields the feature row of every decision it
needs and expects the row's prediction back (``Session.predictor``): the service runs the
steps of many sessions side by side and predicts all their rows in one batched model pass
(:func:`run_steps` drives one alone, which is what the plain methods do).
"""

from __future__ import annotations

import numbers
import threading
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from hibridge._text import (
    TEXT_CONTROLS,
    canonical_name,
    control_problem,
    is_blank,
    unicode_problem,
)
from hibridge.data.schema import Turn
from hibridge.errors import DataError, PluginError
from hibridge.runtime.generation import Generated, GenerationRequest, TemplateGenerator
from hibridge.runtime.generation import Generator as UtteranceGenerator
from hibridge.runtime.perception import Perceived, Perception, RuleBasedPerception
from hibridge.runtime.plugins import user_call
from hibridge.runtime.robots import (
    LISTENING,
    SPEAKING,
    RecordingRobot,
    Robot,
    gaze_target,
    say,
)
from hibridge.runtime.session import (
    MAX_TIME,
    Decision,
    Predicted,
    Session,
    turn_to_dict,
)
from hibridge.runtime.turn_taking import FloorOpen, TurnEnded, TurnTaker, Utterance
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF

T = TypeVar("T")
#: ``text`` of an arrival that has none (a voice onset)
_NO_TEXT: Any = object()


def seconds_problem(name: str) -> str:
    """What a time ``name`` outside [0, MAX_TIME] is told: the service's schema and the
    library say it in the same words."""
    return f"'{name}' must be a number of seconds between 0 and {MAX_TIME:g}"


def check_seconds(name: str, value: Any) -> float:
    """``value`` as seconds, or a DataError: NaN, infinity, a negative time or one past
    ``MAX_TIME`` would hold (or never open) the turn taker's windows for good."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or \
            not 0 <= value <= MAX_TIME:  # NaN fails the comparison
        raise DataError(seconds_problem(name))
    return float(value)

#: A step that yields each decision's (1, 158) feature row, gets its ``Predicted`` back and
#: finally returns its result.
Steps = Generator[np.ndarray, Predicted, T]


def run_steps(steps: Steps[T], session: Session) -> T:
    """Drive ``steps`` alone: each row is predicted by the session's predictor as it comes."""
    try:
        row = next(steps)
        while True:
            row = steps.send(session.predictor.predict(row)[0])
    except StopIteration as done:
        return done.value  # type: ignore[no-any-return]
    finally:
        steps.close()


def adapter_name(kind: str, adapter: Any) -> str:
    """How an error names an adapter: ``the perception my_pkg.MyPerception``."""
    cls = type(adapter)
    name = cls.__name__ if "<locals>" in cls.__qualname__ else cls.__qualname__
    return f"the {kind} {cls.__module__}.{name}"


def call_adapter(kind: str, adapter: Any, fn: Callable[[], T]) -> T:
    """``fn()``, a call of ``adapter`` (a perception, generator or robot). A user's adapter
    that raises anything but a hibridge error is a ``PluginError`` naming it (the service
    answers 502 and applies nothing, the shell prints one line); hibridge's own adapters'
    errors pass as they are (a bug of ours keeps its traceback)."""
    if type(adapter).__module__.split(".")[0] == "hibridge":
        return fn()
    return user_call(adapter_name(kind, adapter), fn)


def _text_problem(text: Any) -> str | None:
    """Why ``text`` cannot be said as the robot's utterance, or None."""
    if not isinstance(text, str):
        return f"a text of type {type(text).__name__}"
    if is_blank(text):
        return "an empty text"
    problem = unicode_problem(text) or control_problem(text.strip(), TEXT_CONTROLS)
    return None if problem is None else f"a text with {problem}"


@dataclass(frozen=True)
class RobotTurn:
    """What the robot did: its utterance, the fine act, whom it addressed, where it looked and
    which gesture it made; ``source`` / ``fallback_reason`` come from the generator."""

    turn: Turn
    gaze: str
    gesture: str
    source: str
    fallback_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {**turn_to_dict(self.turn), "gaze": self.gaze, "gesture": self.gesture,
                "source": self.source, "fallback_reason": self.fallback_reason}


@dataclass(frozen=True)
class Outcome:
    """The result of one decision point: the human turn that ended it (None after the robot's
    own floor window), its perception, the decision, and the robot's turn if it spoke."""

    human: Turn | None
    perceived: Perceived | None
    decision: Decision | None
    robot: RobotTurn | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "human": None if self.human is None else {
                **turn_to_dict(self.human),
                "perception": None if self.perceived is None else {
                    "source": self.perceived.source,
                    "fallback_reason": self.perceived.fallback_reason}},
            "decision": None if self.decision is None else self.decision.to_dict(),
            "robot": None if self.robot is None else self.robot.to_dict(),
        }


Listener = Callable[[Outcome], None]


@dataclass
class DialogueManager:
    """Glues a ``Session`` to perception, generation, a robot and a turn taker."""

    session: Session
    perception: Perception = field(default_factory=RuleBasedPerception)
    generator: UtteranceGenerator = field(default_factory=TemplateGenerator)
    robot: Robot = field(default_factory=RecordingRobot)
    turn_taking: TurnTaker = field(default_factory=TurnTaker)
    scenario: str = "generic"
    #: set the robot's light to listening at the start; False when a stored session is
    #: rebuilt (reading it must not need the robot)
    announce: bool = True
    #: the id the conversation is kept under (the service's session id): the robot's
    #: utterance ids derive from it (:meth:`utterance_id`)
    conversation_id: str = ""

    def __post_init__(self) -> None:
        self._lock = threading.RLock()
        self._listeners: list[Listener] = []
        self.outcomes: list[Outcome] = []
        if self.announce:
            self._light(LISTENING)

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener(outcome)`` after each decision; returns an unsubscribe function."""
        with self._lock:
            self._listeners.append(listener)

        def unsubscribe() -> None:
            with self._lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)
        return unsubscribe

    def _light(self, state: str) -> None:
        call_adapter("robot", self.robot, lambda: self.robot.set_light(state))

    def utterance_id(self) -> str:
        """The id of the robot's next utterance, ``hibridge-<conversation id>-<n>`` for its
        n-th utterance of the conversation (``hibridge-<n>`` without an id): derived from the
        transcript, so a session rebuilt after a refused step or a restart gives the
        utterance it never spoke the same id again and never reuses the id of a robot turn
        of the transcript (Misty matches its TextToSpeechComplete events by id); a step
        refused after the robot took the speech (a timeout) says it again under its id. An
        adapter whose ``say`` takes an ``utterance_id`` keyword gets it (``robots.say``)."""
        s = self.session
        n = 1 + sum(1 for t in s.transcript if t.speaker == s.robot)
        return f"hibridge-{self.conversation_id}-{n}" if self.conversation_id \
            else f"hibridge-{n}"

    # -- the steps ----------------------------------------------------------------------

    def _check_arrival(self, speaker: Any, times: dict[str, Any], text: Any = _NO_TEXT,
                       what: str = "the turn starts") -> str:
        """Refuse what cannot come in, before anything changes, and return the speaker's name
        in its one spelling (``canonical_name``). Every way in (a typed line, an HTTP
        request, a heard utterance, a voice onset) passes here, once per arrival: a speaker
        or a text that is not a string, a blank utterance, ``times`` (name -> seconds, the
        first one the arrival's) outside [0, ``MAX_TIME``], a speaker the session cannot
        take (``Session.admit``, counting the people the turn taker waits for) and a start
        before the previous turn's or the open utterance's. A turn that ends later (in
        another call) is not checked again. Text that is not valid unicode (a lone
        surrogate, an undecodable byte) is refused here too, for a library caller: it would
        break every later write (the shell and the server refuse it at their own doors, in
        their own words)."""
        has_text = text is not _NO_TEXT
        for value, what_ in ((speaker, "the speaker's name"),
                             *(((text, "the utterance"),) if has_text else ())):
            if not isinstance(value, str):
                raise DataError(f"{what_} must be a string, got {type(value).__name__}")
            problem = unicode_problem(value)
            if problem is not None:
                raise DataError(f"{what_}: {problem}")
            is_text = what_ == "the utterance"
            control = control_problem(value.strip(), TEXT_CONTROLS if is_text else frozenset())
            if control is not None:  # it prints as nothing: "a\0b" would look like "ab"
                raise DataError(f"{what_} has {control}; remove it (" + (
                    "of the control characters only tabs and line breaks may be in a text)"
                    if is_text else "names must be printable)"))
        speaker = canonical_name(speaker)
        if not speaker:
            raise DataError("an utterance needs a speaker name")
        if has_text and is_blank(text):
            raise DataError(f"{speaker}: empty utterance")
        at = [check_seconds(name, value) for name, value in times.items()][0]
        s = self.session
        s.admit([speaker, *self.waiting()])
        prev = s.transcript[-1].start if s.transcript else None
        if prev is not None and at < prev:
            robot = s.transcript[-1].speaker == s.robot
            raise DataError(
                f"{what} at {at:g} s, before the previous turn's start {prev:g} s; turns must "
                "arrive in time order" + (
                    f" (that turn is the robot's reply, placed at {prev:g} s: report a voice "
                    "onset as soon as someone starts to speak, speech_started or the "
                    "service's onset event, and the robot holds its reply while they speak)"
                    if robot else ""))
        p = self.turn_taking.pending
        if p is not None and at < p.start:
            raise DataError(f"{what} at {at:g} s, before the heard utterance's start "
                            f"{p.start:g} s; turns must arrive in time order")
        return speaker

    def waiting(self) -> list[str]:
        """The people the turn taker is waiting for: the open utterance's speaker and those
        whose voice onset has not become an utterance yet (they count towards the group)."""
        p = self.turn_taking.pending
        return [*([p.speaker] if p is not None else []), *self.turn_taking.talking]

    def _perceive(self, u: Utterance) -> tuple[Turn, Perceived]:
        s = self.session
        text = u.text.strip()  # checked when it arrived (_check_arrival)
        participants = [s.robot, *s.humans]
        if u.speaker not in participants:
            participants.append(u.speaker)
        p = call_adapter("perception", self.perception, lambda: self.perception.perceive(
            u.speaker, text, tuple(s.transcript), participants, s.robot))
        self._check_perceived(p, participants)
        addressee = p.addressee
        if addressee == u.speaker:
            addressee = None
        turn = s.make_turn(u.speaker, text, p.dialogue_act, addressee, u.start, u.end)
        return turn, p

    def _check_perceived(self, p: Any, participants: list[str]) -> None:
        """What a perception returned must be a ``Perceived`` with a fine act and nobody, the
        group or a participant as addressee: a made-up name would join the group as a person
        of its own (and take a real person's place)."""
        who = adapter_name("perception", self.perception)
        if not isinstance(p, Perceived):
            raise PluginError(who, f"returned a {type(p).__name__}, not a "
                                   "hibridge.runtime.perception.Perceived")
        if p.dialogue_act not in FINE_ACTS:
            raise PluginError(who, f"returned the dialogue act {p.dialogue_act!r}; expected "
                                   f"one of {', '.join(FINE_ACTS)}")
        if p.addressee is not None and p.addressee not in (*participants, ALL):
            raise PluginError(who, f"returned the addressee {p.addressee!r}, who is not in "
                                   f"the conversation; expected one of "
                                   f"{', '.join(participants)}, {ALL} or None")

    def _generate(self, request: GenerationRequest) -> Any:
        """The generator's utterance, checked: a ``Generated`` with a text the robot can
        say, a fine act (or a leaf) and the group or one of the people as addressee."""
        g = call_adapter("generator", self.generator,
                         lambda: self.generator.generate(request))
        who = adapter_name("generator", self.generator)
        if not isinstance(g, Generated):
            raise PluginError(who, f"returned a {type(g).__name__}, not a "
                                   "hibridge.runtime.generation.Generated")
        problem = _text_problem(g.text)
        if problem is not None:
            raise PluginError(who, f"returned {problem} for the robot to say")
        if g.dialogue_act not in FINE_ACTS and g.dialogue_act not in FINE_TO_LEAF.values():
            raise PluginError(who, f"returned the dialogue act {g.dialogue_act!r}; expected "
                                   f"one of {', '.join(FINE_ACTS)}")
        if g.addressee != ALL and g.addressee not in request.speakers:
            raise PluginError(who, f"returned the addressee {g.addressee!r}, who is not in the "
                                   f"group; expected {ALL} or one of "
                                   f"{', '.join(request.speakers)}")
        return g

    def _speak(self, d: Decision, at: float | None) -> RobotTurn:
        s = self.session
        request = GenerationRequest(leaf=d.leaf, addressee_class=d.addressee_class,
                                    addressee=d.addressee, speakers=s.humans,
                                    history=tuple(s.transcript), robot=s.robot,
                                    scenario=self.scenario)
        g = self._generate(request)
        gaze = gaze_target(g.addressee)
        from hibridge.runtime.robots import gesture_for

        robot = self.robot
        self._light(SPEAKING)
        try:
            call_adapter("robot", robot, lambda: robot.look_at(gaze))
            call_adapter("robot", robot, lambda: robot.gesture(d.leaf))
            call_adapter("robot", robot, lambda: say(robot, g.text, g.addressee, d.leaf,
                                                     self.utterance_id))
        finally:
            self._light(LISTENING)
        clock = self.turn_taking.last_tick
        start = None  # the decision point; a late utterance's is behind the clock, and the
        if at is not None:  # robot cannot speak earlier (at most MAX_TIME: Session.times)
            start = min(at if clock is None else max(at, clock), MAX_TIME)
        start, end = s.times(g.text, start)
        # a human turn the robot cut into comes first in the transcript (observed, never
        # dropped); a human utterance heard after this decision point stays open
        for e in self.turn_taking.robot_spoke(start, end):
            if isinstance(e, TurnEnded):
                turn, perceived = self._perceive(e.utterance)
                s.observe(turn)
                self._emit(Outcome(turn, perceived, None))
        turn = s.robot_said(g.text, g.dialogue_act, g.addressee, start, end)
        return RobotTurn(turn, gaze, gesture_for(d.leaf).name, g.source, g.fallback_reason)

    def _decide_and_act(self, human: Turn | None, perceived: Perceived | None,
                        at: float | None) -> Steps[Outcome]:
        predicted = yield self.session.decision_row()
        d = self.session.decide(predicted)
        robot_turn = self._speak(d, at) if d.speak else None
        out = Outcome(human, perceived, d, robot_turn)
        self._emit(out)
        return out

    def _emit(self, out: Outcome) -> None:
        self.outcomes.append(out)
        for listener in list(self._listeners):
            listener(out)

    def _atomic(self, steps: Steps[T]) -> T:
        """Run ``steps`` alone (:func:`run_steps`); if they raise (a refused turn, an adapter
        that failed half-way), the manager is put back as it was before, so the same call can
        be made again (the service does the same from its database). Its ``session`` is then
        a rebuilt object: read it as ``manager.session``, not from a reference kept before."""
        from hibridge.runtime.checkpoint import changed_since, checkpoint, restore

        with self._lock:
            before = checkpoint(self)
            try:
                return run_steps(steps, self.session)
            except BaseException:
                if changed_since(self, before):
                    restore(self, before)
                raise

    # -- public API ---------------------------------------------------------------------

    def handle_utterance(self, speaker: str, text: str, start: float | None = None,
                         end: float | None = None) -> Outcome:
        """One complete human turn: perceive, observe, decide, and speak if the gate says so.
        Missing times are the session clock and a text-based duration."""
        return self._atomic(self.handle_utterance_steps(speaker, text, start, end))

    def handle_utterance_steps(self, speaker: str, text: str, start: float | None = None,
                               end: float | None = None) -> Steps[Outcome]:
        """:meth:`handle_utterance` as steps (module docstring)."""
        with self._lock:
            s = self.session
            if isinstance(text, str):  # (a text that is not is refused)
                start, end = s.times(text, start, end)
            speaker = self._check_arrival(speaker, {"start": start, "end": end}, text)
            u = Utterance(speaker, text, float(start), float(end))  # type: ignore[arg-type]
            tt = self.turn_taking
            # a live utterance still open (heard, its silence not over) is a turn of its own
            # before this one, or the start of this one (same speaker): never dropped
            events, whole = tt.complete(u)
            yield from self._handle(events)
            turn, perceived = self._perceive(whole)
            tt.end_turn(whole.end)
            s.observe(turn)
            return (yield from self._decide_and_act(turn, perceived,
                                                    whole.end + tt.end_of_turn))

    def _handle(self, events: list[Any]) -> Steps[list[Outcome]]:
        """Act on the turn taker's events; returns every outcome emitted, in order (a turn the
        robot cut into comes before the decision that made it speak)."""
        n = len(self.outcomes)
        for e in events:
            if isinstance(e, TurnEnded):
                turn, perceived = self._perceive(e.utterance)
                self.session.observe(turn)
                if e.decide:
                    yield from self._decide_and_act(turn, perceived, e.at)
                else:
                    self._emit(Outcome(turn, perceived, None))
            elif isinstance(e, FloorOpen):
                yield from self._decide_and_act(None, None, e.at)
        return self.outcomes[n:]

    def hear(self, speaker: str, text: str, start: float, end: float) -> list[Outcome]:
        """A finalised STT utterance (live mode); returns the outcomes it triggered."""
        return self._atomic(self.hear_steps(speaker, text, start, end))

    def hear_steps(self, speaker: str, text: str, start: float, end: float
                   ) -> Steps[list[Outcome]]:
        with self._lock:
            # checked now, not when its turn ends
            speaker = self._check_arrival(speaker, {"start": start, "end": end}, text)
            u = Utterance(speaker, text, float(start), float(end))
            return (yield from self._handle(self.turn_taking.hear(u)))

    def speech_started(self, speaker: str, t: float) -> list[Outcome]:
        """A voice onset (live mode): holds the end-of-turn timer."""
        return self._atomic(self.speech_started_steps(speaker, t))

    def speech_started_steps(self, speaker: str, t: float) -> Steps[list[Outcome]]:
        with self._lock:
            speaker = self._check_arrival(speaker, {"t": t}, what="the voice onset is")
            return (yield from self._handle(self.turn_taking.speech_started(speaker,
                                                                            float(t))))

    def tick(self, now: float) -> list[Outcome]:
        """Advance the clock (live mode): closes turns after the silence window and decides."""
        return self._atomic(self.tick_steps(now))

    def tick_steps(self, now: float) -> Steps[list[Outcome]]:
        with self._lock:
            now = check_seconds("now", now)  # the check of every arrival's times
            return (yield from self._handle(self.turn_taking.tick(now)))

    def to_dict(self) -> dict[str, Any]:
        with self._lock:
            return {**self.session.to_dict(), "scenario": self.scenario,
                    "turn_taking": {"state": self.turn_taking.state,
                                    "end_of_turn": self.turn_taking.end_of_turn,
                                    "robot_floor": self.turn_taking.robot_floor}}
