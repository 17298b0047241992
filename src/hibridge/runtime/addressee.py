"""Whom the robot addresses when its model decides to address one person (INDIVIDUAL).

One rule, used by the live :class:`~hibridge.runtime.session.Session` and by the explanations
(so an explanation names the person the robot actually addresses):

1. the most recent human in the last ``WINDOW`` turns who addressed the robot (someone who
   talks to the robot gets the reply); for responsive acts this is the person being answered;
2. otherwise the least-active human: fewest seconds spoken so far; ties go to the one who spoke
   least recently (never-spoken first), then slot order, which balances participation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from hibridge.data.schema import Turn
from hibridge.errors import DataError
from hibridge.features import WINDOW

ADDRESSED_ROBOT = "last human who addressed the robot"
LEAST_ACTIVE = "least-active participant"


def resolve_individual(recent: Sequence[Turn], humans: Sequence[str], robot: str,
                       seconds: Mapping[str, float], last_turn: Mapping[str, int]
                       ) -> tuple[str, str]:
    """(name, rule) of the individual the robot addresses.

    ``recent``: the turns so far (only the last ``WINDOW`` are looked at); ``humans`` in slot
    order; ``seconds[h]`` = seconds ``h`` has spoken so far, ``last_turn[h]`` = index of their
    last turn (-1 = never spoke)."""
    if not humans:
        raise DataError("no human has joined the conversation yet, so the robot cannot "
                        "address an individual; give participant names")
    for t in reversed(list(recent)[-WINDOW:]):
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
