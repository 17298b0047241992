"""A dialogue manager's whole state, saved and restored: what a refused step must give back,
what ``/undo`` in the shell returns to, and what the service stores beside the transcript.

The transcript determines the conversation state (features, activity), but not the rest:
the turn taker's open turn, floor window and talkers, and the generator's template rotation
(the robot's next sentence, hence its duration and the features after it, depends on it).
``manager_state`` serialises that rest (JSON-safe); a :class:`Checkpoint` adds the counts of
turns and outcomes and the last decision, and :func:`restore` puts the manager back exactly as it
was at the checkpoint (same clock origin, same rotation; :func:`rollback` builds a new one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hibridge.runtime.manager import DialogueManager
from hibridge.runtime.session import Decision
from hibridge.runtime.turn_taking import Utterance


def manager_state(m: DialogueManager) -> dict[str, Any]:
    """The manager's state that the transcript does not determine (JSON-safe): the turn
    taker's open turn, floor window, talkers and last tick, and the generator's template
    rotation."""
    tt = m.turn_taking
    p = tt.pending
    out: dict[str, Any] = {"pending": None if p is None else [p.speaker, p.text, p.start, p.end],
                           "floor_until": tt.floor_until,
                           "talking": sorted([sp, t] for sp, t in tt.talking.items()),
                           "last_tick": tt.last_tick}
    state = getattr(m.generator, "state", None)
    if callable(state):
        out["generator"] = state()
    return out


def restore_manager_state(m: DialogueManager, st: dict[str, Any]) -> None:
    """Set what :func:`manager_state` saved."""
    tt = m.turn_taking
    p = st.get("pending")
    tt.pending = None if p is None else Utterance(str(p[0]), str(p[1]), float(p[2]),
                                                  float(p[3]))
    tt.floor_until = st.get("floor_until")
    tt.last_tick = st.get("last_tick")  # absent before the ticks were kept: None
    # [speaker, onset time] pairs; before round 16, bare names (their onset time unknown: 0,
    # so a session that an unanswered onset had silenced is released at its next tick)
    tt.talking = dict((str(t), 0.0) if isinstance(t, str) else (str(t[0]), float(t[1]))
                      for t in (st.get("talking") or ()))
    restore = getattr(m.generator, "restore", None)
    if callable(restore):
        restore(st.get("generator"))


@dataclass(frozen=True)
class Checkpoint:
    """A manager's state at one moment: its first ``n_turns`` turns and ``n_outcomes``
    outcomes, its last decision, and :func:`manager_state`."""

    n_turns: int
    n_outcomes: int
    last_decision: Decision | None
    state: dict[str, Any]


def checkpoint(m: DialogueManager) -> Checkpoint:
    """The manager's state now (cheap: counts, a reference and a small dict)."""
    s = m.session
    return Checkpoint(len(s.transcript), len(m.outcomes), s.last_decision, manager_state(m))


def changed_since(m: DialogueManager, cp: Checkpoint) -> bool:
    """Whether anything of the manager's state differs from ``cp`` (a step that failed
    half-way may have moved only the turn taker, the rotation or the last decision)."""
    s = m.session
    return (len(s.transcript) != cp.n_turns or len(m.outcomes) != cp.n_outcomes
            or s.last_decision is not cp.last_decision or manager_state(m) != cp.state)


def restore(m: DialogueManager, cp: Checkpoint) -> None:
    """Put ``m`` back, in place, as it was at ``cp``: its session rebuilt from the turns it
    had then (same participants, robot, clock origin and explanations), its outcomes up to
    then, the turn taker and the generator's rotation as saved. The robot is sent nothing."""
    m.session = m.session.rebuilt(m.session.transcript[:cp.n_turns], cp.last_decision)
    m.outcomes = list(m.outcomes[:cp.n_outcomes])
    restore_manager_state(m, cp.state)


def rollback(m: DialogueManager, cp: Checkpoint) -> DialogueManager:
    """A new manager exactly as ``m`` was at ``cp`` (:func:`restore`), ``m`` untouched.
    Perception, generator, robot and turn taker objects are ``m``'s own (their state is reset
    to the checkpoint)."""
    # the robot's light is as it was: rebuilding sends it nothing
    new = DialogueManager(m.session, perception=m.perception, generator=m.generator,
                          robot=m.robot, turn_taking=m.turn_taking, scenario=m.scenario,
                          announce=False, conversation_id=m.conversation_id)
    new.outcomes = list(m.outcomes)
    restore(new, cp)
    return new
