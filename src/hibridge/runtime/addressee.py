"""Whom the robot addresses when its model decides to address one person (INDIVIDUAL).

One rule, used by the live :class:`~hibridge.runtime.session.Session` and by the explanations
(so an explanation names the person the robot actually addresses):

0. an Answer goes to the person whose question it answers: the speaker of the pending question
   (:func:`hibridge.runtime.generation.pending_question`, the one the template generator
   answers), so the robot does not tell one person the answer to another's question;
1. the most recent human in the last ``WINDOW`` turns who addressed the robot (someone who
   talks to the robot gets the reply); for the other responsive acts (Acknowledgement,
   Follow-up) this is the person being answered;
2. otherwise the least-active human: fewest seconds spoken so far; ties go to the one who spoke
   least recently (never-spoken first), then slot order, which balances participation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from hibridge.data.schema import Turn
from hibridge.errors import DataError
from hibridge.features import WINDOW

ANSWERED = "the person whose question the robot answers"
ADDRESSED_ROBOT = "last human who addressed the robot"
LEAST_ACTIVE = "least-active participant"


def resolve_individual(recent: Sequence[Turn], humans: Sequence[str], robot: str,
                       seconds: Mapping[str, float], last_turn: Mapping[str, int],
                       leaf: str | None = None) -> tuple[str, str]:
    """(name, rule) of the individual the robot addresses.

    ``recent``: the turns so far (only the last ``WINDOW`` are looked at); ``humans`` in slot
    order; ``seconds[h]`` = seconds ``h`` has spoken so far, ``last_turn[h]`` = index of their
    last turn (-1 = never spoke); ``leaf``: the dialogue act the robot performs (None:
    unknown; an ``Answer`` goes to the asker of the pending question, rule 0)."""
    if not humans:
        raise DataError("no human has joined the conversation yet, so the robot cannot "
                        "address an individual; give participant names")
    recent = list(recent)[-WINDOW:]
    if leaf == "Answer":
        from hibridge.runtime.generation import pending_question

        q = pending_question(recent, robot, window=WINDOW)
        if q is not None and q.speaker in humans:
            return q.speaker, ANSWERED
    for t in reversed(recent):
        if t.speaker != robot and t.addressee == robot:
            return t.speaker, ADDRESSED_ROBOT
    order = list(humans)
    name = min(order, key=lambda h: (seconds.get(h, 0.0), last_turn.get(h, -1), order.index(h)))
    return name, LEAST_ACTIVE


def activity(turns: Sequence[Turn], robot: str) -> tuple[dict[str, float], dict[str, int]]:
    """(seconds spoken, index of the last turn) per human over ``turns``, summed in turn order
    exactly as the live session accumulates them."""
    seconds: dict[str, float] = {}
    last: dict[str, int] = {}
    for i, t in enumerate(turns):
        if t.speaker != robot:
            seconds[t.speaker] = seconds.get(t.speaker, 0.0) + t.duration
            last[t.speaker] = i
    return seconds, last
