"""The canonical conversation format: typed ``Turn``, ``Conversation`` and ``Dataset``.

A conversation is a list of turns between one robot and at most 3 humans. Humans map to
participant slots 1..3 by first appearance (scanning turns in order, speaker before addressee);
the robot is slot 0. Readers (``hibridge.data.io``) validate files into these objects; everything
downstream (features, models) trusts them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace

from hibridge._text import TEXT_CONTROLS, control_problem, homoglyph_note, lookalike_key
from hibridge.errors import DataError, Problem
from hibridge.taxonomy import ALL, FINE_ACTS

#: Maximum humans per conversation (the paper's maximum group: robot + 3 people).
MAX_HUMANS = 3
#: Default robot name in the canonical table.
DEFAULT_ROBOT = "robot"
#: Column order of the canonical table.
COLUMNS: tuple[str, ...] = (
    "conversation_id", "turn", "speaker", "addressee", "dialogue_act", "start", "end", "text",
)
REQUIRED_COLUMNS: tuple[str, ...] = ("conversation_id", "turn", "speaker", "addressee",
                                     "dialogue_act")

#: Timing estimate for untimed transcripts: duration = max(MIN_DURATION, words / WORDS_PER_SECOND),
#: silence before each turn = 0 s.
WORDS_PER_SECOND = 2.5
MIN_DURATION = 0.3


@dataclass(frozen=True, slots=True)
class Turn:
    """One utterance. ``addressee`` is a participant name, the robot's name, ``"ALL"``, or
    ``None`` when unknown. ``dialogue_act`` is one of the 11 canonical fine acts."""

    turn: int
    speaker: str
    addressee: str | None
    dialogue_act: str
    start: float
    end: float
    text: str = ""

    @property
    def duration(self) -> float:
        return self.end - self.start


@dataclass(slots=True)
class Conversation:
    """Turns of one conversation, in order, plus who the robot is."""

    conversation_id: str
    turns: list[Turn]
    robot: str = DEFAULT_ROBOT
    #: ``"recorded"`` when start/end came from the data, ``"estimated"`` when derived from text.
    timing: str = "recorded"

    def __len__(self) -> int:
        return len(self.turns)

    def __iter__(self) -> Iterator[Turn]:
        return iter(self.turns)

    @property
    def humans(self) -> tuple[str, ...]:
        """Human participants in slot order (first appearance; speaker before addressee)."""
        seen: dict[str, None] = {}
        for t in self.turns:
            for name in (t.speaker, t.addressee):
                if name is not None and name != self.robot and name != ALL and name not in seen:
                    seen[name] = None
        return tuple(seen)

    @property
    def participants(self) -> tuple[str, ...]:
        """Robot first (slot 0), then humans in slot order."""
        return (self.robot, *self.humans)

    def slot_of(self, name: str) -> int:
        """Participant slot: 0 for the robot, 1..3 for humans by first appearance."""
        if name == self.robot:
            return 0
        try:
            return self.humans.index(name) + 1
        except ValueError:
            raise DataError(
                f"{name!r} does not take part in conversation {self.conversation_id!r}") from None

    @property
    def robot_turns(self) -> int:
        return sum(1 for t in self.turns if t.speaker == self.robot)


@dataclass(slots=True)
class Dataset:
    """A collection of conversations sharing one robot name."""

    conversations: list[Conversation]
    name: str = "dataset"
    source: str | None = None
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.conversations)

    def __iter__(self) -> Iterator[Conversation]:
        return iter(self.conversations)

    @property
    def n_turns(self) -> int:
        return sum(len(c) for c in self.conversations)

    def by_id(self, conversation_id: str) -> Conversation:
        for c in self.conversations:
            if c.conversation_id == conversation_id:
                return c
        raise DataError(f"no conversation {conversation_id!r} in {self.name}")


def estimated_duration(text: str, words_per_second: float = WORDS_PER_SECOND,
                       min_duration: float = MIN_DURATION) -> float:
    """Duration estimate of an untimed utterance: ``max(min_duration, words / words_per_second)``
    with words = whitespace-separated tokens."""
    return max(min_duration, len(text.split()) / words_per_second)


def estimate_timings(turns: Sequence[Turn], words_per_second: float = WORDS_PER_SECOND,
                     min_duration: float = MIN_DURATION) -> list[Turn]:
    """Lay untimed turns back to back (0 s silence) with text-based durations."""
    out: list[Turn] = []
    clock = 0.0
    for t in turns:
        d = estimated_duration(t.text, words_per_second, min_duration)
        out.append(replace(t, start=clock, end=clock + d))
        clock += d
    return out


def is_lookalike(name: str | None, of: str) -> bool:
    """Whether ``name`` differs from ``of`` (the robot's name, or ALL) only by case,
    surrounding spaces, invisible format characters, its unicode spelling, composed or
    compatible (fullwidth letters), or letters of another script that look Latin (a Cyrillic
    "і" in "Mіsty"; ``_text.lookalike_key``): it would become a person of its own (a slot,
    edges) who prints like the robot, so the table reader and the live session both refuse
    it."""
    return bool(name) and name != of and lookalike_key(name) == lookalike_key(of)


def all_lookalike_message(name: str) -> str:
    """What a look-alike of ALL is told, in a file and live alike."""
    return (f"{name!r}{homoglyph_note(name)} is a look-alike of {ALL} (the whole group); "
            f"write {ALL} to address the group (names are case-sensitive)")


def check_conversation(conv: Conversation, file: str = "<memory>",
                       lines: Sequence[int] | None = None) -> list[Problem]:
    """Semantic checks shared by every reader and importer: canonical acts, strictly increasing
    turn numbers, finite non-negative times, end >= start, starts in time order, at most 3
    humans, no speaker ALL, nobody (robot included) addresses themself, no control character
    in a name or (tab and line breaks aside) in a text.
    ``lines`` gives the source line of each turn for messages."""
    problems: list[Problem] = []

    def at(i: int) -> int | None:
        return None if lines is None else lines[i]

    humans: list[str] = []
    first_seen: dict[str, int] = {}  # each human's first turn (index)
    prev: Turn | None = None
    cid = conv.conversation_id
    for i, t in enumerate(conv.turns):
        if t.dialogue_act not in FINE_ACTS:
            problems.append(Problem(
                file, at(i),
                f"unknown dialogue act {t.dialogue_act!r}; allowed: {', '.join(FINE_ACTS)}"))
        if prev is not None and t.turn <= prev.turn:
            problems.append(Problem(
                file, at(i),
                f"turn {t.turn} of conversation {cid!r} does not increase (previous {prev.turn})"))
        if not (math.isfinite(t.start) and math.isfinite(t.end)):
            problems.append(Problem(file, at(i), "start and end must be finite numbers"))
        elif t.start < 0:
            problems.append(Problem(
                file, at(i), f"start {t.start} is negative (seconds from the conversation start)"))
        if t.end < t.start:
            problems.append(Problem(file, at(i), f"end {t.end} < start {t.start}"))
        if prev is not None and t.start < prev.start:
            problems.append(Problem(
                file, at(i),
                f"start {t.start} is before the previous turn's start {prev.start}; "
                f"turns of a conversation must be in time order"))
        if t.speaker == ALL:
            problems.append(Problem(file, at(i), "speaker cannot be ALL"))
        for field_, value in (("speaker", t.speaker), ("addressee", t.addressee)):
            control = control_problem(value) if value else None
            if control is not None:  # it prints as nothing: a person who looks like another
                problems.append(Problem(file, at(i), f"{field_} {value!r} has {control}; "
                                                     f"remove it (names must be printable)"))
        control = control_problem(t.text, TEXT_CONTROLS)
        if control is not None:
            problems.append(Problem(file, at(i), f"text has {control}; remove it (of the "
                                                 f"control characters only tabs and line "
                                                 f"breaks may be in a text)"))
        for name in (t.speaker, t.addressee):
            if is_lookalike(name, ALL):
                # it would become a person of the group, with a slot and edges of its own
                problems.append(Problem(file, at(i), all_lookalike_message(name)))
        if t.addressee is not None and t.addressee == t.speaker:
            problems.append(Problem(file, at(i), f"{t.speaker!r} addresses themself"))
        for name in (t.speaker, t.addressee):
            if name and name not in (conv.robot, ALL) and name not in humans:
                humans.append(name)
                first_seen[name] = i
                if len(humans) == MAX_HUMANS + 1:
                    problems.append(Problem(
                        file, at(i), _too_many_humans(conv, humans, first_seen, lines)))
        prev = t
    return problems


def _too_many_humans(conv: Conversation, humans: Sequence[str], first_seen: dict[str, int],
                     lines: Sequence[int] | None) -> str:
    """The message of a conversation's human past the limit: where each human first appears
    (a typo of an addressee is one who never speaks), and, when the robot takes no part in
    the conversation, first of all that the robot may go by another name (--robot NAME)."""
    speakers = {t.speaker for t in conv.turns}

    def where(name: str) -> str:
        i = first_seen[name]
        at = f"line {lines[i]}" if lines is not None else f"turn {conv.turns[i].turn}"
        return f"{name} {at}" + ("" if name in speakers else " as an addressee only")

    listed = ", ".join(where(n) for n in humans)
    limit = f"hibridge models groups of at most {MAX_HUMANS} people plus the robot"
    cid = conv.conversation_id
    if not any(conv.robot in (t.speaker, t.addressee) for t in conv.turns):
        return (f"conversation {cid!r} has no turn of the robot {conv.robot!r}: if the robot "
                f"has another name in this file, give it with --robot NAME; as it stands the "
                f"conversation has more than {MAX_HUMANS} humans ({listed}); {limit}")
    return f"conversation {cid!r} has more than {MAX_HUMANS} humans ({listed}); {limit}"
