"""The offline template narrator: the paper's two-part explanation without an LLM.

Output (the headings are fixed; Appendix C's output form -- Appendix B's prompt spells them
"How the robot decided who to address?", the produced explanations use the "How did ..." form)::

    How did the robot decide who to address?
    The robot decided to address both participants because <reason> and <reason>.

    How did the robot decide what to say?
    The robot decided to continue the current topic by asking a follow-up question because ...

Which splits: the "who" part uses the paths of the addressee heads (heads choosing between ALL
and INDIVIDUAL or between people), the "what" part the paths of the dialogue-act heads; a flat
model's single path serves both, addressee-related features (addressees, graph edges,
in-degrees) going to "who" and the rest to "what". At most two splits per part, the most
*relevant* ones: relevance = the split's weighted impurity decrease in its tree (how much of the
tree's separating work it does, comparable across trees because it is normalised by the root's
sample count), ties broken by closeness to the root. Every phrase comes from a split on the path,
so the text mentions only features on the path; it never uses model labels (SPEAK, INITIATIVE,
RESPONSIVE, INDIVIDUAL, ALL, feature names) and calls participants as the user names them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from hibridge.explain.paths import (
    WHAT_HEADING,
    WHO_HEADING,
    DecisionPath,
    Explanation,
    Narration,
    PathStep,
    _secs,
)
from hibridge.features import SPEAKER_VALUES, WINDOW
from hibridge.taxonomy import ALL, INDIVIDUAL, INITIATIVE, LEAVES, LEVEL1, RESPONSIVE

#: Names that are positions, said as "the left participant".
_POSITIONS = frozenset({"left", "right", "middle", "centre", "center", "front", "back"})
_NUMBER_WORDS = ("one", "two", "three", "four", "five", "six", "seven")
_ORDINAL = {1: "first", 2: "second", 3: "third"}

_ACT_NOUN = {
    "Statement": "a statement",
    "Factual Question": "a factual question",
    "Opinion Question": "a question asking for an opinion",
    "Offer": "an offer",
    "Small Talk": "small talk",
    "Opinion": "an opinion",
    "Comment": "a comment",
    "Follow Up": "a follow-up question",
    "Positive Answer": "a positive answer",
    "Negative Answer": "a negative answer",
    "Other Answer": "an answer other than yes or no",
}

#: What the robot does, for each dialogue-act decision (leaves and first-level classes).
ACT_PHRASE = {
    "Question": "start a new topic by asking a question",
    "Statement": "start a new topic by making a statement",
    "Acknowledgement": "respond to what was just said without changing the topic",
    "Follow-up": "continue the current topic by asking a follow-up question",
    "Answer": "respond by answering the question",
    INITIATIVE: "start a new topic",
    RESPONSIVE: "continue the current topic",
}

_ACT_LABELS = frozenset(LEAVES) | frozenset(LEVEL1)


# --------------------------------------------------------------------------------------
# Words for people, turns and amounts
# --------------------------------------------------------------------------------------


def person(slot: str, names: dict[str, str] | None) -> str:
    """How the text calls the participant in feature slot ``slot``."""
    if slot == SPEAKER_VALUES[0]:
        return "the robot"
    name = (names or {}).get(slot)
    if name is None:
        k = int(slot.rsplit("_", 1)[1]) if slot.startswith("part_") else 0
        return f"the {_ORDINAL.get(k, 'other')} participant"
    if name.casefold() in _POSITIONS:
        return f"the {name} participant"
    return name


def _turns_ago(k: int) -> int:
    """Window position k (0 = oldest .. WINDOW-1 = most recent) -> turns ago (1 = the last)."""
    return WINDOW - k


def _turn_ref(k: int) -> str:
    n = _turns_ago(k)
    return "the last turn" if n == 1 else f"the turn {_NUMBER_WORDS[n - 1]} turns ago"


def _when(k: int) -> str:
    n = _turns_ago(k)
    return "just" if n == 1 else f"{_NUMBER_WORDS[n - 1]} turns ago"


def amount(z: float, more: str = "more", less: str = "less", same: str = "as much") -> str:
    """Words for a z-score: its sign and size relative to the training data."""
    if z >= 1.0:
        return f"much {more} than usual"
    if z >= 0.25:
        return f"{more} than usual"
    if z > -0.25:
        return f"about {same} as usual"
    if z > -1.0:
        return f"{less} than usual"
    return f"much {less} than usual"


def _seconds(s: float) -> str:
    return _secs(s)


# --------------------------------------------------------------------------------------
# Feature phrases
# --------------------------------------------------------------------------------------


def _parse(feature: str) -> tuple[str, list[str]]:
    """(family, arguments) of a feature name."""
    for fam in ("seq_chunk_utterance_type_", "seq_chunk_speaker_", "seq_chunk_addressee_"):
        if feature.startswith(fam):
            k, _, rest = feature[len(fam):].partition("_")
            return fam[len("seq_chunk_"):-1], [k, rest]
    for fam in ("seq_chunk_present_", "seq_chunk_duration_", "seq_chunk_silence_",
                "global_time_edge_", "global_in_degree_", "global_out_degree_"):
        if feature.startswith(fam):
            name = fam.replace("seq_chunk_", "").replace("global_", "").rstrip("_")
            return name, feature[len(fam):].split("_")
    return "unknown", [feature]


#: Feature families that are about whom people address (used for "who" in a flat model).
ADDRESSEE_FAMILIES = frozenset({"addressee", "time_edge", "in_degree"})


def family(feature: str) -> str:
    return _parse(feature)[0]


def phrase(step: PathStep, names: dict[str, str] | None = None,
           present: Sequence[float] | None = None) -> str:
    """A plain-language statement of what a split on the path says about this moment."""
    fam, args = _parse(step.feature)
    on = step.value > 0.5
    if fam == "speaker":
        k, slot = int(args[0]), args[1]
        who = person(slot, names)
        if who == "the robot":
            who = "the robot itself"
        if _turns_ago(k) == 1:
            return f"{who} had just spoken" if on else f"{who} had not just spoken"
        return (f"{who} spoke {_when(k)}" if on else f"{who} did not speak {_when(k)}")
    if fam == "addressee":
        k, target = int(args[0]), args[1]
        to = "the whole group" if target == ALL else person(target, names)
        return (f"{_turn_ref(k)} was addressed to {to}" if on
                else f"{_turn_ref(k)} was not addressed to {to}")
    if fam == "utterance_type":
        k, act = int(args[0]), args[1]
        noun = _ACT_NOUN.get(act, "that kind of utterance")
        return f"{_turn_ref(k)} was {noun}" if on else f"{_turn_ref(k)} was not {noun}"
    if fam == "present":
        n = _turns_ago(int(args[0]))
        return (f"the conversation had already gone on for at least {_NUMBER_WORDS[n - 1]} "
                f"turns" if on else
                f"the conversation had had fewer than {_NUMBER_WORDS[n - 1]} turns so far")
    if fam in ("duration", "silence"):
        k = int(args[0])
        if present is not None and k < len(present) and present[k] < 0.5:
            n = _turns_ago(k)
            return ("nobody had spoken yet" if n == 1
                    else f"there had not been {_NUMBER_WORDS[n - 1]} turns yet")
        how = amount(step.value, "longer", "shorter", "as long")
        if fam == "duration":
            return f"{_turn_ref(k)} was {how} ({_seconds(step.raw_value)})"
        return f"the pause before {_turn_ref(k)} was {how} ({_seconds(step.raw_value)})"
    if fam == "time_edge":
        i, j = (SPEAKER_VALUES[int(a)] for a in args)
        return (f"{person(i, names)} had spoken to {person(j, names)} {amount(step.value)} "
                f"({_seconds(step.raw_value)} in total)")
    if fam == "in_degree":
        who = person(SPEAKER_VALUES[int(args[0])], names)
        return (f"{who} had been addressed {amount(step.value)} "
                f"({_seconds(step.raw_value)} in total)")
    if fam == "out_degree":
        who = person(SPEAKER_VALUES[int(args[0])], names)
        return f"{who} had spoken {amount(step.value)} ({_seconds(step.raw_value)} in total)"
    return "of the recent course of the conversation"


def condition_phrase(step: PathStep, go_left: bool, names: dict[str, str] | None = None) -> str:
    """A hypothetical: what would have had to be true to go ``left``/``right`` at this split
    (used by contrastive explanations)."""
    fam, args = _parse(step.feature)
    if not step.numeric:
        want_on = not go_left  # one-hots split at 0.5: right = the feature is present
        hypo = PathStep(step.node, step.feature, 1.0 if want_on else 0.0, step.threshold,
                        1.0 if want_on else 0.0, step.raw_threshold, go_left, False)
        return phrase(hypo, names)
    bound = "at most" if go_left else "more than"
    t = _seconds(step.raw_threshold)
    if fam == "duration":
        return f"{_turn_ref(int(args[0]))} had lasted {bound} {t}"
    if fam == "silence":
        return f"the pause before {_turn_ref(int(args[0]))} had lasted {bound} {t}"
    if fam == "time_edge":
        i, j = (person(SPEAKER_VALUES[int(a)], names) for a in args)
        return f"{i} had spoken to {j} for {bound} {t} in total"
    if fam == "in_degree":
        return (f"{person(SPEAKER_VALUES[int(args[0])], names)} had been addressed for {bound} "
                f"{t} in total")
    if fam == "out_degree":
        return (f"{person(SPEAKER_VALUES[int(args[0])], names)} had spoken for {bound} {t} "
                f"in total")
    return f"the conversation had been different ({bound} {t})"


# --------------------------------------------------------------------------------------
# Decisions
# --------------------------------------------------------------------------------------


def _n_people(names: dict[str, str] | None) -> int:
    return sum(1 for s in (names or {}) if s != SPEAKER_VALUES[0])


def addressee_phrase(addressee: str, names: dict[str, str] | None = None) -> str:
    """``ALL`` -> "address both participants"; a slot -> "address the left participant"."""
    if addressee == ALL:
        n = _n_people(names)
        if n == 2:
            return "address both participants"
        if n == 3:
            return "address all three participants"
        return "address the whole group"
    if addressee == INDIVIDUAL:
        return "address one participant on their own"
    if addressee.startswith("part_"):
        return f"address {person(addressee, names)}"
    return f"address {addressee}"


def act_phrase(act: str) -> str:
    """A dialogue-act decision in natural words ("ask a question", "respond", ...)."""
    return ACT_PHRASE.get(act, "say something")


def decision_parts(behaviour: str) -> tuple[str, str]:
    """(act, addressee) of a joint class name ``Leaf|ADDRESSEE``."""
    act, _, addr = behaviour.partition("|")
    return act, addr


def is_addressee_head(path: DecisionPath, explanation: Explanation) -> bool:
    """A head that chooses whom to address (not a dialogue act)."""
    labels = set()
    head_p = explanation.extras.get("head_proba", {}) if explanation.extras else {}
    if path.head in head_p:
        labels = set(head_p[path.head])
    labels.add(path.choice)
    return not (labels & _ACT_LABELS)


# --------------------------------------------------------------------------------------
# The narrator
# --------------------------------------------------------------------------------------


def _ranked(steps: Iterable[PathStep]) -> list[PathStep]:
    return sorted(steps, key=lambda s: (-s.impurity_decrease, s.depth, s.node))


def _top(steps: Iterable[PathStep], k: int, used: set[str] | None = None) -> list[PathStep]:
    out: list[PathStep] = []
    seen = set(used or ())
    for s in _ranked(steps):
        if s.feature in seen:
            continue
        seen.add(s.feature)
        out.append(s)
        if len(out) == k:
            break
    return out


def _join(parts: Sequence[str]) -> str:
    if not parts:
        return ""
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " and " + parts[-1]


class TemplateNarrator:
    """Offline narrator (the default): deterministic, instant, no network.

    ``max_features`` is the number of splits per part (the paper's prompt: at most 2)."""

    source = "template"

    def __init__(self, max_features: int = 2):
        if max_features < 1:
            raise ValueError("max_features must be at least 1")
        self.max_features = max_features

    def select(self, explanation: Explanation) -> tuple[list[PathStep], list[PathStep]]:
        """The splits the two parts will mention: (who, what)."""
        k = self.max_features
        if explanation.flat:
            steps = list(explanation.paths[0].steps)
            who_pool = [s for s in steps if family(s.feature) in ADDRESSEE_FAMILIES]
            what_pool = [s for s in steps if family(s.feature) not in ADDRESSEE_FAMILIES]
            who = _top(who_pool, k)
            if len(who) < k:
                who += _top([s for s in steps if s not in who], k - len(who),
                            {s.feature for s in who})
            what = _top(what_pool, k, {s.feature for s in who})
            if len(what) < k:
                what += _top(steps, k - len(what), {s.feature for s in who + what})
            return who, what
        who_steps: list[PathStep] = []
        what_steps: list[PathStep] = []
        for p in explanation.paths:
            (who_steps if is_addressee_head(p, explanation) else what_steps).extend(p.steps)
        who = _top(who_steps, k)
        what = _top(what_steps, k)
        return who, what

    def _who_paths(self, explanation: Explanation) -> list[DecisionPath]:
        if explanation.flat:
            return list(explanation.paths)
        return [p for p in explanation.paths if is_addressee_head(p, explanation)]

    def _what_paths(self, explanation: Explanation) -> list[DecisionPath]:
        if explanation.flat:
            return list(explanation.paths)
        return [p for p in explanation.paths if not is_addressee_head(p, explanation)]

    def _sentence(self, decision: str, steps: Sequence[PathStep], paths: Sequence[DecisionPath],
                  explanation: Explanation) -> str:
        names = dict(explanation.participant_names)
        present = explanation.extras.get("present") if explanation.extras else None
        d = explanation.decision
        spoke = d.speak or d.p_speak != d.p_speak  # NaN p_speak = no gate: narrate the decision
        lead = "The robot decided to" if spoke else "Had it spoken, the robot would have decided to"
        reasons = [phrase(s, names, present) for s in steps]
        because = _join(reasons) if reasons else "this is its usual choice in situations like this"
        text = f"{lead} {decision} because {because}."
        if any(not p.agrees for p in paths):
            text += (" These reasons are only approximate: the simplified rules that describe "
                     "the robot's model would have chosen differently here.")
        return text

    def narrate(self, explanation: Explanation) -> Narration:
        act, addr = decision_parts(explanation.decision.behaviour)
        names = dict(explanation.participant_names)
        who_steps, what_steps = self.select(explanation)
        who = self._sentence(addressee_phrase(addr, names), who_steps,
                             self._who_paths(explanation), explanation)
        what = self._sentence(act_phrase(act), what_steps, self._what_paths(explanation),
                              explanation)
        text = f"{WHO_HEADING}\n{who}\n\n{WHAT_HEADING}\n{what}"
        return Narration(text=text, source=self.source)
