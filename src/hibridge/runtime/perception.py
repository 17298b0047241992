"""Perception adapters: a raw utterance (speaker, text, start, end) -> dialogue act + addressee
(the paper's Step 2), given the transcript so far.

``RuleBasedPerception`` is the offline default. Its rules, in order:

Addressee
  1. group words ("everyone", "everybody", "you all", "all of you", "both of you", "you guys",
     "guys", "folks") -> ``ALL``;
  2. a vocative name: the robot's name (or the word "robot") -> the robot; one other
     participant's name -> that person; two or more other names -> ``ALL``. Names shorter
     than ``MIN_NAME_LENGTH`` (AMI's "A", "B") are not looked for: they are words; in a
     cased text only a capitalised name counts ("where will we go" does not name Will), and
     a name that is also a common word does not count when it opens a sentence without a
     comma after it ("Will you come?"; ``WORD_NAMES``);
  3. the previous turn, by someone else, addressed this speaker or the group -> its speaker
     (a reply goes back to whoever spoke);
  4. the previous turn was the robot's -> the robot;
  5. otherwise -> the robot (people in front of a robot mostly talk to it).

Dialogue act (text lower-cased; follows the project's annotation guideline,
``shared/datasets/spring-hospital/ANNOTATION_GUIDELINES.md``), first match wins:

  1. a question — a "?" anywhere, a first word that is a wh-word or an auxiliary, or an
     indirect request ("could you tell", "can you ask", "i'd like to know", "do you know"):
     Offer ("would you like", "do you want", "can i help", "how can i help", "shall i/we",
     "want me to"); Small Talk ("how are you", "are you enjoying", "how is your day",
     "what is your name"); Follow Up when it continues the current thread — it starts with
     "and" / "but" / "so" / "or" / "what about" / "what else" / "why" / "really" / "sorry"
     or asks "is that right" (after any earlier turn), or, by another speaker, it is
     elliptical (at most 3 words, not opening with a wh-word) or comes right after an
     answer; Opinion Question ("do you think",
     "what do you think", "do you like", "do you agree", "don't you want", "how was",
     "prefer", "your view"); else Factual Question;
  2. a reply to a question by someone else (Factual/Opinion Question, Offer, Small Talk,
     Follow Up) addressed to this speaker, the group or nobody in particular:
     Negative Answer (starts with no / nope / nah / not / never, or "i don't know",
     "can't help", "i'm afraid", "sorry, i don't"); Other Answer ("maybe", "perhaps",
     "it depends", "not sure"); Positive Answer otherwise (yes, or the requested
     information, as the guideline says);
  3. Follow Up statements: "tell me more", "go on", "say that again";
  4. Comment: a short acknowledgement (<= 5 words, or any length with "thank") starting
     with "ok", "okay", "thanks",
     "thank you", "right", "i see", "oh", "ah", "um", "hmm", "yes", "yeah", "well",
     "cool", "nice", "wow", "alright", "never mind", "you're welcome" — unless it evaluates
     (then Opinion); a trailing-off fragment ("Um...", "In the...") is a Comment too;
  5. Opinion: evaluative words ("i think", "i like", "i love", "that's nice", "a shame",
     "lovely", "great", "too expensive", "funny", "fair", "sounds", "seems");
  6. Statement otherwise — greetings and farewells included ("Hello ARI.", "Goodbye"),
     as the guideline says.

A third kind is trained from annotated data: ``hibridge.runtime.tagger.Tagger`` (``hibridge
train-tagger``). ``perception_factory(spec)`` resolves the ``--perception`` option of every
command (``rules``, ``llm`` or a tagger directory).

``LLMPerception`` asks an OpenAI-compatible model (``hibridge.llm``) for both labels from the
transcript so far and falls back to the rules on any failure (network, timeout, bad reply),
recording the reason.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from hibridge._text import unquote
from hibridge.data.schema import Turn
from hibridge.errors import HibridgeError
from hibridge.llm import ChatBackend
from hibridge.taxonomy import ALL, FINE_ACTS, canonical_act

#: Names shorter than this are not searched for in the text (AMI's "A", "B" are words); the
#: rules and the tagger (``hibridge.runtime.tagger``) share it.
MIN_NAME_LENGTH = 3
QUESTIONS = frozenset({"Factual Question", "Opinion Question", "Offer", "Small Talk",
                       "Follow Up"})

_GROUP = re.compile(r"\b(everyone|everybody|you all|y'all|all of you|both of you|you guys|"
                    r"guys|folks|you two|you three)\b")
_WH = ("what", "where", "when", "who", "whom", "whose", "why", "which", "how")
_AUX = ("is", "are", "am", "was", "were", "do", "does", "did", "can", "could", "will", "would",
        "shall", "should", "may", "might", "have", "has", "must")
_INDIRECT = re.compile(r"\b(could you tell|can you tell|could you please tell|can you ask|"
                       r"could you ask|i'd like to know|i would like to know|we'd like to know|"
                       r"we would like to know|do you know|could you help|can you help)\b")
_SMALL_TALK = re.compile(r"\b(how are you|how's it going|how is it going|how is your day|"
                         r"how's your day|are you enjoying|what is your name|what's your name|"
                         r"how do you do)\b")
_FOLLOW_Q = re.compile(r"^(and\b|but\b|so\b|or\b|then\b|what about\b|how about\b|"
                       r"what else\b|why\b|really\b|sorry\b|which one\b|pardon|"
                       r"can you say that again|could you repeat|what do you mean)|"
                       r"\bis that right\b")
_OFFER = re.compile(r"\b(would you like|do you want|shall i|shall we|can i get|can i help|"
                    r"how can i help|how can i assist|anything else i can|want me to|"
                    r"may i help)\b")
_OPINION_Q = re.compile(r"\b(do you think|what do you think|what does everyone think|"
                        r"do you like|do you agree|don't you want|how was|should we|prefer|"
                        r"your view|your opinion|how do you feel|is it a good idea)\b")
_NEGATIVE = re.compile(r"^(no\b|nope|nah|not\b|never)|\b(i don't know|i do not know|"
                       r"can't help|cannot help|i'm afraid|i am afraid|sorry, i don't|"
                       r"i don't have)\b")
_OTHER_ANSWER = re.compile(r"^(maybe|perhaps|it depends|i'm not sure|i am not sure|not sure|"
                           r"who knows)\b")
_FOLLOW_S = re.compile(r"\b(tell me more|go on|say that again|and then)\b")
_EVALUATIVE = re.compile(r"\b(i think|i believe|i feel|in my opinion|i like|i love|i hate|"
                         r"i prefer|i agree|i do not agree|i don't agree|nice|lovely|great|"
                         r"shame|wonderful|awful|terrible|amazing|perfect|good|bad|funny|fair|"
                         r"too \w+|sounds|seems|simple|easy|interesting|beautiful|boring)\b")
_COMMENT = re.compile(r"^(okay|ok|right|i see|oh|ah|um+|uh+|hmm+|mm+|ha( ha)*|yes|yeah|well|"
                      r"cool|wow|thanks|thank you|alright|all right|got it|mhm|uh huh|"
                      r"never mind|you're welcome|fine)\b")
_GREETING = re.compile(r"^(hello|hi|hey|hiya|good (morning|afternoon|evening|night)|goodbye|"
                       r"bye|see you|have a nice day|nice to meet you|welcome)\b")
_ANSWERS = frozenset({"Positive Answer", "Negative Answer", "Other Answer"})


@dataclass(frozen=True)
class Perceived:
    """Perception result for one utterance; ``source`` is ``rules`` or ``llm``;
    ``fallback_reason`` says why the rules were used instead of the LLM."""

    dialogue_act: str
    addressee: str | None
    source: str = "rules"
    fallback_reason: str | None = None


@runtime_checkable
class Perception(Protocol):
    """Infers dialogue act and addressee of ``text`` by ``speaker`` given the turns so far."""

    def perceive(self, speaker: str, text: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> Perceived: ...


def cased_text(text: str) -> str:
    """The text as perception reads it, case kept: one spelling of every letter (NFC:
    speech-to-text may send "Zoe" + U+0308 for "Zoë", whom the session knows composed), one
    kind of apostrophe, single spaces. Names are looked for in it (:func:`name_spans`), by
    the rules and the tagger alike."""
    return " ".join(unicodedata.normalize("NFC", text).replace("’", "'").split())


def _normal(text: str) -> str:
    """:func:`cased_text` in lower case: what the keyword rules read."""
    return cased_text(text).lower()


def _is_question(t: str) -> bool:
    if "?" in t or _INDIRECT.search(t):
        return True
    first = re.split(r"[\s,.!]+", t, maxsplit=1)[0] if t else ""
    return first in _WH or first in _AUX


#: Names that are also common English words, so that a sentence may start with them ("Will
#: you ...", "May I ...", "Mark my words"): there, without a comma after it, such a name is
#: read as the word, not as someone being called.
WORD_NAMES = frozenset({
    "april", "art", "bill", "bob", "chase", "dawn", "don", "drew", "faith", "frank", "grace",
    "guy", "hope", "jack", "joy", "june", "mark", "max", "may", "pat", "ray", "rich", "rob",
    "rose", "sky", "sue", "summer", "will", "win"})


def _sentence_word(raw: str, start: int, end: int) -> bool:
    """Whether the mention at ``raw[start:end]`` opens a sentence and is not followed by a
    comma (so "Will you come?" reads the verb, "Will, come!" the name)."""
    before = raw[:start].rstrip()
    return (not before or before[-1] in ".!?") and not raw[end:].lstrip().startswith(",")


def is_cased(text: str) -> bool:
    """Whether ``text`` has upper and lower case letters both (a transcript in one case cannot
    tell a name from the same word)."""
    return text.lower() != text and text.upper() != text


def name_spans(raw: str, name: str, cased: bool | None = None) -> list[tuple[int, int]]:
    """Where ``raw`` (:func:`cased_text` of an utterance) calls ``name``: every whole-word
    occurrence, in any case, except (1) any
    name shorter than ``MIN_NAME_LENGTH`` (the article "a" is not participant "A"), (2) in
    cased text (``cased``, by default :func:`is_cased` of ``raw``) one not capitalised, so
    "where will the doctor be?" does not call a participant called Will, and (3) a name in
    :data:`WORD_NAMES` that opens a sentence without a comma after it ("Will you ..."). The
    one rule of what counts as a name for the rules and the tagger alike."""
    if len(name) < MIN_NAME_LENGTH:
        return []
    if cased is None:
        cased = is_cased(raw)
    word = name.lower() in WORD_NAMES
    return [(m.start(), m.end())
            for m in re.finditer(rf"\b{re.escape(name)}\b", raw, flags=re.IGNORECASE)
            if (m.group(0)[0].isupper() or not cased)
            and not (word and _sentence_word(raw, m.start(), m.end()))]


class RuleBasedPerception:
    """Keyword / punctuation / turn-order rules (see the module docstring); deterministic,
    instant, offline."""

    source = "rules"

    def addressee(self, speaker: str, text: str, history: Sequence[Turn],
                  participants: Sequence[str], robot: str) -> str | None:
        raw = cased_text(text)
        t = raw.lower()
        if _GROUP.search(t):
            return ALL
        cased = is_cased(raw)
        others = [p for p in participants if p not in (speaker, robot)]
        named = [p for p in others if name_spans(raw, p, cased)]
        if len(named) >= 2:
            return ALL
        if name_spans(raw, robot, cased) or re.search(r"\brobot\b", t):
            return robot
        if len(named) == 1:
            return named[0]
        if history:
            prev = history[-1]
            if prev.speaker != speaker and prev.addressee in (speaker, ALL):
                return prev.speaker
            if prev.speaker == robot:
                return robot
        return robot

    def act(self, speaker: str, text: str, history: Sequence[Turn]) -> str:
        t = _normal(text)
        prev = history[-1] if history else None
        by_other = prev is not None and prev.speaker != speaker
        asked = (by_other and prev is not None and prev.dialogue_act in QUESTIONS
                 and prev.addressee in (speaker, ALL, None))
        words = len(t.split())
        if _is_question(t) and not (asked and "?" not in t and not _INDIRECT.search(t)):
            if _OFFER.search(t):
                return "Offer"
            if _SMALL_TALK.search(t):
                return "Small Talk"
            if (prev is not None and _FOLLOW_Q.search(t)) or (by_other and (
                    (words <= 3 and t.split()[0] not in _WH)
                    or (prev is not None and prev.dialogue_act in _ANSWERS))):
                return "Follow Up"
            if _OPINION_Q.search(t):
                return "Opinion Question"
            return "Factual Question"
        if asked:
            if _NEGATIVE.search(t):
                return "Negative Answer"
            if _OTHER_ANSWER.search(t):
                return "Other Answer"
            return "Positive Answer"
        if _FOLLOW_S.search(t):
            return "Follow Up"
        if _GREETING.search(t):
            return "Statement"
        if _COMMENT.search(t) and (words <= 5 or "thank" in t):
            return "Opinion" if _EVALUATIVE.search(t) else "Comment"
        if t.endswith("...") and words <= 3:
            return "Comment"
        if _EVALUATIVE.search(t) and not re.search(r"\b(i'd|i would|i need|i have|we have)\b", t):
            return "Opinion"
        return "Statement"

    def perceive(self, speaker: str, text: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> Perceived:
        """Act and addressee by the documented rules."""
        return Perceived(self.act(speaker, text, history),
                         self.addressee(speaker, text, history, participants, robot), "rules")


# --------------------------------------------------------------------------------------
# LLM perception
# --------------------------------------------------------------------------------------

_ACT_DEFINITIONS = {
    "Statement": "gives information or a fact not asked for",
    "Factual Question": "asks for information",
    "Opinion Question": "asks for an opinion or preference",
    "Offer": "offers or proposes to do something",
    "Small Talk": "greeting or social chit-chat",
    "Opinion": "expresses an opinion or feeling",
    "Comment": "a short acknowledgement or reaction",
    "Follow Up": "continues or clarifies the previous exchange",
    "Positive Answer": "answers yes",
    "Negative Answer": "answers no",
    "Other Answer": "answers with other content",
}
assert set(_ACT_DEFINITIONS) == set(FINE_ACTS)
#: Turns of context given to the LLM.
LLM_HISTORY = 10


def _line(t: Turn) -> str:
    to = t.addressee or "unknown"
    return f"{t.speaker} (to {to}, {t.dialogue_act}): {t.text}"


class LLMPerception:
    """Asks an LLM for the dialogue act and addressee (the paper used GPT-4.1-mini),
    conditioned on the transcript so far; falls back to ``RuleBasedPerception``."""

    source = "llm"

    def __init__(self, client: ChatBackend, fallback: Perception | None = None,
                 max_tokens: int = 30, temperature: float = 0.0):
        self.client = client
        self.fallback = fallback or RuleBasedPerception()
        self.max_tokens = max_tokens
        self.temperature = temperature

    def messages(self, speaker: str, text: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> list[dict[str, str]]:
        acts = "\n".join(f"- {a}: {d}" for a, d in _ACT_DEFINITIONS.items())
        people = ", ".join(p for p in participants if p != robot)
        transcript = "\n".join(_line(t) for t in history[-LLM_HISTORY:]) or "(nothing yet)"
        system = (f"You annotate a group conversation between a robot called {robot!r} and "
                  f"the people {people}. For the last utterance give its dialogue act and "
                  f"whom it addresses.\nDialogue acts:\n{acts}\n"
                  f"Addressee: one name from {', '.join([robot, *participants[1:]])} or ALL "
                  f"for the whole group.\nReply with exactly one line: ACT | ADDRESSEE")
        user = f"Transcript so far:\n{transcript}\n\nLast utterance:\n{speaker}: {text}"
        return [{"role": "system", "content": system}, {"role": "user", "content": user}]

    def parse(self, reply: str, speaker: str, participants: Sequence[str],
              robot: str) -> tuple[str, str]:
        """``"Factual Question | robot"`` -> (act, addressee); raises ValueError otherwise.

        The first line that parses counts (a model may echo the ``ACT | ADDRESSEE`` header
        first); a leaf's spelling ``Follow-up`` is the act Follow Up, and the word "robot"
        the robot whatever its name, as in the rules."""
        lines = [ln for ln in reply.strip().splitlines() if "|" in ln]
        if not lines:
            raise ValueError(f"no 'ACT | ADDRESSEE' line in {reply.strip()[:80]!r}")
        problem = ""
        for line in lines:
            try:
                return self._parse_line(line, speaker, participants, robot)
            except ValueError as e:
                problem = problem or str(e)
        raise ValueError(problem)

    @staticmethod
    def _parse_line(line: str, speaker: str, participants: Sequence[str],
                    robot: str) -> tuple[str, str]:
        act_s, addr_s = (unquote(s).strip(".") for s in line.split("|", 1))
        act = canonical_act(act_s.replace("-", " "))
        if act is None:
            raise ValueError(f"unknown dialogue act {act_s!r}")
        names = {"robot": robot, **{p.lower(): p for p in [robot, *participants]}}
        if addr_s.upper() == ALL:
            return act, ALL
        addr = names.get(addr_s.lower())
        if addr is None or addr == speaker:
            raise ValueError(f"addressee {addr_s!r} is not another participant")
        return act, addr

    def perceive(self, speaker: str, text: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> Perceived:
        parts = list(participants)
        if robot not in parts:
            parts.insert(0, robot)
        try:
            reply = self.client.chat(self.messages(speaker, text, history, parts, robot),
                                     temperature=self.temperature, max_tokens=self.max_tokens)
            act, addr = self.parse(reply, speaker, parts, robot)
        except (HibridgeError, ValueError, OSError) as e:
            fb = self.fallback.perceive(speaker, text, history, participants, robot)
            return Perceived(fb.dialogue_act, fb.addressee, fb.source,
                             f"LLM perception failed ({e}); used the rules")
        return Perceived(act, addr, "llm")


#: The perception names every command accepts (besides a tagger directory).
PERCEPTION_NAMES: tuple[str, ...] = ("rules", "llm")


def perception_factory(spec: str, llm_client: Callable[[], ChatBackend] | None = None
                       ) -> Callable[[], Perception]:
    """A factory of fresh perceptions for ``--perception SPEC``: ``rules``, ``llm`` (needs
    ``llm_client``, called once, now), the directory of a tagger trained by
    ``hibridge train-tagger`` (loaded and verified once, now) or ``module:attribute``, a
    perception of the user's own (``hibridge.runtime.plugins``; imported and made once, now,
    to fail at start-up)."""
    from pathlib import Path

    from hibridge.errors import ConfigError

    if spec == "rules":
        return RuleBasedPerception
    if spec == "llm":
        if llm_client is None:
            raise ConfigError("--perception llm needs an LLM endpoint")
        client = llm_client()
        return lambda: LLMPerception(client)
    from hibridge.runtime.tagger import is_tagger_dir, load_tagger

    if Path(spec).is_dir() and is_tagger_dir(spec):
        tagger = load_tagger(spec)
        return lambda: tagger
    from hibridge.runtime.plugins import adapter_factory, is_adapter_spec

    if is_adapter_spec(spec) and not Path(spec).exists():
        return adapter_factory(spec, "--perception", "perceive")
    raise ConfigError(f"--perception {spec!r}: choose one of {', '.join(PERCEPTION_NAMES)}, "
                      f"the directory of a tagger (hibridge train-tagger DATA --out DIR) or "
                      f"a perception of your own as module:Class")
