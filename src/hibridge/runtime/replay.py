"""Replay recorded conversations through the live ``Session``: what the robot did at every
decision point next to what the model decides there (the paper's offline-to-live check; Rasa's
``test stories``).

Each conversation is fed turn by turn into a fresh ``Session`` (its participants given up
front, as a live deployment knows who stands in front of the robot). Before turn t the
session decides (``Session.decide``), then turn t is observed:

- the robot's own turns keep their labels (the robot knows what it said);
- a human turn's dialogue act and addressee are the dataset's labels with ``perception=None``
  ("gold"), else what the perception infers from its text given the transcript so far (the
  earlier human turns carry *perceived* labels, as they would live).

With gold labels the decisions equal ``hibridge predict`` on the same points (same encoder,
standardiser and models; a test asserts it) — exactly up to float32 rounding for a
deterministic bundle; a Bayesian bundle's posterior predictive draws its Monte Carlo samples
per call, so one row at a time differs from a batch by that sampling noise. The difference
between a gold and a perceived replay is what perception costs the decisions.

**Silence windows.** For conversations with recorded timing, a ``TurnTaker`` with the paper's
windows (2 s end of turn, 3 s robot floor) is fed the same turns, and each decision point is
labelled with what the live loop would have seen there (``live_window``):

- ``start``: before the first turn;
- ``turn_end``: a human turn was followed by at least 2 s of silence (the live loop decides);
- ``floor_open``: nobody spoke within 3 s of the robot's turn (the live loop decides again);
- ``overlap``: the next turn started less than 2 s after a human turn (the live loop would
  not have decided yet; in the data the robot or another person took the floor);
- ``robot_floor``: someone spoke within 3 s of the robot's turn;
- ``untimed``: the conversation has estimated timing (every turn counts as complete, as a
  typed line does in the shell).

``live_decides`` is True for start / turn_end / floor_open / untimed, and for every point
where the robot spoke next (it had to decide to do so). The summary scores all decision
points (as ``predict`` / ``evaluate`` do) and, separately, those the live loop decides at.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import DataError
from hibridge.evaluation.metrics import (
    HIT_KS,
    behaviour_metrics,
    end_to_end,
    gate_metrics,
)
from hibridge.runtime.perception import Perception
from hibridge.runtime.session import Decision, Session
from hibridge.runtime.turn_taking import FloorOpen, TurnEnded, TurnTaker, Utterance
from hibridge.taxonomy import ALL, FINE_TO_LEAF, behaviour_index

LIVE_WINDOWS = ("start", "turn_end", "floor_open", "overlap", "robot_floor", "untimed")
_DECIDING = frozenset({"start", "turn_end", "floor_open", "untimed"})


@dataclass(frozen=True)
class ReplayPoint:
    """One decision point: the state after ``after_turn`` turns of ``conversation_id``.

    ``next_turn`` is what happened next in the data (None after the last turn is never
    produced: the last point is before the last turn); ``speak`` / ``behaviour`` its labels
    (behaviour: the joint class name, "" when the robot did not speak or its addressee is
    unknown); ``decision`` what the live session decided; ``perceived`` the labels the
    session observed for the previous turn (``None`` at the start) next to its ``gold``."""

    conversation_id: str
    after_turn: int
    live_window: str
    live_decides: bool
    next_turn: Turn
    speak: int
    behaviour: str
    decision: Decision
    previous_perceived: tuple[str, str | None] | None = None
    previous_gold: tuple[str, str | None] | None = None


@dataclass
class ReplayResult:
    """Every decision point of a replay, plus the class order of the bundle."""

    points: list[ReplayPoint]
    classes: tuple[str, ...]
    threshold: float
    perception: str
    human_turns: int = 0
    perceived_fine: int = 0
    perceived_leaf: int = 0
    addressed_turns: int = 0
    perceived_addressee: int = 0
    conversations: list[str] = field(default_factory=list)

    # -- arrays for the metrics ---------------------------------------------------------

    def arrays(self, live_only: bool = False) -> dict[str, np.ndarray]:
        """speak, y (class index or -1), p_speak, proba (n, C) of the (live) points."""
        pts = [p for p in self.points if p.live_decides or not live_only]
        index = {c: i for i, c in enumerate(self.classes)}
        speak = np.array([p.speak for p in pts], dtype=np.int64)
        y = np.array([index.get(p.behaviour, -1) if p.behaviour else -1 for p in pts],
                     dtype=np.int64)
        p_speak = np.array([p.decision.p_speak for p in pts], dtype=np.float64)
        proba = np.zeros((len(pts), len(self.classes)))
        for i, p in enumerate(pts):
            for c, v in p.decision.ranking:
                proba[i, index[c]] = v
        return {"speak": speak, "y": y, "p_speak": p_speak, "proba": proba}

    def summary(self, live_only: bool = False) -> dict[str, float]:
        """Gate balanced accuracy / F1 / ROC-AUC, Hit@1/3/5 (and calibration) on the points
        with a behaviour label, end-to-end accuracy, and the perception's accuracy on the
        human turns (hibridge.evaluation.metrics does the scoring)."""
        a = self.arrays(live_only)
        out: dict[str, float] = {"decision_points": float(a["speak"].size),
                                 "robot_turns": float(a["speak"].sum())}
        if a["speak"].size == 0:
            return out
        out.update({f"gate_{k}": v for k, v in
                    gate_metrics(a["p_speak"], a["speak"], self.threshold).items()})
        lab = a["y"] >= 0
        out["behaviour_points"] = float(lab.sum())
        if lab.any():
            out.update(behaviour_metrics(a["proba"][lab], a["y"][lab], HIT_KS))
        else:
            out.update({f"hit@{k}": float("nan") for k in HIT_KS})
        out["end_to_end"] = end_to_end(a["p_speak"], self.threshold, a["proba"], a["speak"],
                                       a["y"])
        n, na = self.human_turns, self.addressed_turns
        out["perception_fine_act"] = self.perceived_fine / n if n else float("nan")
        out["perception_leaf_act"] = self.perceived_leaf / n if n else float("nan")
        out["perception_addressee"] = self.perceived_addressee / na if na else float("nan")
        return out

    # -- the table ----------------------------------------------------------------------

    def header(self) -> list[str]:
        return (["conversation_id", "after_turn", "live_window", "live_decides",
                 "next_speaker", "next_addressee", "next_act", "next_text", "speak",
                 "behaviour", "p_speak", "decided_speak", "decided_behaviour",
                 "decided_addressee", "addressee_reason", "top1", "p_top1", "top2", "p_top2",
                 "top3", "p_top3", "entropy", "mutual_information", "previous_act",
                 "previous_addressee", "previous_gold_act", "previous_gold_addressee"]
                + [f"p_{c}" for c in self.classes])

    def rows(self) -> list[list[str]]:
        out = []
        for p in self.points:
            d = p.decision
            probs = dict(d.ranking)
            top = [*d.top, *[("", float("nan"))] * (3 - len(d.top))]
            prev, gold = p.previous_perceived, p.previous_gold
            out.append([
                p.conversation_id, str(p.after_turn), p.live_window, str(int(p.live_decides)),
                p.next_turn.speaker, p.next_turn.addressee or "", p.next_turn.dialogue_act,
                p.next_turn.text, str(p.speak), p.behaviour, repr(d.p_speak),
                str(int(d.speak)), d.behaviour, d.addressee if d.speak else "",
                d.addressee_reason if d.speak else "",
                top[0][0], repr(top[0][1]), top[1][0], repr(top[1][1]), top[2][0],
                repr(top[2][1]), repr(d.entropy), repr(d.mutual_information),
                "" if prev is None else prev[0], "" if prev is None else prev[1] or "",
                "" if gold is None else gold[0], "" if gold is None else gold[1] or "",
            ] + [repr(probs[c]) for c in self.classes])
        return out

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.header())
        w.writerows(self.rows())
        return buf.getvalue()

    def write_csv(self, path: str | Path) -> None:
        """Write the per-decision-point table atomically."""
        from hibridge._atomic import atomic_write_text

        atomic_write_text(path, self.to_csv())


def _behaviour_label(t: Turn, robot: str) -> str:
    if t.speaker != robot or t.addressee is None:
        return ""
    from hibridge.taxonomy import JOINT_CLASSES

    return JOINT_CLASSES[behaviour_index(t.dialogue_act, t.addressee == ALL)]


def _window(taker: TurnTaker | None, prev: Turn | None, nxt: Turn, robot: str) -> str:
    """The live window label of the moment before ``nxt`` (module docstring)."""
    if taker is None:
        return "untimed"
    if prev is None:
        return "start"
    events = taker.tick(nxt.start)
    if any(isinstance(e, TurnEnded) and e.decide for e in events):
        return "turn_end"
    if any(isinstance(e, FloorOpen) for e in events):
        return "floor_open"
    return "robot_floor" if prev.speaker == robot else "overlap"


def replay_conversation(bundle: Any, conv: Conversation, perception: Perception | None,
                        result: ReplayResult, explain: bool = False) -> None:
    """Replay one conversation into ``result`` (module docstring)."""
    robot = conv.robot
    session = Session(bundle, list(conv.humans), robot=robot, clock=lambda: 0.0,
                      explain=explain)
    taker = TurnTaker() if conv.timing == "recorded" else None
    participants = [robot, *conv.humans]
    prev: Turn | None = None
    prev_perceived: tuple[str, str | None] | None = None
    prev_gold: tuple[str, str | None] | None = None
    for t in conv.turns:
        window = _window(taker, prev, t, robot)
        speak = int(t.speaker == robot)
        d = session.decide()
        result.points.append(ReplayPoint(
            conv.conversation_id, session.n_turns, window, window in _DECIDING or bool(speak),
            t, speak, _behaviour_label(t, robot), d, prev_perceived, prev_gold))
        observed = t
        if t.speaker != robot and perception is not None:
            p = perception.perceive(t.speaker, t.text, tuple(session.transcript),
                                    participants, robot)
            addressee = None if p.addressee == t.speaker else p.addressee
            observed = Turn(session.n_turns, t.speaker, addressee, p.dialogue_act, t.start,
                            t.end, t.text)
        else:
            observed = Turn(session.n_turns, t.speaker, t.addressee, t.dialogue_act, t.start,
                            t.end, t.text)
        if t.speaker != robot:
            result.human_turns += 1
            result.perceived_fine += observed.dialogue_act == t.dialogue_act
            result.perceived_leaf += (FINE_TO_LEAF[observed.dialogue_act]
                                      == FINE_TO_LEAF[t.dialogue_act])
            if t.addressee is not None:
                result.addressed_turns += 1
                result.perceived_addressee += observed.addressee == t.addressee
        session.observe(observed)
        if taker is not None:
            if t.speaker == robot:
                taker.robot_spoke(t.start, t.end)
            else:
                taker.hear(Utterance(t.speaker, t.text, t.start, t.end))
        prev = t
        prev_perceived = (observed.dialogue_act, observed.addressee)
        prev_gold = (t.dialogue_act, t.addressee)
    result.conversations.append(conv.conversation_id)


def replay(bundle: Any, data: Dataset | Sequence[Conversation],
           perception: Perception | None = None, conversation: str | None = None,
           perception_name: str | None = None, explain: bool = False,
           progress: Callable[[str, int, int], None] | None = None) -> ReplayResult:
    """Replay every conversation of ``data`` (or only ``conversation``) through a live
    ``Session`` of ``bundle``; ``perception=None`` uses the dataset's own labels (gold)."""
    convs = list(data)
    if conversation is not None:
        convs = [c for c in convs if c.conversation_id == conversation]
        if not convs:
            raise DataError(f"no conversation {conversation!r} in the data")
    if not convs:
        raise DataError("the data has no conversations to replay")
    name = perception_name or ("gold" if perception is None
                               else str(getattr(perception, "source", type(perception).__name__)))
    if perception is not None and not any(t.text.strip() for c in convs for t in c.turns
                                          if t.speaker != c.robot):
        # perceiving empty strings would score a perception that never saw anything
        raise DataError(f"no text in its human turns; perception {name} reads the text of "
                        f"each turn: replay it with gold perception (--perception gold, the "
                        f"data's own labels)")
    result = ReplayResult([], tuple(bundle.classes), float(bundle.gate.threshold), name)
    for k, conv in enumerate(convs):
        replay_conversation(bundle, conv, perception, result, explain)
        if progress is not None:
            progress("replay", k + 1, len(convs))
    return result
