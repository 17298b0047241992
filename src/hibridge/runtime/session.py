"""A live conversation: incremental state -> the bundle's gate and behaviour model -> Decision.

``Session`` keeps a ``ConversationState`` (constant work per turn), so a decision costs one
standardisation of one row plus one gate and one behaviour-model pass, whatever the length of
the conversation. It uses exactly the encoder, standardiser and models of training
(``Bundle.predict``), so a live decision equals the offline one for the same turns.

Addressee resolution for an INDIVIDUAL decision (the model decides *whether* to address one
person; the session says *whom*):

1. the most recent human in the last 6 turns who addressed the robot (someone who talks to the
   robot gets the reply) — for responsive acts (Acknowledgement, Follow-up, Answer) this is the
   person being answered;
2. otherwise the least-active human: fewest seconds spoken so far; ties go to the one who
   spoke least recently (never-spoken first), then slot order — which balances participation,
   as a moderator would.

An LLM generator may still re-resolve the individual from the list of speakers (paper Step 7).

Give the ``participants`` up front when they are known (the people in front of the robot): a
turn addressed to ALL adds its duration to the edges towards everyone in the conversation, so
a person who has not spoken yet must already be known for the live features to equal the
offline ones (which see the whole conversation).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import DEFAULT_ROBOT, MAX_HUMANS, Turn, estimated_duration
from hibridge.errors import BundleError, DataError
from hibridge.features import SPEAKER_VALUES, WINDOW, ConversationState
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF, INDIVIDUAL, top_k

#: Serialises model calls across sessions sharing one bundle (torch / Pyro RNG state).
_PREDICT_LOCK = threading.RLock()
TOP_K = 3


@dataclass(frozen=True)
class Decision:
    """What the robot decided after ``after_turn`` turns.

    ``top`` and ``ranking`` are (class, probability) sorted by probability (highest first);
    ``heads`` maps each head id of the hierarchy to {child label: conditional probability};
    ``behaviour`` = the argmax joint class, split into ``leaf`` and ``addressee_class``;
    ``addressee`` is ALL or the resolved person's name (``addressee_reason`` says which rule);
    ``latency_ms`` times features + standardisation + gate + behaviour model;
    ``explanation`` is the surrogate explanation (dict with ``text``) when the bundle has
    surrogates, else None."""

    after_turn: int
    p_speak: float
    speak: bool
    threshold: float
    top: tuple[tuple[str, float], ...]
    ranking: tuple[tuple[str, float], ...]
    entropy: float
    mutual_information: float
    heads: dict[str, dict[str, float]]
    head_entropy: dict[str, float]
    head_mutual_information: dict[str, float]
    behaviour: str
    leaf: str
    addressee_class: str
    addressee: str
    addressee_reason: str
    latency_ms: float
    explanation: dict[str, Any] | None = None
    explanation_ms: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe (plain floats, lists, dicts)."""
        return {
            "after_turn": self.after_turn, "p_speak": self.p_speak, "speak": self.speak,
            "threshold": self.threshold,
            "top": [{"class": c, "probability": p} for c, p in self.top],
            "ranking": [{"class": c, "probability": p} for c, p in self.ranking],
            "entropy": self.entropy, "mutual_information": self.mutual_information,
            "heads": self.heads, "head_entropy": self.head_entropy,
            "head_mutual_information": self.head_mutual_information,
            "behaviour": self.behaviour, "leaf": self.leaf,
            "addressee_class": self.addressee_class, "addressee": self.addressee,
            "addressee_reason": self.addressee_reason, "latency_ms": self.latency_ms,
            "explanation": self.explanation, "explanation_ms": self.explanation_ms,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Decision:
        """The inverse of :meth:`to_dict` (a stored decision, e.g. after a restart)."""
        def pairs(rows: Any) -> tuple[tuple[str, float], ...]:
            return tuple((str(r["class"]), float(r["probability"])) for r in rows)

        return cls(**{**d, "top": pairs(d["top"]), "ranking": pairs(d["ranking"])})


@dataclass
class _Activity:
    seconds: float = 0.0
    last_turn: int = -1


@dataclass
class Session:
    """One live conversation with one bundle (see the module docstring).

    ``participants``: human names known in advance, in slot order (others join as they speak,
    up to 3). ``clock``: seconds (monotonic) for latencies and default timestamps.
    ``explain``: ``"auto"`` (explain when the bundle has fresh surrogates), True (require them)
    or False. ``started_at``: the clock reading at which the conversation started (default:
    now), so that a session rebuilt after a restart keeps its conversation clock."""

    bundle: Any
    participants: Sequence[str] | None = None
    robot: str = DEFAULT_ROBOT
    clock: Callable[[], float] = time.perf_counter
    explain: bool | str = "auto"
    started_at: float | None = None
    state: ConversationState = field(init=False)
    transcript: list[Turn] = field(init=False, default_factory=list)
    last_decision: Decision | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        for attr in ("gate", "model", "predict"):
            if not hasattr(self.bundle, attr):
                raise BundleError(f"{self.bundle!r} is not a hibridge bundle (no .{attr}); "
                                  f"load one with hibridge.models.bundle.load_bundle")
        names = [str(p).strip() for p in (self.participants or ())]
        if any(not n for n in names) or len(set(names)) != len(names):
            raise DataError(f"participant names must be distinct and non-empty: {names}")
        if self.robot in names or ALL in names:
            raise DataError(f"participant names cannot include the robot ({self.robot!r}) "
                            f"or ALL")
        self.state = ConversationState(self.robot, names)
        self._activity: dict[str, _Activity] = {h: _Activity() for h in self.state.humans}
        self._lock = threading.RLock()
        self._t0 = self.clock() if self.started_at is None else float(self.started_at)
        self._surrogates: Any = None
        self.explain_reason: str | None = None
        self._narrator: Any = None
        self._load_surrogates()

    # -- explanations -------------------------------------------------------------------

    def _load_surrogates(self) -> None:
        if self.explain is False:
            self.explain_reason = "explanations are switched off"
            return
        directory = getattr(self.bundle, "directory", None)
        try:
            from hibridge.explain import TemplateNarrator, load_surrogates
            from hibridge.explain.surrogates import check_fresh

            if directory is None or not (Path(directory) / "surrogates").is_dir():
                raise BundleError(f"the bundle{'' if directory is None else ' ' + str(directory)}"
                                  f" has no surrogate trees; run `hibridge surrogates BUNDLE "
                                  f"DATA` to get explanations")
            sur = load_surrogates(directory, self.bundle.hierarchy)
            if not check_fresh(sur, directory):
                raise BundleError(f"{directory}: the surrogate trees are older than the model; "
                                  f"run `hibridge surrogates` again")
        except BundleError as e:
            if self.explain is True:
                raise
            self.explain_reason = str(e)
            return
        self._surrogates = sur
        self._narrator = TemplateNarrator(style="paper")
        self._person_narrator = TemplateNarrator()

    @property
    def explains(self) -> bool:
        """Whether decisions carry an explanation."""
        return self._surrogates is not None

    # -- time and participants ----------------------------------------------------------

    def now(self) -> float:
        """Seconds since the session started (the conversation clock)."""
        return self.clock() - self._t0

    @property
    def humans(self) -> tuple[str, ...]:
        return self.state.humans

    @property
    def n_turns(self) -> int:
        return self.state.n_turns

    def _last_end(self) -> float:
        return self.transcript[-1].end if self.transcript else 0.0

    def make_turn(self, speaker: str, text: str, dialogue_act: str, addressee: str | None,
                  start: float | None = None, end: float | None = None) -> Turn:
        """A Turn numbered after the transcript; missing times: it starts now (never before
        the previous turn's end) and lasts the text-based estimate."""
        if start is None:
            start = max(self.now(), self._last_end())
        if end is None:
            end = start + estimated_duration(text)
        return Turn(self.n_turns, speaker, addressee, dialogue_act, float(start), float(end),
                    text)

    # -- updates ------------------------------------------------------------------------

    def observe(self, turn: Turn) -> None:
        """Add a finished turn (human or robot) to the state; constant work per turn."""
        if turn.dialogue_act not in FINE_ACTS:
            raise DataError(f"unknown dialogue act {turn.dialogue_act!r}; expected one of "
                            f"{', '.join(FINE_ACTS)}")
        if turn.end < turn.start:
            raise DataError(f"turn end {turn.end} < start {turn.start}")
        if turn.speaker == ALL:
            raise DataError("speaker cannot be ALL")
        if turn.addressee is not None and turn.addressee == turn.speaker:
            raise DataError(f"{turn.speaker!r} cannot address themself")
        if self.transcript and turn.start < self.transcript[-1].start:
            raise DataError(f"turn starts at {turn.start}, before the previous turn's start "
                            f"{self.transcript[-1].start}; turns must arrive in time order")
        with self._lock:
            known = set(self.state.humans) | {self.robot, ALL}
            new = {n for n in (turn.speaker, turn.addressee) if n is not None and n not in known}
            if len(self.state.humans) + len(new) > MAX_HUMANS:
                raise DataError(
                    f"{', '.join(sorted(new))} would make more than {MAX_HUMANS} people "
                    f"(already {', '.join(self.state.humans)}); hibridge models groups of at "
                    f"most {MAX_HUMANS} people plus the robot")
            self.state.update(turn)
            n = self.state.n_turns - 1
            if turn.speaker != self.robot:
                a = self._activity.setdefault(turn.speaker, _Activity())
                a.seconds += turn.duration
                a.last_turn = n
            for h in self.state.humans:
                self._activity.setdefault(h, _Activity())
            self.transcript.append(turn)

    def replay(self, turns: Sequence[Turn], last_decision: Decision | None = None) -> None:
        """Rebuild from stored turns (in order), e.g. after a restart: the state, and so the
        features, equal the ones of the session that saw them live."""
        for turn in turns:
            self.observe(turn)
        if last_decision is not None:
            self.last_decision = last_decision

    def robot_said(self, text: str, act: str, addressee: str, start: float | None = None,
                   end: float | None = None) -> Turn:
        """Feed the robot's own utterance back into the state (``act`` a fine act, or a leaf,
        mapped to its first fine act). Returns the Turn."""
        if act not in FINE_ACTS:
            fine = [a for a in FINE_ACTS if FINE_TO_LEAF[a] == act]
            if not fine:
                raise DataError(f"unknown dialogue act {act!r}")
            act = fine[0]
        with self._lock:
            turn = self.make_turn(self.robot, text, act, addressee, start, end)
            self.observe(turn)
        return turn

    # -- decisions ----------------------------------------------------------------------

    def resolve_addressee(self) -> tuple[str, str]:
        """(name, rule) of the individual the robot addresses (module docstring)."""
        from hibridge.runtime.addressee import resolve_individual

        act = self._activity
        return resolve_individual(self.transcript[-WINDOW:], self.state.humans, self.robot,
                                  {h: a.seconds for h, a in act.items()},
                                  {h: a.last_turn for h, a in act.items()})

    def decide(self) -> Decision:
        """The decision for the current state (gate, behaviour model, addressee, latency)."""
        with self._lock:
            t_start = self.clock()
            x_raw = self.state.features()[None, :]
            with _PREDICT_LOCK:
                out = self.bundle.predict(x_raw)
            pred = out.behaviour
            proba = np.asarray(pred.proba, dtype=np.float64)[0]
            classes = self.bundle.classes
            ranking = tuple(top_k(proba, classes)[0])
            behaviour = ranking[0][0]
            leaf, addr_class = behaviour.split("|", 1) if "|" in behaviour else (behaviour, "")
            h = self.bundle.hierarchy
            heads: dict[str, dict[str, float]] = {}
            for head, p in pred.head_proba.items():
                kids = h.nodes[head].children if head in h.nodes else ()
                heads[head] = {h.nodes[c].label: float(p[0, i]) for i, c in enumerate(kids)}
            if addr_class == ALL:
                addressee, reason = ALL, "the model chose the whole group"
            elif addr_class == INDIVIDUAL and self.state.humans:
                addressee, reason = self.resolve_addressee()
            elif addr_class == INDIVIDUAL:
                addressee, reason = ALL, "nobody has joined yet, so the robot addresses everyone"
            else:  # a user hierarchy whose classes name participant slots (Leaf|part_2)
                names = self.participant_names()
                addressee = names.get(addr_class, addr_class)
                reason = f"named by the model's class ({addr_class})"
            latency = (self.clock() - t_start) * 1000.0
            explanation, expl_ms = None, None
            if self._surrogates is not None:
                t1 = self.clock()
                explanation = self._explain(x_raw, addressee, reason)
                expl_ms = (self.clock() - t1) * 1000.0
            p_speak = float(out.p_speak[0])
            d = Decision(
                after_turn=self.state.n_turns, p_speak=p_speak, speak=bool(out.speak[0]),
                threshold=float(self.bundle.threshold), top=ranking[:TOP_K],
                ranking=ranking, entropy=float(pred.entropy[0]),
                mutual_information=float(pred.mutual_information[0]), heads=heads,
                head_entropy={k: float(v[0]) for k, v in pred.head_entropy.items()},
                head_mutual_information={k: float(v[0])
                                         for k, v in pred.head_mutual_information.items()},
                behaviour=behaviour, leaf=leaf, addressee_class=addr_class,
                addressee=addressee, addressee_reason=reason, latency_ms=latency,
                explanation=explanation, explanation_ms=expl_ms)
            self.last_decision = d
            return d

    def participant_names(self) -> dict[str, str]:
        """Feature slot -> name (``part_1`` -> the first human), as explanations use."""
        out = {SPEAKER_VALUES[0]: self.robot}
        for k, name in enumerate(self.state.humans, start=1):
            out[SPEAKER_VALUES[k]] = name
        return out

    def _explain(self, x_raw: np.ndarray, addressee: str, reason: str) -> dict[str, Any]:
        from hibridge.explain import contrast, explain_features

        names = self.participant_names()
        slot = next((s for s, n in names.items() if n == addressee and s != "ROBOT"), None)
        rule = reason if slot is not None else None
        speakers = [t.speaker for t in self.transcript[-WINDOW:]]
        with _PREDICT_LOCK:
            expl = explain_features(x_raw[0], self.bundle, self._surrogates,
                                    speaker_list=speakers, names=names,
                                    after_turn=self.state.n_turns, addressee_slot=slot,
                                    addressee_rule=rule)
        c = contrast(expl, self._surrogates) if len(expl.decision.top) >= 2 else None
        narration = self._narrator.narrate(expl, c)
        return {"text": narration.text, "source": narration.source,
                "person": self._person_narrator.narrate(expl, c).text,
                "paths": expl.render_text(units=True),
                "gate_path": None if expl.gate_path is None
                else expl.gate_path.render_text(units=True)}

    def to_dict(self) -> dict[str, Any]:
        """Transcript + last decision (JSON-safe)."""
        with self._lock:
            return {
                "robot": self.robot, "participants": list(self.state.humans),
                "turns": [turn_to_dict(t) for t in self.transcript],
                "last_decision": None if self.last_decision is None
                else self.last_decision.to_dict(),
                "explanations": self.explains, "explain_reason": self.explain_reason,
            }


def turn_to_dict(t: Turn) -> dict[str, Any]:
    """A Turn as the canonical-table row (JSON-safe)."""
    return {"turn": t.turn, "speaker": t.speaker, "addressee": t.addressee,
            "dialogue_act": t.dialogue_act, "start": t.start, "end": t.end, "text": t.text}
