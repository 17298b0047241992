"""Utterance generation (the paper's Step 7): the behaviour model chose a dialogue act (leaf)
and an addressee; a generator turns them into what the robot says.

``TemplateGenerator`` (offline default) has templates per scenario (``mall``, ``clinic``,
``moderator``, ``generic``) and leaf; ``{to}`` is the addressee's name for an INDIVIDUAL
address and "both of you" / "all of you" / "everyone" for the group, ``{To}`` the same
capitalised. Templates rotate so the robot does not repeat itself. Each template carries the
fine dialogue act it performs, which is fed back into the conversation state.

``LLMGenerator`` prompts an OpenAI-compatible model with the predicted dialogue act, the
selected addressee and the list of current speakers; for an individual address it lets the
model resolve the person from the speakers (as in the paper), and falls back to the
templates on any failure.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from hibridge._text import unquote
from hibridge.data.schema import Turn
from hibridge.errors import ConfigError, HibridgeError
from hibridge.llm import ChatBackend
from hibridge.simulation.scenarios import SCENARIOS as SIMULATED_SCENARIOS
from hibridge.taxonomy import ALL, FINE_TO_LEAF, INDIVIDUAL, LEAVES

#: The simulator's scenarios and a generic one (one list: ``hibridge.simulation.scenarios``).
SCENARIOS: tuple[str, ...] = (*SIMULATED_SCENARIOS, "generic")

_T = tuple[tuple[str, str], ...]  # (fine act, template)

# Templates: ``{V}, `` at the start is a leading vocative ("Alice, ..."), ``, {v}`` before
# the final punctuation a trailing one ("..., Alice."). Without a usable name the vocative is
# dropped; for the group a trailing vocative becomes "both of you" / "all of you" and a
# leading one is dropped (the robot's gaze already takes in the group).
_TEMPLATES: dict[str, dict[str, _T]] = {
    "mall": {
        "Question": (("Factual Question", "{V}, quiz time! What is the capital of Japan?"),
                     ("Opinion Question", "What do you think about the new cinema, {v}?"),
                     ("Offer", "Would you like me to show you the way to a shop, {v}?"),
                     ("Small Talk", "Are you enjoying your visit to the mall, {v}?")),
        "Statement": (("Statement", "{V}, today the bookshop has a special offer on "
                                    "everything."),
                      ("Statement", "I can give directions, quizzes and jokes, {v}.")),
        "Acknowledgement": (("Comment", "I see, thank you, {v}."),
                            ("Opinion", "That sounds like a great idea, {v}.")),
        "Follow-up": (("Follow Up", "Can you tell me more about that, {v}?"),
                      ("Follow Up", "And what do you think, {v}?")),
        "Answer": (("Positive Answer", "Yes, that is right, {v}."),
                   ("Other Answer", "I am not sure about that, {v}, but I can find out.")),
    },
    "clinic": {
        "Question": (("Factual Question", "Do you have your appointment letter with you, "
                                          "{v}?"),
                     ("Opinion Question", "How are you feeling today, {v}?"),
                     ("Offer", "Shall I show you where the waiting room is, {v}?")),
        "Statement": (("Statement", "{V}, the doctor will come and get you when it is your "
                                    "turn."),
                      ("Statement", "I can answer questions about the hospital and your "
                                    "appointment, {v}.")),
        "Acknowledgement": (("Comment", "I understand, thank you, {v}."),
                            ("Opinion", "I am glad to hear that, {v}.")),
        "Follow-up": (("Follow Up", "Is there anything else I can help you with, {v}?"),
                      ("Follow Up", "Could you tell me a little more, {v}?")),
        "Answer": (("Positive Answer", "Yes, that is right, {v}."),
                   ("Other Answer", "I am not sure about that, {v}, but I can find out.")),
    },
    "moderator": {
        "Question": (("Opinion Question", "What is your view on the rent, {v}?"),
                     ("Factual Question", "Who should take care of the bills, {v}?"),
                     ("Offer", "Shall we move on to the deposit, {v}?")),
        "Statement": (("Statement", "We still have to decide about the cleaning rota, {v}."),
                      ("Statement", "{V}, your task is to agree how and at what price to "
                                    "sublet the rooms.")),
        "Acknowledgement": (("Opinion", "Good point, {v}."),
                            ("Comment", "Thank you for sharing, {v}.")),
        "Follow-up": (("Follow Up", "Can you explain why, {v}?"),
                      ("Follow Up", "What would you offer instead, {v}?")),
        "Answer": (("Positive Answer", "Yes, we agreed on that, {v}."),
                   ("Other Answer", "I am not sure, {v}; let us check the notes together.")),
    },
    "tutor": {
        "Question": (("Factual Question", "{V}, what comes after the first step?"),
                     ("Opinion Question", "What did you find hardest about this, {v}?"),
                     ("Offer", "Would you like a hint, {v}?")),
        "Statement": (("Statement", "Let me explain that step again, {v}."),
                      ("Statement", "{V}, remember to check your answer by working "
                                    "backwards.")),
        "Acknowledgement": (("Opinion", "Good thinking, {v}."),
                            ("Comment", "I see, thank you, {v}.")),
        "Follow-up": (("Follow Up", "How did you get that, {v}?"),
                      ("Follow Up", "Can you say why, {v}?")),
        "Answer": (("Positive Answer", "Yes, exactly, {v}."),
                   ("Other Answer", "It depends on the numbers, {v}; let us try one.")),
    },
    "guide": {
        "Question": (("Opinion Question", "What do you think of this painting, {v}?"),
                     ("Factual Question", "{V}, can you guess in which century this vase was "
                                          "made?"),
                     ("Offer", "Shall we move on to the next room, {v}?")),
        "Statement": (("Statement", "This portrait was painted in the sixteenth century, {v}."),
                      ("Statement", "{V}, in the next room you can see more works like this "
                                    "one.")),
        "Acknowledgement": (("Opinion", "I like that way of seeing it, {v}."),
                            ("Comment", "I see, thank you, {v}.")),
        "Follow-up": (("Follow Up", "What makes you say that, {v}?"),
                      ("Follow Up", "And what do you notice in the colours, {v}?")),
        "Answer": (("Positive Answer", "Yes, exactly, {v}."),
                   ("Other Answer", "I am not sure about that, {v}, but the guidebook at the "
                                    "desk will say.")),
    },
    "generic": {
        "Question": (("Opinion Question", "What do you think, {v}?"),
                     ("Factual Question", "Can you tell me a bit about yourself, {v}?"),
                     ("Offer", "Would you like me to help with anything, {v}?")),
        "Statement": (("Statement", "I am here to help with your questions, {v}."),
                      ("Statement", "{V}, you can ask me anything about this place.")),
        "Acknowledgement": (("Comment", "I see, thank you, {v}."),
                            ("Opinion", "That sounds good, {v}.")),
        "Follow-up": (("Follow Up", "Could you tell me more, {v}?"),
                      ("Follow Up", "What do you mean by that, {v}?")),
        "Answer": (("Positive Answer", "Yes, that is right, {v}."),
                   ("Other Answer", "I am not sure about that, {v}, but I can find out.")),
    },
}
assert all(set(v) == set(LEAVES) for v in _TEMPLATES.values())
assert all(FINE_TO_LEAF[a] == leaf for v in _TEMPLATES.values() for leaf, ts in v.items()
           for a, _ in ts)

# -- answers to questions --------------------------------------------------------------------


@dataclass(frozen=True)
class Fact:
    """Something the scenario knows: ``keywords`` (regular expressions, matched on the
    lower-cased question; the score is how many match), ``answers`` (phrasings, used in
    turn) and ``requires`` (expressions that must all match too)."""

    topic: str
    keywords: tuple[str, ...]
    answers: tuple[str, ...]
    requires: tuple[str, ...] = ()

    def score(self, text: str) -> int:
        if not all(re.search(r, text) for r in self.requires):
            return 0
        hits = sum(len({m.group(0) for m in re.finditer(k, text)}) for k in self.keywords)
        return hits + len(self.requires) if hits else 0


#: The SPRING hospital facts (what the robot says in the corpus's memory clinic dialogues);
#: the ``clinic`` scenario answers with them. Most specific topics first (ties keep order).
HOSPITAL_FACTS: tuple[Fact, ...] = (
    Fact("cafeteria hours", (r"\b(open|close|closed|opening|hours)\b",),
         ("The cafeteria is open from 11 AM to 3 PM.",
          "The cafeteria opens at 11 AM and closes at 3 PM."),
         requires=(r"\b(cafeteria|canteen|eat|food|lunch|restaurant)\b",)),
    Fact("menu", (r"\bmenu\b", r"\btoday'?s (lunch|meal|dish)\b", r"\bwhat'?s for lunch\b"),
         ("Today we have an endive salad to start, then a ham and cheese escalope with "
          "mashed potato, and a fruit compote for dessert.",
          "Today's menu is an endive salad, a ham and cheese escalope with mashed potato, "
          "and a fruit compote.")),
    Fact("drinks", (r"\b(coffee|tea|hot chocolate|drink|drinks|water|thirsty|vending|"
                    r"machine|coca|cola)\b",),
         ("There's a coffee machine in the hallway entrance, and the cafeteria on the ground "
          "floor serves hot and cold drinks.",
          "You can get a drink from the coffee machine in the hallway entrance or at the "
          "cafeteria on the ground floor.")),
    Fact("meals", (r"\b(cafeteria|canteen|restaurant|bar|eat|eating|food|meal|hungry|lunch|"
                   r"snack|sandwich|sandwiches|breakfast|croissant)\b",),
         ("There's a cafeteria on the ground floor, near the courtyard. You can order hot or "
          "cold sandwiches as well as drinks.",
          "The cafeteria is on the ground floor, near the courtyard. Lunch is offered at "
          "midday if you have afternoon appointments.")),
    Fact("toilets", (r"\b(toilet|toilets|restroom|restrooms|bathroom|loo|wc|lavatory)\b",),
         ("The toilets are down the corridor at the end of the room, the second door on the "
          "right.",
          "Go to the corridor at the end of the room: the toilets are the second door on the "
          "right.")),
    Fact("lifts", (r"\b(lift|lifts|elevator|elevators|upstairs|next floor|stairs)\b",),
         ("The lifts are at the entrance, on the left.",
          "You will find the lifts on the left at the entrance.")),
    Fact("room 17", (r"\broom (17|seventeen)\b",),
         ("Room 17 is on the second floor: go to the counter on the left and a nurse will "
          "take care of you.",
          "Take the lift to the second floor; room 17 is by the counter on the left.")),
    Fact("rheumatology", (r"\brheumatolog",),
         ("The rheumatology department is on the second floor. You can take the lift or the "
          "stairs.",
          "Rheumatology is on the second floor; the lifts are at the entrance on the left.")),
    Fact("geriatric ward", (r"\b(geriatric|geriatrics|ward|department|consultation room)\b",),
         ("Enter the second building behind you; then it's the second door on the left.",
          "It is in the second building behind you, the second door on the left.")),
    Fact("appointment time", (r"\b(appointment|consultation|doctor|nurse)\b",),
         ("I cannot see the appointment times, but the reception just behind me can tell "
          "you.",
          "The reception just behind me has the appointment times; take a ticket on your "
          "right."), requires=(r"\b(what time|when)\b",)),
    Fact("appointments", (r"\b(appointment|appointments|consultation|schedule|doctor|"
                          r"geriatrician|neuropsychologist|how does it work)\b",),
         ("You will see several health professionals: first a nurse, then a "
          "neuropsychologist, then a geriatrician, who will suggest a follow-up.",
          "There are at least three appointments: a nurse, a neuropsychologist and then a "
          "geriatrician.")),
    Fact("reception", (r"\b(reception|information|informations|ticket|register)\b",),
         ("The reception is just behind me. Remember to take a ticket on your right.",
          "Just behind me is the reception; please take a ticket on your right.")),
    Fact("waiting", (r"\b(wait|waiting|my turn|our turn|how long)\b",),
         ("The doctor will come and get you when it's your turn.",
          "Please wait here; the doctor will come and get you when it's your turn.")),
)

#: A few mall facts (the simulator's mall).
MALL_FACTS: tuple[Fact, ...] = (
    Fact("toilets", (r"\b(toilet|toilets|restroom|restrooms|bathroom|loo|wc)\b",),
         ("The toilets are on the ground floor, next to the information desk.",
          "You will find the toilets next to the information desk on the ground floor.")),
    Fact("pharmacy", (r"\bpharmacy\b",),
         ("The pharmacy is on the first floor, next to the escalators.",
          "Take the escalators to the first floor; the pharmacy is right there.")),
    Fact("food", (r"\b(food|eat|restaurant|cafe|coffee|hungry|lunch|bakery)\b",),
         ("The food court is on the second floor, past the fountain.",
          "Go past the fountain and up to the second floor for the food court.")),
    Fact("bank", (r"\b(bank|cash|atm|money)\b",),
         ("The bank is on the ground floor, by the main entrance.",
          "There is a bank with a cash machine by the main entrance.")),
    Fact("cinema", (r"\bcinema\b",),
         ("The cinema is on the third floor.", "Take the lift to the third floor for the "
                                                "cinema.")),
)

SCENARIO_FACTS: dict[str, tuple[Fact, ...]] = {
    "mall": MALL_FACTS, "clinic": HOSPITAL_FACTS, "moderator": (), "generic": (),
}

QUESTION_ACTS = frozenset({"Factual Question", "Opinion Question", "Offer", "Small Talk",
                           "Follow Up"})
_AUX_START = re.compile(r"^(is|are|am|was|were|do|does|did|can|could|will|would|shall|should|"
                        r"may|might|have|has)\b")
_WH_ANY = re.compile(r"\b(what|where|when|who|which|how|why)\b")
_NOT_SURE = ("I am not sure about that, {v}; I will find out for you.",
             "I don't know that yet, {v}, but I will find out.")


def find_fact(text: str, facts: Sequence[Fact]) -> Fact | None:
    """The fact whose keywords match ``text`` best (None when none matches)."""
    t = " ".join(text.lower().replace("’", "'").split())
    best, best_score = None, 0
    for f in facts:
        sc = f.score(t)
        if sc > best_score:
            best, best_score = f, sc
    return best


def pending_question(history: Sequence[Turn], robot: str, addressee: str | None = None,
                     window: int = 6) -> Turn | None:
    """The most recent human question to the robot in the last ``window`` turns that the
    robot has not answered yet (a question by ``addressee`` is preferred when given). A
    question to the robot is one addressed to it, to the group or to nobody known; one put
    to another person is theirs to answer."""
    found: list[Turn] = []
    for t in reversed(history[-window:]):
        if t.speaker == robot:
            if FINE_TO_LEAF.get(t.dialogue_act) == "Answer":
                break  # everything before was answered
            continue
        if t.addressee not in (robot, ALL, None):
            continue
        if t.dialogue_act in QUESTION_ACTS or t.text.rstrip().endswith("?"):
            found.append(t)
    if addressee not in (None, ALL):
        for t in found:
            if t.speaker == addressee:
                return t
    return found[0] if found else None


def _topic_text(question: Turn, history: Sequence[Turn], facts: Sequence[Fact],
                robot: str) -> Fact | None:
    """The fact a question asks about; an elliptical follow-up ("and where is it?") takes
    its topic from the turns just before it."""
    f = find_fact(question.text, facts)
    if f is not None:
        return f
    words = question.text.lower().split()
    elliptical = question.dialogue_act == "Follow Up" or (
        len(words) <= 7 and re.search(r"\b(it|there|that|they|them|this|one)\b",
                                      " ".join(words)) is not None)
    if not elliptical:
        return None
    idx = next((i for i in range(len(history) - 1, -1, -1) if history[i] is question), None)
    before = history[:idx] if idx is not None else history
    recent = list(reversed(before[-4:]))
    # what people said first, then the robot's own statements and answers (not its questions)
    context = [t for t in recent if t.speaker != robot] + [
        t for t in recent if t.speaker == robot and t.dialogue_act not in QUESTION_ACTS]
    for t in context:
        f = find_fact(f"{t.text} {question.text}", facts)
        if f is not None:
            return f
    return None


# -- names ---------------------------------------------------------------------------------

#: Participant labels that are roles or slots, not names, so the robot does not say them.
ROLE_LABELS = frozenset({
    "com", "pat", "patient", "companion", "left", "right", "middle", "centre", "center",
    "user", "human", "person", "speaker", "visitor", "guest", "someone", "unknown", "robot",
    "customer", "client", "moderator", "participant", "me", "you",
})
_SLOT = re.compile(r"^(p|part|participant|speaker|spk|user|human|person|guest|visitor|s)"
                   r"[ _-]?\d+$", re.I)


def vocative(name: str) -> str | None:
    """How the robot calls ``name``: the name capitalised ("alice" -> "Alice"), or None for
    a role or slot label ("Com", "left", "part_2", "B") that is not a person's name."""
    n = name.strip()
    if (len(n) < 2 or n.lower() in ROLE_LABELS or _SLOT.match(n)
            or not re.fullmatch(r"[^\W\d_][\w'\- .]*", n)):
        return None
    return n[:1].upper() + n[1:]


def render(template: str, addressee: str, n_people: int) -> str:
    """Fill a template's vocative slots (see ``_TEMPLATES``) for ``addressee``."""
    if addressee == ALL:
        lead, trail = None, group_phrase(n_people)
    else:
        lead = trail = vocative(addressee)
    text = template
    if "{V}" in text:
        if lead:
            text = text.replace("{V}", lead)
        else:
            text = text.replace("{V}, ", "").replace("{V} ", "").replace("{V}", "")
            text = text[:1].upper() + text[1:]
    if "{v}" in text:
        text = text.replace("{v}", trail) if trail else re.sub(r",? \{v\}", "", text)
    return text


def _first_lower(text: str) -> str:
    return text if text[:2] in ("I ", "I'") else text[:1].lower() + text[1:]


@dataclass(frozen=True)
class GenerationRequest:
    """What to say: ``leaf`` (Question, Statement, ...), ``addressee_class`` (ALL or
    INDIVIDUAL), the selected ``addressee`` (a name or ALL), the current human ``speakers``
    and the transcript so far."""

    leaf: str
    addressee_class: str
    addressee: str
    speakers: tuple[str, ...]
    history: tuple[Turn, ...] = ()
    robot: str = "robot"
    scenario: str = "generic"


@dataclass(frozen=True)
class Generated:
    """The robot's utterance; ``dialogue_act`` is the fine act it performs (fed back into the
    state), ``addressee`` a name or ALL (an LLM may re-resolve an individual addressee)."""

    text: str
    dialogue_act: str
    addressee: str
    source: str = "templates"
    fallback_reason: str | None = None


@runtime_checkable
class Generator(Protocol):
    def generate(self, request: GenerationRequest) -> Generated: ...


def group_phrase(n_people: int) -> str:
    """How the robot addresses the whole group."""
    return {2: "both of you", 3: "all of you"}.get(n_people, "everyone")


def _check(request: GenerationRequest) -> None:
    if request.leaf not in LEAVES:
        raise ConfigError(f"unknown dialogue act {request.leaf!r}; expected one of "
                          f"{', '.join(LEAVES)}")
    if request.addressee_class not in (ALL, INDIVIDUAL):
        raise ConfigError(f"unknown addressee class {request.addressee_class!r}")


@dataclass
class TemplateGenerator:
    """Offline generator: templates per (scenario, leaf) that fit what was said.

    - An **Answer** answers the pending question (``pending_question``): small talk gets a
      social reply, an offer a polite decline, an opinion question an opinion, and a factual
      question or follow-up the scenario's fact about its topic (``SCENARIO_FACTS``, matched
      by keywords, an elliptical follow-up taking the topic from the turns before) — "Yes."
      first for a yes/no question — or, when the scenario does not know, that the robot will
      find out. "Yes, that is right" is only said when no question is pending.
    - The addressee is called by name only when the name is a person's name (``vocative``),
      capitalised; the group by "both of you" / "all of you".
    - The same leaf never produces the same sentence twice in a row (templates rotate; a
      repeated fact is rephrased)."""

    scenario: str = "generic"
    _next: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    _last: dict[tuple[str, str], str] = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {self.scenario!r}; choose one of "
                              f"{', '.join(SCENARIOS)}")

    source = "templates"

    def state(self) -> dict[str, Any]:
        """The template rotation (JSON-safe): what a session rebuilt after a restart must get
        back (:meth:`restore`), since the robot's next sentence, and so its turn's duration
        and the features after it, depend on it."""
        with self._lock:
            return {"next": [[s, leaf, i] for (s, leaf), i in self._next.items()],
                    "last": [[s, leaf, t] for (s, leaf), t in self._last.items()]}

    def restore(self, state: dict[str, Any] | None) -> None:
        """Set the rotation saved by :meth:`state` (None or {}: a fresh generator)."""
        state = state or {}
        with self._lock:
            self._next = {(str(s), str(leaf)): int(i) for s, leaf, i in state.get("next", ())}
            self._last = {(str(s), str(leaf)): str(t) for s, leaf, t in state.get("last", ())}

    def _turn(self, key: tuple[str, str], n: int) -> int:
        i = self._next.get(key, 0)
        self._next[key] = i + 1
        return i % n if n else 0

    def _answer(self, request: GenerationRequest, scenario: str, n: int
                ) -> list[tuple[str, str]] | None:
        """Candidate (act, text) answers to the pending question, best first (None: no
        question is pending)."""
        q = pending_question(request.history, request.robot, request.addressee)
        if q is None:
            return None
        to = request.addressee
        t = " ".join(q.text.lower().split())
        if q.dialogue_act == "Small Talk":
            return [("Positive Answer", render(x, to, n)) for x in
                    ("I am very well, thank you, {v}.", "I am fine, thank you for asking, {v}.")]
        if q.dialogue_act == "Offer" and not _WH_ANY.search(t):
            return [("Negative Answer", render(x, to, n)) for x in
                    ("No, thank you, {v}; that is kind of you.", "That is kind, but no, "
                     "thank you, {v}.")]
        if q.dialogue_act == "Opinion Question":
            return [("Other Answer", render(x, to, n)) for x in
                    ("I think it is a good idea, {v}, but you know best.",
                     "It sounds reasonable to me, {v}.")]
        fact = _topic_text(q, request.history, SCENARIO_FACTS.get(scenario, ()),
                           request.robot)
        if fact is None:
            return [("Other Answer", render(x, to, n)) for x in _NOT_SURE]
        yes_no = bool(_AUX_START.match(t)) and not _WH_ANY.search(t.split("?")[0][:40])
        voc = vocative(to) if to != ALL else None
        out = []
        for a in fact.answers:
            body = f"Yes. {a}" if yes_no else a
            if voc:
                body = f"{voc}, {_first_lower(body)}"
            out.append(("Positive Answer", body))
        return out

    def generate(self, request: GenerationRequest) -> Generated:
        _check(request)
        scenario = request.scenario if request.scenario in SCENARIOS else self.scenario
        n = len(request.speakers)
        key = (scenario, request.leaf)
        with self._lock:
            candidates: list[tuple[str, str]] | None = None
            if request.leaf == "Answer":
                candidates = self._answer(request, scenario, n)
            if candidates is None:
                options = [(a, tpl) for a, tpl in _TEMPLATES[scenario][request.leaf]]
                if request.leaf == "Answer" and not pending_question(
                        request.history, request.robot):
                    # nothing was asked: a fact the last human turn mentions, if any
                    last = next((t for t in reversed(request.history)
                                 if t.speaker != request.robot), None)
                    fact = None if last is None else find_fact(
                        last.text, SCENARIO_FACTS.get(scenario, ()))
                    if fact is not None:
                        options = [("Positive Answer", a) for a in fact.answers]
                i = self._turn(key, len(options))
                options = options[i:] + options[:i]
                candidates = [(a, render(tpl, request.addressee, n)) for a, tpl in options]
            last_text = self._last.get(key)
            act, text = next(((a, x) for a, x in candidates if x != last_text), candidates[0])
            if text == last_text:  # a single phrasing: say so instead of repeating it
                text = "As I said, " + _first_lower(text)
            self._last[key] = text
        return Generated(text, act, request.addressee, "templates")

# --------------------------------------------------------------------------------------
# LLM generation
# --------------------------------------------------------------------------------------

_LEAF_MEANING = {
    "Question": "ask a question (a factual or opinion question, an offer or small talk)",
    "Statement": "make a statement that gives new information",
    "Acknowledgement": "acknowledge what was said (a short comment or an opinion)",
    "Follow-up": "follow up on what was just said (ask for more or clarify)",
    "Answer": "answer the question that was asked",
}
#: Fine act used for an LLM utterance of each leaf (the feature state needs a fine act).
LEAF_DEFAULT_ACT = {"Question": "Factual Question", "Statement": "Statement",
                    "Acknowledgement": "Comment", "Follow-up": "Follow Up",
                    "Answer": "Other Answer"}
_SCENARIO_CONTEXT = {
    "mall": "a shopping mall, where you give directions, quizzes and small talk",
    "clinic": "a memory clinic waiting room, where you answer patients' questions",
    "moderator": "a group discussion you moderate, making sure everyone takes part",
    "tutor": "a study group you tutor, helping the students work the problems out themselves",
    "guide": "a museum, where you guide a small group of visitors through the exhibits",
    "generic": "a group conversation",
}
assert set(_SCENARIO_CONTEXT) == set(SCENARIOS), "every scenario needs its LLM context line"
LLM_HISTORY = 10
#: Longest LLM utterance spoken (about 100 words); a longer reply falls back to the templates.
MAX_LLM_UTTERANCE_CHARS = 600
# a labelled line of the reply, markdown allowed: "ADDRESSEE: x", "**UTTERANCE:** y"
_LABEL = re.compile(r"^[\s*_`#>-]*(ADDRESSEE|UTTERANCE)[\s*_`]*:[\s*_`]*(.*)$", re.I)
_ANY_LABEL = re.compile(r"^[\s*_`#>-]*[A-Za-z][A-Za-z ]{0,24}[*_`]*:(\s|$)")


class LLMGenerator:
    """Prompts an LLM with the dialogue act, the addressee and the current speakers (paper
    Step 7); falls back to ``TemplateGenerator`` on any failure."""

    source = "llm"

    def __init__(self, client: ChatBackend, fallback: TemplateGenerator | None = None,
                 max_tokens: int = 80, temperature: float = 0.7):
        self.client = client
        self.fallback = fallback or TemplateGenerator()
        self.max_tokens = max_tokens
        self.temperature = temperature

    def state(self) -> dict[str, Any]:
        """The fallback templates' rotation (the LLM itself keeps no state)."""
        return self.fallback.state()

    def restore(self, state: dict[str, Any] | None) -> None:
        self.fallback.restore(state)

    def messages(self, r: GenerationRequest) -> list[dict[str, str]]:
        transcript = "\n".join(f"{t.speaker}: {t.text}" for t in r.history[-LLM_HISTORY:]
                               if t.text) or "(nothing yet)"
        speakers = ", ".join(r.speakers) or "(unknown)"
        if r.addressee == ALL:
            who = "the whole group"
            resolve = "Reply with ADDRESSEE: ALL."
        else:
            who = f"one individual from the current speakers ({speakers}); the dialogue " \
                  f"manager suggests {r.addressee}"
            resolve = ("Choose the individual you address from the current speakers and give "
                       "their name after ADDRESSEE:.")
        context = _SCENARIO_CONTEXT.get(r.scenario, _SCENARIO_CONTEXT["generic"])
        system = (f"You are {r.robot}, a social robot in {context}. Speak in one short, "
                  f"natural sentence or two. Do not describe actions.")
        user = (f"Conversation so far:\n{transcript}\n\nCurrent speakers: {speakers}\n"
                f"Dialogue act: {r.leaf} — {_LEAF_MEANING[r.leaf]}.\nAddressee: {who}.\n"
                f"{resolve}\nAnswer in exactly two lines:\nADDRESSEE: <name or ALL>\n"
                f"UTTERANCE: <what you say>")
        return [{"role": "system", "content": system}, {"role": "user", "content": user}]

    def parse(self, reply: str, r: GenerationRequest) -> tuple[str, str]:
        """(addressee, text) from the model's two-line reply; ValueError if malformed.

        The lines may come in either order and in markdown (``**UTTERANCE:** ...``); the
        utterance ends at the next labelled or blank line, so a trailing note the model adds
        is not spoken. An individual address to someone who is not a current speaker, whom
        the utterance names, is refused: the robot would call the person by a wrong name."""
        lines = reply.splitlines()
        addr_line = next((m for m in map(_LABEL.match, lines)
                          if m and m.group(1).upper() == "ADDRESSEE"), None)
        i = next((k for k, ln in enumerate(lines)
                  if (m := _LABEL.match(ln)) and m.group(1).upper() == "UTTERANCE"), None)
        if i is None:
            raise ValueError(f"no UTTERANCE line in {reply.strip()[:80]!r}")
        body = [_LABEL.match(lines[i]).group(2)]  # type: ignore[union-attr]
        for ln in lines[i + 1:]:
            if not ln.strip() or _ANY_LABEL.match(ln):
                break
            body.append(ln)
        text = unquote(" ".join(" ".join(body).split()))
        if not text:
            raise ValueError(f"no UTTERANCE line in {reply.strip()[:80]!r}")
        if len(text) > MAX_LLM_UTTERANCE_CHARS:
            raise ValueError(f"the utterance is {len(text)} characters long (at most "
                             f"{MAX_LLM_UTTERANCE_CHARS})")
        addressee = r.addressee
        if r.addressee != ALL and addr_line is not None:
            from hibridge.runtime.perception import cased_text, name_spans

            name = unquote(addr_line.group(2)).rstrip(".").strip()
            lookup = {s.lower(): s for s in r.speakers}
            if name.lower() in lookup:
                addressee = lookup[name.lower()]
            elif name and name.upper() != ALL and name_spans(cased_text(text), name):
                raise ValueError(f"the utterance addresses {name!r}, who is not one of the "
                                 f"current speakers ({', '.join(r.speakers) or 'none'})")
        return addressee, text

    def generate(self, request: GenerationRequest) -> Generated:
        _check(request)
        try:
            reply = self.client.chat(self.messages(request), temperature=self.temperature,
                                     max_tokens=self.max_tokens)
            addressee, text = self.parse(reply, request)
        except (HibridgeError, ValueError, OSError) as e:
            fb = self.fallback.generate(request)
            return Generated(fb.text, fb.dialogue_act, fb.addressee, fb.source,
                             f"LLM generation failed ({e}); used the templates")
        return Generated(text, fine_act_of(text, request), addressee, "llm")


def fine_act_of(text: str, request: GenerationRequest) -> str:
    """The fine act of a generated utterance: the rule-based perception's label when it falls
    in the requested leaf, else the leaf's default (``LEAF_DEFAULT_ACT``)."""
    from hibridge.runtime.perception import RuleBasedPerception

    act = RuleBasedPerception().act(request.robot, text, request.history)
    return act if FINE_TO_LEAF[act] == request.leaf else LEAF_DEFAULT_ACT[request.leaf]
