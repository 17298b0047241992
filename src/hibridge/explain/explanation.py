"""What an explanation says: the :class:`Decision`, the :class:`Explanation` (decision, the
decision paths of its heads, the participants) and the :class:`Narrator` protocol with its
:class:`Narration` (text + the facts and decision it states)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from hibridge._json import plain
from hibridge.explain.paths import DecisionPath, Fact


@dataclass(frozen=True)
class Decision:
    """What the robot decided at one decision point, with uncertainty.

    ``behaviour`` is the model's argmax joint class (e.g. ``Follow-up|ALL``); ``top`` the
    top-k classes with probabilities; ``entropy`` / ``mutual_information`` in nats
    (mutual information: the epistemic part; for a deterministic ensemble its members'
    disagreement, 0 for a single net).
    """

    p_speak: float
    speak: bool
    behaviour: str
    top: tuple[tuple[str, float], ...]
    entropy: float
    mutual_information: float
    threshold: float = 0.5

    def to_dict(self) -> dict[str, Any]:
        return {"p_speak": self.p_speak, "speak": self.speak, "threshold": self.threshold,
                "behaviour": self.behaviour,
                "top": [{"class": c, "probability": p} for c, p in self.top],
                "entropy": self.entropy, "mutual_information": self.mutual_information}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Decision:
        return cls(p_speak=float(d["p_speak"]), speak=bool(d["speak"]),
                   behaviour=str(d["behaviour"]),
                   top=tuple((str(t["class"]), float(t["probability"])) for t in d["top"]),
                   entropy=float(d["entropy"]), mutual_information=float(d["mutual_information"]),
                   threshold=float(d.get("threshold", 0.5)))


@dataclass(frozen=True)
class Explanation:
    """Everything needed to explain one decision: the decision, the surrogate paths of the heads
    along the model's predicted hierarchy path (root first), the speak gate's path, the recent
    speakers and how the user names the participants.

    ``participant_names`` maps feature slots (``ROBOT``, ``part_1``, ``part_2``, ``part_3``) to
    the names the user knows (``robot``, ``left``, ``right``); ``speaker_list`` is the speakers
    of the recent turns, oldest first, in those names (the paper's ``{speaker_list}``).
    """

    decision: Decision
    structure: str
    paths: tuple[DecisionPath, ...]
    speaker_list: tuple[str, ...]
    participant_names: Mapping[str, str]
    gate_path: DecisionPath | None = None
    conversation_id: str | None = None
    after_turn: int | None = None
    #: Context for narrators: head probabilities, joint probabilities, the RAW features ``x``.
    extras: Mapping[str, Any] = field(default_factory=dict)
    #: For an INDIVIDUAL decision: the person the robot addresses (feature slot, e.g.
    #: ``part_2``) and the rule that chose them (hibridge.runtime.addressee), as the runtime
    #: resolves it; None otherwise or when unknown.
    addressee_slot: str | None = None
    addressee_rule: str | None = None

    @property
    def flat(self) -> bool:
        """A flat model has one head deciding addressee and act at once."""
        return len(self.paths) == 1 and "|" in self.paths[0].choice

    def render_text(self, units: bool = True) -> str:
        """The behaviour paths in the paper's Appendix C format (blank line between heads); a
        flat model's single path has no ``Decision path for head`` line, as in the paper."""
        flat = self.flat
        return "\n\n".join(p.render_text(units=units, header=not flat) for p in self.paths)

    def name(self, slot: str) -> str:
        """The user's name for a feature slot (``part_1`` -> ``left``)."""
        return self.participant_names.get(slot, slot)

    def to_dict(self) -> dict[str, Any]:
        return {
            "conversation_id": self.conversation_id, "after_turn": self.after_turn,
            "structure": self.structure, "decision": self.decision.to_dict(),
            "paths": [p.to_dict() for p in self.paths],
            "gate_path": None if self.gate_path is None else self.gate_path.to_dict(),
            "speaker_list": list(self.speaker_list),
            "participant_names": dict(self.participant_names),
            "extras": plain(self.extras),
            "addressee_slot": self.addressee_slot, "addressee_rule": self.addressee_rule,
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Explanation:
        gp = d.get("gate_path")
        return cls(decision=Decision.from_dict(d["decision"]), structure=str(d["structure"]),
                   paths=tuple(DecisionPath.from_dict(p) for p in d["paths"]),
                   speaker_list=tuple(d.get("speaker_list", ())),
                   participant_names=dict(d.get("participant_names", {})),
                   gate_path=None if gp is None else DecisionPath.from_dict(gp),
                   conversation_id=d.get("conversation_id"), after_turn=d.get("after_turn"),
                   extras=dict(d.get("extras", {})),
                   addressee_slot=d.get("addressee_slot"),
                   addressee_rule=d.get("addressee_rule"))


# --------------------------------------------------------------------------------------
# Narrators
# --------------------------------------------------------------------------------------

#: The two mandated headings of every narration (Appendix C's output form; Appendix B's prompt
#: spells them "How the robot decided who to address?", we output the "How did ..." form).
WHO_HEADING = "How did the robot decide who to address?"
WHAT_HEADING = "How did the robot decide what to say?"


@dataclass(frozen=True)
class Narration:
    """A natural-language explanation. ``source`` names the narrator that produced it
    (``template``, ``llm``); ``fallback_reason`` says why a fallback narrator was used."""

    text: str
    source: str
    fallback_reason: str | None = None
    #: The facts the text states (structured, so tests can check them against the data).
    facts: tuple[Fact, ...] = ()
    #: The decision the text states: joint class, whether the robot speaks, and whom it
    #: addresses (a person's name, or ALL).
    stated: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "source": self.source, "fallback_reason": self.fallback_reason,
                "facts": [f.to_dict() for f in self.facts], "stated": dict(self.stated)}


@runtime_checkable
class Narrator(Protocol):
    """Turns an :class:`Explanation` into the paper's two-part text."""

    def narrate(self, explanation: Explanation) -> Narration:
        ...
