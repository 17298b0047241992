"""The LLM narrator: the paper's Appendix B prompts through the project's LLM client, with a
fall back to the offline template narrator on any failure.

The prompts are the paper's, word for word. The paper prints them hard-wrapped to fit a
two-column page; here the wrapped lines are joined back into their sentences (the words, their
order and the line structure of headings and list items are unchanged; a test compares them
with the paper's text). ``{n_words}`` (default 150), ``{decision_tree_path}`` and
``{speaker_list}`` are the paper's variables; nothing else in the text is a placeholder (the
literal ``{turn}``/``{participant}`` of the feature guide stay as they are).

A reply is used only if it has the two mandatory headings, in order, each followed by text, and
shows no model labels or raw feature names; it is re-rendered with the project's headings
(``WHO_HEADING``/``WHAT_HEADING``), so LLM and template narrations look the same. Timeouts, HTTP
errors, malformed replies and a missing endpoint fall back to the template narrator, and the
``Narration`` says why.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from hibridge.errors import ConfigError, ServiceError
from hibridge.explain.explanation import (
    WHAT_HEADING,
    WHO_HEADING,
    Explanation,
    Narration,
    Narrator,
)
from hibridge.explain.paths import Fact
from hibridge.llm import ChatBackend, LLMClient, LLMConfig

#: Appendix B system prompt; ``{n_words}`` is its only variable.
SYSTEM_PROMPT_TEMPLATE = """\
You explain a conversational robot's decisions during a 3-party interaction (robot + two \
participants: left and right).

CONTEXT
The robot must decide:
1) Who to address (left, right, or both)
2) What kind of utterance to produce

You will receive:
- The robot's final decision
- One or more decision paths from decision trees
- The sequence of recent speakers

Refer to participants only as "left" or "right".

TASK
Write a clear, concise explanation of the robot's decision.

FORMAT (MANDATORY -- must follow exactly)
How the robot decided who to address?
The robot decided ... because ...

How the robot decided what to say?
The robot decided ... because ...

RULES
- Use exactly the two subtitles above (no changes)
- Keep this exact order
- Do not add extra sections or text before, between, or after them

REQUIREMENTS
- Base the explanation on the decision paths (features and thresholds), but keep it \
understandable for a general audience
- Include only the most relevant features (maximum of 2) to improve clarity
- Use simple, non-technical language
- Exactly {n_words} words, divided equally between "How the robot decided who to address?" \
and "How the robot decided what to say?"

STYLE CONSTRAINTS
- Do NOT use model labels (e.g., SPEAK, INITIATIVE, RESPONSIVE, etc.)
- Use natural phrasing:
- "address the left/right participant" or "address both participants"
- "start a new topic" or "continue the current topic"
- "ask a question", "make a statement", "respond", etc.

REFERENCES:

MODEL HIERARCHY
The model can be structured either as 4 sequential decision trees:
1. SPEAK -- should the robot address one person (INDIVIDUAL) or everyone (ALL)?
2. ALL-INDIVIDUAL -- Should the robot initiate a new topic (INITIATIVE) or respond to an \
ongoing one (RESPONSIVE)?
3. INITIATIVE -- if initiating: ask a Question or make a Statement?
4. RESPONSIVE -- if responding: give an Acknowledgment, Answer, or Follow Up?

or as one decision tree deciding for who to address and what to say at the same time.

DIALOGUE ACTS
- Statement: start a topic or social talk
- Follow Up: continue the current topic with a question
- Question: ask for information, opinions, small talk, or make an offer
- Answer: respond to a question
- Acknowledgment: react to prior context without changing topic

ADDRESSEE TYPES
- IND: one specific person
- ALL: everyone in the group

FEATURE GUIDE
The model uses 47 features from the last 5 turns and global conversation state.

Participants: 0=ROBOT, 1=part_1, 2=part_2, 3=part_3

SEQUENTIAL FEATURES (one-hot, index 0=5 turns ago, index 4=last turn)
- Speaker: seq_chunk_speaker_{turn}_{participant}
- Addressee: seq_chunk_addressee_{turn}_{participant/ALL}
- Dialogue act: seq_chunk_utterance_type_{turn}_{act}

LAST TURN FEATURES (one-hot, repeat of most recent turn)
- token_last_speaker_{participant}
- token_last_addressee_{participant/ALL}
- token_last_utterance_type_{act}

GLOBAL FEATURES (numerical, mean-std normalized, 0=ROBOT)
- global_out_degree_{i} -> total speech by participant i
- global_in_degree_{i} -> total speech directed at participant i
- global_time_edge_{i}_{j} -> how much participant i has spoken to participant j"""

#: Appendix B user prompt.
USER_PROMPT_TEMPLATE = ("This is the model explanation: {decision_tree_path} and this is the "
                        "speaker list: {speaker_list}")

DEFAULT_N_WORDS = 150


def fill(template: str, **values: Any) -> str:
    """Replace ``{name}`` for the given names only, in one pass (so braces in the prompt text or
    in a substituted value are never treated as placeholders)."""
    if not values:
        return template
    pattern = re.compile(r"\{(" + "|".join(re.escape(k) for k in values) + r")\}")
    return pattern.sub(lambda m: str(values[m.group(1)]), template)


def system_prompt(n_words: int = DEFAULT_N_WORDS) -> str:
    """The Appendix B system prompt for a target length of ``n_words`` words."""
    return fill(SYSTEM_PROMPT_TEMPLATE, n_words=n_words)


def format_speaker_list(speakers: Sequence[str]) -> str:
    """The speaker list as the paper prints it: ``['left', 'right', 'robot']``."""
    return str([str(s) for s in speakers])


def user_prompt(decision_tree_path: str, speaker_list: Sequence[str] | str) -> str:
    """The Appendix B user prompt."""
    speakers = speaker_list if isinstance(speaker_list, str) else format_speaker_list(
        speaker_list)
    return fill(USER_PROMPT_TEMPLATE, decision_tree_path=decision_tree_path,
                speaker_list=speakers)


# --------------------------------------------------------------------------------------
# Reply validation
# --------------------------------------------------------------------------------------

_WHO = re.compile(r"how\s+(?:did\s+)?the\s+robot\s+decided?\s+(?:who|whom)\s+to\s+address\s*\??",
                  re.IGNORECASE)
_WHAT = re.compile(r"how\s+(?:did\s+)?the\s+robot\s+decided?\s+what\s+to\s+say\s*\??",
                   re.IGNORECASE)
#: Model labels and raw feature names a narration must not show (the prompt forbids them).
_FORBIDDEN = re.compile(
    r"\b(?:SPEAK|INITIATIVE|RESPONSIVE|INDIVIDUAL|ALL-INDIVIDUAL)\b"
    r"|\b(?:seq_chunk|global_(?:time_edge|in_degree|out_degree)|token_last)_\w*"
    r"|\b(?:share_(?:spoken|addressed)_\d|human_share_\w+|humans_spoken|human_spread"
    r"|seconds_spoken|group_(?:act|speaker_human|addressee_human)_\w+"
    r"|last_turn_(?:share|vs_recent))\b")


def _heading_kind(line: str) -> str | None:
    core = re.sub(r"^[\s#>*_]*(?:\d+[.)]\s*)?|[\s*_:]*$", "", line)
    if _WHO.fullmatch(core):
        return "who"
    if _WHAT.fullmatch(core):
        return "what"
    return None


def parse_narration(reply: str) -> tuple[str, str]:
    """The (who, what) bodies of a two-part reply; ValueError saying what is wrong otherwise."""
    if not isinstance(reply, str) or not reply.strip():
        raise ValueError("empty reply")
    parts: dict[str, list[str]] = {}
    order: list[str] = []
    current: str | None = None
    for line in reply.splitlines():
        kind = _heading_kind(line)
        if kind is not None:
            if kind in parts:
                raise ValueError(f"the {kind!r} heading appears twice")
            parts[kind], current = [], kind
            order.append(kind)
        elif current is not None:
            parts[current].append(line)
    if "who" not in parts or "what" not in parts:
        missing = [h for k, h in (("who", "How the robot decided who to address?"),
                                  ("what", "How the robot decided what to say?"))
                   if k not in parts]
        raise ValueError(f"missing heading {missing[0]!r}")
    if order != ["who", "what"]:
        raise ValueError("the two headings are in the wrong order")
    bodies = []
    for kind in order:
        body = " ".join(" ".join(parts[kind]).split()).strip("*_ ")
        if not body:
            raise ValueError(f"no text under the {kind!r} heading")
        bodies.append(body)
    bad = _FORBIDDEN.search(reply)
    if bad:
        raise ValueError(f"the reply shows a model label or feature name ({bad.group(0)})")
    return bodies[0], bodies[1]


def render_narration(who: str, what: str) -> str:
    """The project's two-part layout (the same as the template narrator's)."""
    return f"{WHO_HEADING}\n{who}\n\n{WHAT_HEADING}\n{what}"


# --------------------------------------------------------------------------------------
# The narrator
# --------------------------------------------------------------------------------------


def _default_fallback() -> Narrator:
    from hibridge.explain.narrate import TemplateNarrator
    return TemplateNarrator()


class LLMNarrator:
    """Narrator sending the paper's Appendix B prompts to an OpenAI-compatible endpoint.

    ``timeout`` (s) bounds each attempt and ``max_retries`` the retries, so an explanation never
    waits long for a slow service before falling back to ``fallback`` (the template narrator by
    default). ``client=None`` (no endpoint configured) always falls back."""

    source = "llm"

    def __init__(self, client: ChatBackend | None, n_words: int = DEFAULT_N_WORDS,
                 timeout: float = 15.0, fallback: Narrator | None = None, *,
                 max_retries: int = 1, temperature: float = 1.0, top_p: float = 1.0,
                 max_tokens: int | None = None, units: bool = True):
        if not isinstance(n_words, int) or isinstance(n_words, bool) or n_words < 10:
            raise ConfigError(f"n_words must be an integer >= 10, got {n_words!r}")
        if not timeout > 0:
            raise ConfigError(f"the narrator timeout must be > 0 seconds, got {timeout!r}")
        self.client = client
        self.n_words = n_words
        self.timeout = float(timeout)
        self.max_retries = int(max_retries)
        self.temperature = float(temperature)
        self.top_p = float(top_p)
        #: room for n_words English words (~1.4 tokens each) plus the headings
        self.max_tokens = int(max_tokens) if max_tokens else max(256, 3 * n_words)
        self.units = units
        self.fallback: Narrator = fallback if fallback is not None else _default_fallback()

    @classmethod
    def from_env(cls, **kwargs: Any) -> LLMNarrator:
        """A narrator on the endpoint configured in the environment (falls back when none)."""
        config = LLMConfig.from_env()
        return cls(None if config is None else LLMClient(config), **kwargs)

    def _facts(self, explanation: Explanation) -> tuple[list[Fact], dict[str, Any]]:
        from hibridge.explain.narrate import TemplateNarrator

        t = TemplateNarrator()
        groups = t.facts(explanation)
        return [f for g in ("whom", "who", "what") for f in groups[g]], t.stated(explanation)

    def messages(self, explanation: Explanation) -> list[dict[str, str]]:
        """The system and user messages for ``explanation`` (paper Appendix B). The
        ``{decision_tree_path}`` carries the paths in raw units plus the same facts the
        template narrator states: the decision, whom it addresses and why, and the reasons
        that hold at this moment."""
        from hibridge.explain.narrate import act_phrase, addressee_phrase, decision_parts

        facts, _ = self._facts(explanation)
        act, addr = decision_parts(explanation.decision.behaviour)
        names = dict(explanation.participant_names)
        path = explanation.render_text(units=self.units)
        whom = addressee_phrase(addr, names, explanation.addressee_slot)
        path += f"\n\nThe robot's decision: {whom} and {act_phrase(act)}."
        if facts:
            path += "\nFacts that hold at this moment:\n" + "\n".join(f"- {f.text}"
                                                                       for f in facts)
        return [{"role": "system", "content": system_prompt(self.n_words)},
                {"role": "user", "content": user_prompt(path, explanation.speaker_list)}]

    def _ask(self, messages: list[dict[str, str]]) -> str:
        assert self.client is not None
        kwargs: Mapping[str, Any] = {}
        if isinstance(self.client, LLMClient):
            kwargs = {"timeout": self.timeout, "max_retries": self.max_retries}
        return self.client.chat(messages, temperature=self.temperature, top_p=self.top_p,
                                max_tokens=self.max_tokens, **kwargs)

    def narrate(self, explanation: Explanation, contrast: Any | None = None) -> Narration:
        """The LLM's two-part explanation, or the fallback's with ``fallback_reason`` set;
        ``facts``/``stated`` are the template narrator's (the facts the LLM was given)."""
        if self.client is None:
            return self._fall_back(explanation, "no LLM endpoint configured (set "
                                                "HIBRIDGE_LLM_BASE_URL and HIBRIDGE_LLM_MODEL)",
                                   contrast)
        try:
            reply = self._ask(self.messages(explanation))
        except ServiceError as e:
            return self._fall_back(explanation, f"LLM request failed: {e}", contrast)
        except Exception as e:  # a user-supplied backend failing its own way: still fall back
            return self._fall_back(explanation, f"LLM backend error ({type(e).__name__}: {e})",
                                   contrast)
        try:
            who, what = parse_narration(reply)
        except ValueError as e:
            return self._fall_back(explanation, f"malformed LLM reply: {e}", contrast)
        facts, stated = self._facts(explanation)
        return Narration(render_narration(who, what), source=self.source, facts=tuple(facts),
                         stated=stated)

    def _fall_back(self, explanation: Explanation, reason: str,
                   contrast: Any | None = None) -> Narration:
        try:
            result = self.fallback.narrate(explanation, contrast)  # type: ignore[call-arg]
        except TypeError:
            result = self.fallback.narrate(explanation)
        return replace(result, fallback_reason=reason)
