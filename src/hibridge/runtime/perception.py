"""Perception adapters: a raw utterance (speaker, text, start, end) -> dialogue act + addressee
(the paper's Step 2), given the transcript so far.

``RuleBasedPerception`` is the offline default. Its rules, in order:

Addressee
  1. group words ("everyone", "everybody", "you all", "all of you", "both of you", "you guys",
     "guys", "folks") -> ``ALL``;
  2. a vocative name: the robot's name (or the word "robot") -> the robot; one other
     participant's name -> that person; two or more other names -> ``ALL``;
  3. the previous turn, by someone else, addressed this speaker or the group -> its speaker
     (a reply goes back to whoever spoke);
  4. the previous turn was the robot's -> the robot;
  5. otherwise -> the robot (people in front of a robot mostly talk to it).

Dialogue act (text lower-cased, punctuation kept for "?")
  - Small Talk: greetings / phatic openers ("hello", "hi", "good morning", "how are you",
    "nice to meet you", "bye", "what is your name") ;
  - a question (ends with "?" or starts with a wh-word / auxiliary):
    Follow Up when it continues the previous exchange ("and ...", "what about", "what else",
    "why", "really", "say that again", "which one", "sorry, ...") right after another
    speaker's turn; Offer ("would you like", "do you want", "shall i/we", "can i get",
    "want me to", "let me"); Opinion Question ("do you think", "what do you think", "do you
    like", "do you agree", "should we", "prefer", "your view", "how do you feel");
    otherwise Factual Question;
  - after a question by someone else (Factual/Opinion Question, Offer, Small Talk, Follow Up)
    addressed to this speaker, the group or nobody in particular: Positive Answer (starts with
    yes / yeah / yep / sure / of course / absolutely / definitely / ok / okay / please / i do /
    i agree), Negative Answer (starts with no / nope / nah / not / never / i don't / i do not /
    i can't), otherwise Other Answer — unless it is a clear opinion ("i think it is
    great" after an Opinion Question is still an answer; after a Factual Question "I think it
    is Peru" is an Other Answer too);
  - Follow Up statements: "tell me more", "go on", "say that again";
  - Opinion: "i think", "i believe", "i feel", "in my opinion", "i like", "i love", "i hate",
    "i prefer", "i agree", "i do not agree", "that is (too) ...", "sounds", "seems", "funny",
    "good one", "great idea", "fair";
  - Comment: a short acknowledgement (<= 4 words) such as "okay", "ok", "right", "i see",
    "oh", "ah", "hmm", "ha ha", "cool", "nice", "wow", "thanks", "thank you", "interesting";
  - otherwise Statement.

``LLMPerception`` asks an OpenAI-compatible model (``hibridge.llm``) for both labels from the
transcript so far and falls back to the rules on any failure (network, timeout, bad reply),
recording the reason.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from hibridge.data.schema import Turn
from hibridge.errors import HibridgeError
from hibridge.llm import ChatBackend
from hibridge.taxonomy import ALL, FINE_ACTS, canonical_act

QUESTIONS = frozenset({"Factual Question", "Opinion Question", "Offer", "Small Talk",
                       "Follow Up"})

_GROUP = re.compile(r"\b(everyone|everybody|you all|y'all|all of you|both of you|you guys|"
                    r"guys|folks|you two|you three)\b")
_WH = ("what", "where", "when", "who", "whom", "whose", "why", "which", "how")
_AUX = ("is", "are", "am", "was", "were", "do", "does", "did", "can", "could", "will", "would",
        "shall", "should", "may", "might", "have", "has", "must")
_GREETING = re.compile(
    r"^(hello|hi|hey|hiya|good (morning|afternoon|evening)|goodbye|bye|see you|nice to meet|"
    r"welcome)\b|\b(how are you|how is your day|how's your day|how is it going|how's it going|"
    r"what is your name|what's your name|nice to meet you|nice weather|lovely day|"
    r"this is fun)\b")
_FOLLOW_Q = re.compile(r"^(and\b|so\b|then\b|what about\b|how about\b|what else\b|why\b|"
                       r"really\b|sorry\b|which one\b|can you say that again|"
                       r"could you repeat|what do you mean|pardon)")
_OFFER = re.compile(r"\b(would you like|do you want|shall i|shall we|can i get|can i help|"
                    r"want me to|let me|i can take care|what if we|i could)\b")
_OPINION_Q = re.compile(r"\b(do you think|what do you think|what does everyone think|"
                        r"do you like|do you agree|should we|prefer|your view|your opinion|"
                        r"how do you feel|is it a good idea|do you enjoy|are you enjoying)\b")
_POSITIVE = re.compile(r"^(yes|yeah|yep|yup|sure|of course|absolutely|definitely|certainly|"
                       r"ok\b|okay|please|i do\b|i agree|i would|correct|right\b|fine)")
_NEGATIVE = re.compile(r"^(no\b|nope|nah|not\b|never|i don't|i do not|i can't|i cannot|"
                       r"i haven't|no,)")
_FOLLOW_S = re.compile(r"\b(tell me more|go on|say that again|and then)\b")
_OPINION = re.compile(r"\b(i think|i believe|i feel|in my opinion|i like|i love|i hate|"
                      r"i prefer|i agree|i do not agree|i don't agree|that is (too |very |so )?"
                      r"\w+|that's (too |very |so )?\w+|sounds|seems|funny|good one|"
                      r"great idea|fair)\b")
_COMMENT = re.compile(r"^(okay|ok|right|i see|oh|ah|hmm+|ha( ha)*|cool|nice|wow|thanks|"
                      r"thank you|interesting|alright|great|good|mhm|uh huh|got it)\b")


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


def _normal(text: str) -> str:
    return " ".join(text.lower().replace("’", "'").split())


def _is_question(t: str) -> bool:
    if t.endswith("?"):
        return True
    first = re.split(r"[\s,]+", t, maxsplit=1)[0] if t else ""
    return first in _WH or first in _AUX


def _mentions(t: str, name: str) -> bool:
    return re.search(rf"\b{re.escape(name.lower())}\b", t) is not None


class RuleBasedPerception:
    """Keyword / punctuation / turn-order rules (see the module docstring); deterministic,
    instant, offline."""

    source = "rules"

    def addressee(self, speaker: str, text: str, history: Sequence[Turn],
                  participants: Sequence[str], robot: str) -> str | None:
        t = _normal(text)
        if _GROUP.search(t):
            return ALL
        others = [p for p in participants if p not in (speaker, robot)]
        named = [p for p in others if _mentions(t, p)]
        if len(named) >= 2:
            return ALL
        if _mentions(t, robot) or re.search(r"\brobot\b", t):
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
        if _GREETING.search(t):
            if not (asked and (_POSITIVE.search(t) or _NEGATIVE.search(t))):
                return "Small Talk"
        if _is_question(t):
            if _OFFER.search(t):
                return "Offer"
            if by_other and _FOLLOW_Q.search(t):
                return "Follow Up"
            if _OPINION_Q.search(t):
                return "Opinion Question"
            if asked and not t.endswith("?"):
                pass  # e.g. "is it Peru" without a question mark after a quiz: an answer
            else:
                return "Factual Question"
        if _OFFER.search(t) and not asked:
            return "Offer"
        if asked:
            if _POSITIVE.search(t):
                return "Positive Answer"
            if _NEGATIVE.search(t):
                return "Negative Answer"
            return "Other Answer"
        if _FOLLOW_S.search(t):
            return "Follow Up"
        if _COMMENT.search(t) and len(t.split()) <= 4:
            return "Comment"
        if _OPINION.search(t):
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
        """``"Factual Question | robot"`` -> (act, addressee); raises ValueError otherwise."""
        line = next((ln for ln in reply.strip().splitlines() if "|" in ln), "")
        if not line:
            raise ValueError(f"no 'ACT | ADDRESSEE' line in {reply.strip()[:80]!r}")
        act_s, addr_s = (s.strip().strip("*`'\".") for s in line.split("|", 1))
        act = canonical_act(act_s)
        if act is None:
            raise ValueError(f"unknown dialogue act {act_s!r}")
        names = {p.lower(): p for p in [robot, *participants]}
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
