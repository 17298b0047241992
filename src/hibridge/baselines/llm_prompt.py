"""The LLM baseline's words: the prompt's five parts (paper Sec. 5.2, after Addlesee et al.)
and the tolerant parsing of a free-text reply into a joint class, with the Borda scores of a
ranking. Pure text functions; the estimator that queries the LLM is
:mod:`hibridge.baselines.llm_baseline`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.taxonomy import (
    ALL,
    FINE_ACTS,
    FINE_TO_LEAF,
    INDIVIDUAL,
    JOINT_CLASSES,
    JOINT_INDEX,
    LEAVES,
    joint_class,
    split_joint,
)

N_CLASSES = len(JOINT_CLASSES)

#: Dataset context per scenario (the paper's three settings, plus a neutral one).
CONTEXTS: dict[str, str] = {
    "mall": (
        "The conversations take place in a shopping mall, where a social robot entertains "
        "small groups of two or three visitors: it tells jokes, runs quizzes, shares news and "
        "gives directions (as in the MuMMER dataset)."),
    "clinic": (
        "The conversations take place in the waiting room of a hospital memory clinic, where a "
        "humanoid robot talks with a patient and their companion and answers their questions "
        "about the facility and their appointments (as in the Addlesee hospital dataset)."),
    "moderator": (
        "The conversations take place during a group negotiation game: two or three "
        "participants decide how and at what price to sublet the rooms of a shared apartment, "
        "and the robot (two robots acting as one conversational agent) moderates the "
        "discussion (as in the Spitale dataset)."),
    "meeting": (
        "The conversations are design-team meetings of four people (as in the AMI meeting "
        "corpus); the project manager plays the role of the robot, leading the meeting with "
        "the three other members."),
    "generic": (
        "The conversations are between a social robot and a small group of two or three "
        "people."),
}

#: Dataset names (importers, simulator) -> context, used by ``context="auto"``.
_AUTO_CONTEXT = {"sim-mall": "mall", "sim-clinic": "clinic", "sim-moderator": "moderator",
                 "spring-hospital": "clinic", "ami": "meeting"}


def context_for(dataset: Dataset | Sequence[Conversation]) -> str:
    """The context key matching a dataset from our importers or simulator, else "generic"."""
    name = getattr(dataset, "name", "")
    return _AUTO_CONTEXT.get(str(name), "generic")


TASK = (
    "You will read the most recent turns of a multi-party conversation between the robot and "
    "the people, and predict the robot's next turn: whom the robot addresses (the addressee) "
    "and which dialogue act it performs. Predict one joint combination of an addressee label "
    "and a dialogue-act label.")

ADDRESSEE_DEFINITIONS: dict[str, str] = {
    ALL: "the robot addresses the whole group (every person present)",
    INDIVIDUAL: "the robot addresses one specific person",
}

#: Leaf definitions, from the paper's taxonomy (Sec. 3.2).
ACT_DEFINITIONS: dict[str, str] = {
    "Question": ("initiative: asks for information or an opinion, makes an offer or makes "
                 "small talk (e.g. \"Would you like to try a quiz?\", \"How are you?\")"),
    "Statement": ("initiative: a declarative contribution that introduces a new topic or "
                  "fulfils a social convention (e.g. \"Hello there\", \"I see you have bags "
                  "with you\")"),
    "Acknowledgement": ("responsive: reacts to what was just said with a brief comment or an "
                        "opinion, without changing the topic (e.g. \"That's great\", \"Oh, "
                        "that's lovely\")"),
    "Follow-up": ("responsive: continues the current topic with a related question "
                  "(e.g. \"Is that your final answer?\")"),
    "Answer": ("responsive: responds directly to a question (a positive, negative or other "
               "answer)"),
}

ANSWER_FORMAT = ('Reply with exactly one line of the form "ADDRESSEE | DIALOGUE ACT", for '
                 'example "ALL | Question", and nothing else.')

#: Label of an example's answer line (not "Answer:", which an LLM echoes as a dialogue act).
NEXT_MOVE = "Robot's next move:"

# Section headings (tests and users can find the paper's five parts by these).
H_TASK = "## Context and task"
H_LABELS = "## Valid labels"
H_EXAMPLES = "## Examples"
H_HISTORY = "## Dialogue history"
H_AVOID = "## Answers to avoid"
H_ANSWER = "## Your answer"


def answer_text(class_name: str) -> str:
    """``"Answer|INDIVIDUAL"`` -> ``"INDIVIDUAL | Answer"`` (the format the LLM is asked for)."""
    leaf, addr = split_joint(class_name)
    return f"{addr} | {leaf}"


# --------------------------------------------------------------------------------------
# Tolerant reply parsing
# --------------------------------------------------------------------------------------

_ADDRESSEE_ALIASES: dict[str, tuple[str, ...]] = {
    ALL: ("all", "everyone", "everybody", "group", "the group", "whole group", "both",
          "all participants", "both participants", "all of them", "both of them", "everyone else",
          "all people", "both people", "all persons", "plural"),
    INDIVIDUAL: ("individual", "ind", "indiv", "one person", "single person", "single",
                 "person", "person 1", "person 2", "person 3", "participant", "participant 1",
                 "participant 2", "participant 3", "part_1", "part_2", "part_3", "p1", "p2",
                 "p3", "left", "right", "him", "her", "user", "patient", "companion",
                 "one participant", "specific person"),
}

_ACT_ALIASES: dict[str, tuple[str, ...]] = {
    "Question": ("question", "factual question", "opinion question", "offer", "small talk",
                 "smalltalk", "ask", "asks", "asking", "query", "quiz"),
    "Statement": ("statement", "state", "inform", "informs", "greeting", "greet",
                  "declarative"),
    "Acknowledgement": ("acknowledgement", "acknowledgment", "acknowledge", "ack", "comment",
                        "opinion", "backchannel"),
    "Follow-up": ("follow up", "followup", "follow up question", "followup question",
                  "clarification", "clarifying question"),
    "Answer": ("answer", "positive answer", "negative answer", "other answer", "reply",
               "replies"),
}
assert set(_ACT_ALIASES) == set(LEAVES)
for _fine in FINE_ACTS:  # every fine act name maps to its leaf
    assert _fine.lower() in _ACT_ALIASES[FINE_TO_LEAF[_fine]], _fine


def _alias_patterns(table: dict[str, tuple[str, ...]]) -> list[tuple[re.Pattern[str], str, int]]:
    out = []
    for label, aliases in table.items():
        for a in aliases:
            body = r"\s+".join(re.escape(w) for w in a.split())
            out.append((re.compile(rf"(?<![a-z0-9_])({body})(?:e?s)?(?![a-z0-9_])"), label,
                        len(a)))
    return out


_ADDR_PATTERNS = _alias_patterns(_ADDRESSEE_ALIASES)
_ACT_PATTERNS = _alias_patterns(_ACT_ALIASES)


def _first_label(text: str, patterns: list[tuple[re.Pattern[str], str, int]]) -> str | None:
    """The label of the earliest match; overlapping matches prefer the longer alias, so
    "opinion question" is a Question and "follow-up question" a Follow-up."""
    found: list[tuple[int, int, str]] = []
    for pat, label, _ in patterns:
        for m in pat.finditer(text):
            found.append((m.start(), -(m.end() - m.start()), label))
    if not found:
        return None
    found.sort()
    return found[0][2]


_PREFIX = re.compile(
    r"^\W*(?:final\s+answer|answer|prediction|predicted|output|robot'?s\s+next\s+move|"
    r"next\s+move|my\s+answer)\W*?[:=-]\s*", re.IGNORECASE)


def _normalise(reply: str) -> str:
    text = _PREFIX.sub("", reply.strip(), count=1).lower()
    text = re.sub(r"[`*#\"'“”‘’\[\](){}<>]", " ", text)
    text = re.sub(r"[-–—/|,;:.!?=]+", " ", text)
    return " ".join(text.split())


def parse_reply(reply: str) -> str | None:
    """The joint class a free-text reply names (e.g. ``"Question|ALL"``), or None if it does
    not name both an addressee and a dialogue act. Tolerates case, punctuation, markdown,
    either order, synonyms ("group", "everyone" -> ALL; "individual", "Person 2", "left" ->
    INDIVIDUAL) and fine act names ("Opinion Question" -> Question, "Comment" ->
    Acknowledgement, "Negative Answer" -> Answer)."""
    if not isinstance(reply, str):
        return None
    text = _normalise(reply)
    if not text:
        return None
    # The joint class spelled as in JOINT_CLASSES ("Answer|ALL") is handled by the aliases too.
    act = _first_label(text, _ACT_PATTERNS)
    addr = _first_label(text, _ADDR_PATTERNS)
    if act is None or addr is None:
        return None
    return joint_class(act, addr)


def rank_scores(ranked: Sequence[str], n_classes: int = N_CLASSES) -> np.ndarray:
    """Borda scores of a ranking over the joint classes, normalised to sum to 1.

    Rank r (0-based) of m ranked classes scores ``C - r``; the ``C - m`` unranked classes share
    the remaining points ``1 + ... + (C - m)`` equally, so each scores ``(C - m + 1) / 2``,
    which is below every ranked class. No ranking at all gives the uniform vector."""
    c = n_classes
    out = np.full(c, 0.0)
    m = len(ranked)
    if len(set(ranked)) != m:
        raise ValueError(f"ranking has repeated classes: {list(ranked)}")
    idx = [JOINT_INDEX[r] for r in ranked]
    out[:] = (c - m + 1) / 2.0
    for r, j in enumerate(idx):
        out[j] = c - r
    return out / out.sum()


# --------------------------------------------------------------------------------------
# Prompt
# --------------------------------------------------------------------------------------


def _role(conv: Conversation, name: str | None) -> str:
    if name is None:
        return "unknown"
    if name == ALL:
        return "everyone"
    if name == conv.robot:
        return "Robot"
    return f"Person {conv.slot_of(name)}"


def render_turn(conv: Conversation, turn: Turn, show_act: bool = True) -> str:
    """``Person 1 -> Robot [Factual Question]: Where is the lift?`` (names become roles)."""
    head = f"{_role(conv, turn.speaker)} -> {_role(conv, turn.addressee)}"
    if show_act:
        head += f" [{turn.dialogue_act}]"
    text = " ".join(turn.text.split())
    return f"{head}: {text}" if text else head


def render_history(conv: Conversation, after_turn: int, history: int = 5,
                   show_acts: bool = True) -> str:
    """The ``history`` turns before decision point ``after_turn`` (oldest first)."""
    turns = conv.turns[max(0, after_turn - history):after_turn]
    if not turns:
        return "(the conversation has not started yet)"
    return "\n".join(render_turn(conv, t, show_acts) for t in turns)


def people_line(conv: Conversation) -> str:
    n = len(conv.humans)
    roles = ", ".join(f"Person {k}" for k in range(1, n + 1))
    return f"Participants: Robot and {n} {'person' if n == 1 else 'people'} ({roles})."


def system_prompt(context: str) -> str:
    """Parts (i) and (ii): the dataset context, the task and the valid labels."""
    lines = [H_TASK, context, TASK, "", H_LABELS, "Addressee (whom the robot addresses):"]
    lines += [f"- {a}: {d}" for a, d in ADDRESSEE_DEFINITIONS.items()]
    lines += ["", "Dialogue act (what the robot does):"]
    lines += [f"- {leaf}: {ACT_DEFINITIONS[leaf]}" for leaf in LEAVES]
    lines += ["", ANSWER_FORMAT]
    return "\n".join(lines)


@dataclass(frozen=True)
class Example:
    """A training decision point shown to the LLM with its true behaviour."""

    conversation_id: str
    after_turn: int
    label: str   # joint class name


def user_prompt(conv: Conversation, after_turn: int, examples: Sequence[tuple[Example, str]],
                avoid: Sequence[str], history: int = 5, show_acts: bool = True) -> str:
    """Parts (v), (iii) and (iv): the examples (with their rendered histories), the dialogue
    history of this decision point and the answers to avoid."""
    lines = [H_EXAMPLES]
    if not examples:
        lines.append("(no examples)")
    for k, (ex, rendered) in enumerate(examples, 1):
        lines += [f"Example {k}", "Dialogue history:", rendered,
                  f"{NEXT_MOVE} {answer_text(ex.label)}", ""]
    lines += ["", f"{H_HISTORY} (the {history} most recent turns, oldest first)",
              people_line(conv), render_history(conv, after_turn, history, show_acts), ""]
    lines.append(H_AVOID)
    if avoid:
        lines.append("These answers were already given; choose a different combination:")
        lines += [f"- {answer_text(a)}" for a in avoid]
    else:
        lines.append("None.")
    lines += ["", H_ANSWER, "What does the robot do next? " + ANSWER_FORMAT]
    return "\n".join(lines)
