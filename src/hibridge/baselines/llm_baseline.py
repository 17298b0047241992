"""The LLM prompt baseline (paper Sec. 5.2, after Addlesee et al.).

An LLM reads the transcript, not the 158 features: for each decision point the prompt holds
(i) the dataset context and the task, (ii) the valid addressee and dialogue-act labels with their
definitions, (iii) the dialogue history truncated to the 5 most recent turns (speakers rendered as
roles: "Robot", "Person 1", ...), (iv) the answers to avoid and (v) three worked examples taken
from the training rows. It is queried with temperature 1, top-p 1 and at most 40 tokens. A ranking
(for Hit@k) comes from re-asking with the earlier answers to avoid until 5 distinct answers are
collected or too many replies were malformed / repeated. The ranking is turned into a score
vector over the 10 joint classes by Borda count (rank r of m ranked answers scores C - r; the
unranked classes share the remaining points equally), normalised to sum to 1: these are ranks,
not calibrated probabilities.

The baseline only runs when the user configures an endpoint (``hibridge.llm``); its rows are
identified by ``keys = (conversation_ids, after_turns)`` because the features alone do not hold
the words that were said.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from hibridge.baselines._base import FlatBaseline, check_y, read_saved
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import BundleError, ConfigError, DataError, ServiceError
from hibridge.llm import ChatBackend, LLMClient, LLMConfig
from hibridge.models.base import Prediction, entropy
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import (
    ALL,
    FINE_ACTS,
    FINE_TO_LEAF,
    INDIVIDUAL,
    JOINT_CLASSES,
    JOINT_INDEX,
    LEAVES,
    joint_class,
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
    leaf, addr = class_name.split("|")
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


# --------------------------------------------------------------------------------------
# The baseline
# --------------------------------------------------------------------------------------

Keys = Any  # (conversation_ids, after_turns) or anything with .conversation_id/.after_turn


def _keys(keys: Keys, n: int | None, what: str) -> list[tuple[str, int]]:
    if keys is None:
        raise ConfigError(
            f"the LLM baseline needs the transcript of every row: pass {what}(..., "
            "keys=(conversation_ids, after_turns)) (the DecisionPoints fields)")
    if hasattr(keys, "conversation_id") and hasattr(keys, "after_turn"):
        cids, turns = keys.conversation_id, keys.after_turn
    else:
        try:
            cids, turns = keys
        except (TypeError, ValueError):
            raise ConfigError("keys must be a pair (conversation_ids, after_turns)") from None
    cids, turns = list(cids), [int(t) for t in turns]
    if len(cids) != len(turns):
        raise DataError(f"keys: {len(cids)} conversation ids but {len(turns)} after_turns")
    if n is not None and len(cids) != n:
        raise DataError(f"keys have {len(cids)} rows but X has {n}")
    return [(str(c), t) for c, t in zip(cids, turns, strict=True)]


class LLMBaseline(FlatBaseline):
    """Prompted LLM over the flat hierarchy (the 10 joint classes), BehaviourModel-like.

    ``context`` is a key of ``CONTEXTS``, ``"auto"`` (from the dataset's name: simulator
    scenarios, SPRING -> clinic, AMI -> meeting, else generic) or a sentence of your own.
    ``fit`` only picks the ``n_examples`` prompt examples from the training rows (one per
    class first, in a seed-determined order); ``predict_proba`` asks the LLM. Counters
    ``n_queries_``, ``n_invalid_``, ``n_repeats_``, ``n_cache_hits_`` and ``rankings_`` (the
    last predicted rankings) describe the run."""

    name: ClassVar[str] = "llm"
    #: fit/predict_proba need ``keys=(conversation_ids, after_turns)`` besides X.
    needs_keys: ClassVar[bool] = True
    defaults: ClassVar[dict[str, Any]] = {
        "context": "auto", "n_examples": 3, "history": 5, "top_k": 5, "max_failures": 3,
        "show_acts": True, "temperature": 1.0, "top_p": 1.0, "max_tokens": 40,
    }

    def __init__(self, client: ChatBackend | None, dataset: Dataset | Sequence[Conversation], *,
                 context: str = "auto", n_examples: int = 3, history: int = 5,
                 top_k: int = 5, max_failures: int = 3, show_acts: bool = True, seed: int = 0,
                 params: dict[str, Any] | None = None):
        merged = {"context": context, "n_examples": n_examples, "history": history,
                  "top_k": top_k, "max_failures": max_failures, "show_acts": show_acts}
        merged.update(params or {})
        super().__init__(seed=seed, params=merged)
        if client is None:
            raise ServiceError(
                "the LLM baseline needs an OpenAI-compatible endpoint: set "
                "HIBRIDGE_LLM_BASE_URL and HIBRIDGE_LLM_MODEL (and HIBRIDGE_LLM_API_KEY if "
                "needed), or leave 'llm' out of the baselines")
        if not callable(getattr(client, "chat", None)):
            raise ConfigError("client must have a chat(messages, ...) method (an LLMClient)")
        self.client = client
        self._conversations = {c.conversation_id: c for c in dataset}
        p = self.params
        context_key = str(p["context"])
        if context_key == "auto":
            context_key = context_for(dataset)
        self.context_text = self._context_text(context_key)
        for key, low, high in (("n_examples", 0, 20), ("history", 1, 50), ("top_k", 1, N_CLASSES),
                               ("max_failures", 0, 50), ("max_tokens", 1, 4096)):
            v = p[key]
            if not isinstance(v, int) or isinstance(v, bool) or not low <= v <= high:
                raise ConfigError(f"LLM baseline: {key} must be an integer in {low}..{high}, "
                                  f"got {v!r}")
        self._cache: dict[str, str] = {}
        self.n_queries_ = self.n_invalid_ = self.n_repeats_ = self.n_cache_hits_ = 0
        self.rankings_: list[list[str]] = []

    @staticmethod
    def _context_text(context: str) -> str:
        if context in CONTEXTS:
            return CONTEXTS[context]
        if len(context.split()) < 4:
            raise ConfigError(f"unknown LLM context {context!r}; use auto, "
                              f"{', '.join(CONTEXTS)} or a sentence describing the setting")
        return context

    # -- lookup -------------------------------------------------------------------------

    def _point(self, cid: str, after_turn: int) -> Conversation:
        conv = self._conversations.get(cid)
        if conv is None:
            raise DataError(f"LLM baseline: conversation {cid!r} is not in the dataset it was "
                            "given; pass the dataset the decision points came from")
        if not 0 <= after_turn <= len(conv):
            raise DataError(f"LLM baseline: conversation {cid!r} has {len(conv)} turns, no "
                            f"decision point after turn {after_turn}")
        return conv

    # -- fit ----------------------------------------------------------------------------

    def fit(self, X: np.ndarray | None, y: np.ndarray, *, keys: Keys = None,
            X_val: np.ndarray | None = None, y_val: np.ndarray | None = None,
            progress: ProgressCallback | None = None) -> Self:
        """Pick the prompt examples among the labelled training rows (deterministic by seed):
        a seed-shuffled order, one example per class first, rows with some history first."""
        n = len(y) if X is None else len(X)
        y = check_y(y, n)
        rows = _keys(keys, n, "fit")
        for cid, t in rows:
            self._point(cid, t)
        rng = np.random.default_rng(self.seed)
        order = [int(i) for i in rng.permutation(n)]
        order.sort(key=lambda i: rows[i][1] == 0)  # stable: rows with history first
        chosen: list[int] = []
        used: set[int] = set()
        for i in order:
            if len(chosen) == self.params["n_examples"]:
                break
            if int(y[i]) not in used:
                chosen.append(i)
                used.add(int(y[i]))
        for i in order:
            if len(chosen) >= self.params["n_examples"]:
                break
            if i not in chosen:
                chosen.append(i)
        self.examples_ = [Example(rows[i][0], rows[i][1], JOINT_CLASSES[int(y[i])])
                          for i in chosen]
        self.fitted_ = True
        if progress:
            progress(f"baseline {self.name}", 1, 1)
        return self

    # -- prompting ----------------------------------------------------------------------

    def messages(self, conversation_id: str, after_turn: int,
                 avoid: Sequence[str] = ()) -> list[dict[str, str]]:
        """The chat messages for one decision point (system: parts i-ii; user: v, iii, iv)."""
        self._check_fitted()
        conv = self._point(conversation_id, after_turn)
        p = self.params
        shown = [(ex, render_history(self._point(ex.conversation_id, ex.after_turn),
                                     ex.after_turn, p["history"], p["show_acts"]))
                 for ex in self.examples_]
        return [{"role": "system", "content": system_prompt(self.context_text)},
                {"role": "user", "content": user_prompt(conv, after_turn, shown, avoid,
                                                        p["history"], p["show_acts"])}]

    def _ask(self, messages: list[dict[str, str]], attempt: int) -> str:
        p = self.params
        blob = json.dumps([messages, p["temperature"], p["top_p"], p["max_tokens"], attempt],
                          sort_keys=True)
        key = hashlib.sha256(blob.encode()).hexdigest()
        if key in self._cache:
            self.n_cache_hits_ += 1
            return self._cache[key]
        self.n_queries_ += 1
        reply = self.client.chat(messages, temperature=float(p["temperature"]),
                                 top_p=float(p["top_p"]), max_tokens=int(p["max_tokens"]))
        self._cache[key] = reply
        return reply

    def rank(self, conversation_id: str, after_turn: int) -> list[str]:
        """Up to ``top_k`` distinct joint classes, best first, by re-asking with the earlier
        answers to avoid; a malformed or repeated reply is re-asked, at most ``max_failures``
        times per decision point, then the ranking stays shorter."""
        ranked: list[str] = []
        failures = 0
        attempts: dict[int, int] = {}
        while len(ranked) < self.params["top_k"] and failures <= self.params["max_failures"]:
            msgs = self.messages(conversation_id, after_turn, ranked)
            attempt = attempts.get(len(ranked), 0)
            attempts[len(ranked)] = attempt + 1
            parsed = parse_reply(self._ask(msgs, attempt))
            if parsed is None:
                self.n_invalid_ += 1
                failures += 1
            elif parsed in ranked:
                self.n_repeats_ += 1
                failures += 1
            else:
                ranked.append(parsed)
        return ranked

    def run_stats(self) -> dict[str, int]:
        """Counters of this run, for reports: queries sent, cache hits, malformed and repeated
        replies, and rows whose ranking stayed shorter than ``top_k``."""
        short = sum(1 for r in self.rankings_ if len(r) < self.params["top_k"])
        return {"queries": self.n_queries_, "cache_hits": self.n_cache_hits_,
                "invalid_replies": self.n_invalid_, "repeated_replies": self.n_repeats_,
                "short_rankings": short}

    # -- prediction ---------------------------------------------------------------------

    def rankings(self, X: np.ndarray | None, *, keys: Keys = None,
                 progress: ProgressCallback | None = None) -> list[list[str]]:
        self._check_fitted()
        rows = _keys(keys, None if X is None else len(X), "predict_proba")
        out = []
        for k, (cid, t) in enumerate(rows):
            out.append(self.rank(cid, t))
            if progress:
                progress(f"baseline {self.name}", k + 1, len(rows))
        self.rankings_ = out
        return out

    def predict_proba(self, X: np.ndarray | None, *, keys: Keys = None,
                      progress: ProgressCallback | None = None) -> np.ndarray:
        """(n, 10) Borda scores of the LLM's rankings (rows sum to 1; ranks, not calibrated
        probabilities)."""
        ranked = self.rankings(X, keys=keys, progress=progress)
        if not ranked:
            return np.zeros((0, N_CLASSES))
        return np.stack([rank_scores(r) for r in ranked])

    def _proba(self, X: np.ndarray) -> np.ndarray:  # FlatBaseline hook; keys are required
        raise ConfigError("the LLM baseline needs keys=(conversation_ids, after_turns)")

    def head_proba(self, X: np.ndarray | None, *, keys: Keys = None) -> dict[str, np.ndarray]:
        return {self.hierarchy.root: self.predict_proba(X, keys=keys)}

    def predict(self, X: np.ndarray | None, *, keys: Keys = None) -> Prediction:
        proba = self.predict_proba(X, keys=keys)
        zeros = np.zeros(len(proba))
        h = entropy(proba)
        root = self.hierarchy.root
        return Prediction(proba=proba, entropy=h, mutual_information=zeros,
                          head_proba={root: proba}, head_entropy={root: h},
                          head_mutual_information={root: zeros.copy()})

    def top_k(self, X: np.ndarray | None, k: int = 3, *,
              keys: Keys = None) -> list[list[tuple[str, float]]]:
        proba = self.predict_proba(X, keys=keys)
        order = np.argsort(-proba, axis=1, kind="stable")[:, :k]
        return [[(JOINT_CLASSES[j], float(proba[i, j])) for j in row]
                for i, row in enumerate(order)]

    # -- persistence (examples and settings; the replies are not a model) -----------------

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"examples": [[e.conversation_id, e.after_turn, e.label]
                             for e in self.examples_],
                "context_text": self.context_text}, {}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.examples_ = [Example(str(c), int(t), str(lbl)) for c, t, lbl in meta["examples"]]
        for e in self.examples_:
            if e.label not in JOINT_INDEX:
                raise ConfigError(f"saved LLM baseline has an unknown example label {e.label!r}")

    @classmethod
    def load(cls, directory: str | Path, client: ChatBackend | None = None,
             dataset: Dataset | Sequence[Conversation] | None = None) -> Self:
        """Rebuild a saved LLM baseline; it needs the client and the dataset again (the
        transcript is not stored in the model directory)."""
        if dataset is None:
            raise ConfigError("loading the LLM baseline needs the dataset its examples come from")
        config, arrays = read_saved(directory)
        if config["baseline"] != cls.name:
            raise BundleError(f"{directory}: holds baseline {config['baseline']!r}, not 'llm'")
        params = dict(config.get("params", {}))
        obj = cls(client, dataset, seed=config.get("seed", 0), params=params)
        obj._set_state(config.get("state", {}), arrays)
        obj.fitted_ = True
        return obj


def make_llm_baseline(dataset: Dataset | Sequence[Conversation], *,
                      client: ChatBackend | None = None, config: LLMConfig | None = None,
                      seed: int = 0, params: dict[str, Any] | None = None) -> LLMBaseline:
    """The LLM baseline on ``client``, else on ``config``, else on the endpoint configured in the
    environment; a clear ServiceError when none is configured."""
    if client is None:
        cfg = config if config is not None else LLMConfig.from_env()
        client = None if cfg is None else LLMClient(cfg)
    return LLMBaseline(client, dataset, seed=seed, params=params)


def make_llm_baseline_for(dataset: Dataset | Sequence[Conversation], *, seed: int = 0,
                          params: dict[str, Any] | None = None) -> LLMBaseline:
    """The evaluation protocol's constructor (one per fold): the environment's endpoint, the
    fold's seed and the user's ``--params`` for ``llm``. Re-exported by ``hibridge.baselines``."""
    return make_llm_baseline(dataset, seed=seed, params=params)
