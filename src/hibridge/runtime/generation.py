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
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from hibridge.data.schema import Turn
from hibridge.errors import ConfigError, HibridgeError
from hibridge.llm import ChatBackend
from hibridge.taxonomy import ALL, FINE_TO_LEAF, INDIVIDUAL, LEAVES

SCENARIOS: tuple[str, ...] = ("mall", "clinic", "moderator", "generic")

_T = tuple[tuple[str, str], ...]  # (fine act, template)

_TEMPLATES: dict[str, dict[str, _T]] = {
    "mall": {
        "Question": (("Factual Question", "{To}, quiz time! What is the capital of Japan?"),
                     ("Opinion Question", "{To}, what do you think about the new cinema?"),
                     ("Offer", "{To}, would you like me to show you the way to a shop?"),
                     ("Small Talk", "{To}, are you enjoying your visit to the mall?")),
        "Statement": (("Statement", "{To}, today the bookshop has a special offer on "
                                    "everything."),
                      ("Statement", "{To}, I can give directions, quizzes and jokes.")),
        "Acknowledgement": (("Comment", "I see, thank you {to}."),
                            ("Opinion", "That sounds like a great idea, {to}.")),
        "Follow-up": (("Follow Up", "{To}, can you tell me more about that?"),
                      ("Follow Up", "And what about you, {to}?")),
        "Answer": (("Other Answer", "{To}, it is on the first floor, next to the "
                                    "escalators."),
                   ("Positive Answer", "Yes, {to}, that is right!"),
                   ("Other Answer", "{To}, go past the fountain and it is on your left.")),
    },
    "clinic": {
        "Question": (("Factual Question", "{To}, do you have your appointment letter with "
                                          "you?"),
                     ("Opinion Question", "{To}, how are you feeling today?"),
                     ("Offer", "{To}, shall I show you where the waiting room is?")),
        "Statement": (("Statement", "{To}, the doctor will see you in about twenty "
                                    "minutes."),
                      ("Statement", "{To}, I can answer questions about the clinic and "
                                    "your appointment.")),
        "Acknowledgement": (("Comment", "I understand, thank you {to}."),
                            ("Opinion", "I am glad to hear that, {to}.")),
        "Follow-up": (("Follow Up", "{To}, is there anything else I can help you with?"),),
        "Answer": (("Other Answer", "{To}, it is on the ground floor, next to reception."),
                   ("Positive Answer", "Yes, {to}, you can wait here.")),
    },
    "moderator": {
        "Question": (("Opinion Question", "{To}, what is your view on the rent?"),
                     ("Factual Question", "{To}, who should take care of the bills?"),
                     ("Offer", "{To}, shall we move on to the deposit?")),
        "Statement": (("Statement", "{To}, we still have to decide about the cleaning "
                                    "rota."),
                      ("Statement", "{To}, your task is to agree how and at what price to "
                                    "sublet the rooms.")),
        "Acknowledgement": (("Opinion", "Good point, {to}."),
                            ("Comment", "Thank you for sharing, {to}.")),
        "Follow-up": (("Follow Up", "{To}, can you explain why?"),
                      ("Follow Up", "{To}, what would you offer instead?")),
        "Answer": (("Positive Answer", "Yes, {to}, we agreed on that."),
                   ("Other Answer", "{To}, the budget is 400 euros per month.")),
    },
    "generic": {
        "Question": (("Opinion Question", "{To}, what do you think?"),
                     ("Factual Question", "{To}, can you tell me a bit about yourselves?"),
                     ("Offer", "{To}, would you like me to help with anything?")),
        "Statement": (("Statement", "{To}, I am here to help with your questions."),),
        "Acknowledgement": (("Comment", "I see, thank you {to}."),
                            ("Opinion", "That sounds good, {to}.")),
        "Follow-up": (("Follow Up", "{To}, could you tell me more?"),),
        "Answer": (("Other Answer", "{To}, let me answer that as best I can."),
                   ("Positive Answer", "Yes, {to}, that is right.")),
    },
}
assert all(set(v) == set(LEAVES) for v in _TEMPLATES.values())
assert all(FINE_TO_LEAF[a] == leaf for v in _TEMPLATES.values() for leaf, ts in v.items()
           for a, _ in ts)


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
    """Offline generator: rotating templates per (scenario, leaf), naming the addressee."""

    scenario: str = "generic"
    _next: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {self.scenario!r}; choose one of "
                              f"{', '.join(SCENARIOS)}")

    source = "templates"

    def generate(self, request: GenerationRequest) -> Generated:
        _check(request)
        scenario = request.scenario if request.scenario in SCENARIOS else self.scenario
        options = _TEMPLATES[scenario][request.leaf]
        key = (scenario, request.leaf)
        with self._lock:
            i = self._next.get(key, 0)
            self._next[key] = i + 1
        act, tpl = options[i % len(options)]
        if request.addressee == ALL:
            to = group_phrase(len(request.speakers))
        else:
            to = request.addressee
        text = tpl.replace("{To}", to[:1].upper() + to[1:]).replace("{to}", to)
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
    "generic": "a group conversation",
}
LLM_HISTORY = 10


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
        """(addressee, text) from the model's two-line reply; ValueError if malformed."""
        m_text = re.search(r"UTTERANCE:\s*(.+)", reply, flags=re.S | re.I)
        if not m_text or not m_text.group(1).strip():
            raise ValueError(f"no UTTERANCE line in {reply.strip()[:80]!r}")
        text = " ".join(m_text.group(1).split()).strip().strip('"')
        m_addr = re.search(r"ADDRESSEE:\s*([^\n]+)", reply, flags=re.I)
        addressee = r.addressee
        if r.addressee != ALL and m_addr:
            name = m_addr.group(1).strip().strip("*`'\".")
            lookup = {s.lower(): s for s in r.speakers}
            if name.lower() in lookup:
                addressee = lookup[name.lower()]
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
