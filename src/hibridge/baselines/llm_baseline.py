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
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from hibridge.baselines._base import FlatBaseline, check_y, read_saved
from hibridge.baselines.llm_prompt import (
    CONTEXTS,
    N_CLASSES,
    Example,
    context_for,
    parse_reply,
    rank_scores,
    render_history,
    system_prompt,
    user_prompt,
)
from hibridge.data.schema import Conversation, Dataset
from hibridge.errors import BundleError, ConfigError, DataError, HyperparameterError, ServiceError
from hibridge.llm import ChatBackend, LLMClient, LLMConfig
from hibridge.models.base import Prediction, entropy
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import JOINT_CLASSES, JOINT_INDEX, top_k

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
                raise HyperparameterError(f"LLM baseline: {key} must be an integer in "
                                          f"{low}..{high}, got {v!r}")
        self._cache: dict[str, str] = {}
        self.n_queries_ = self.n_invalid_ = self.n_repeats_ = self.n_cache_hits_ = 0
        self.rankings_: list[list[str]] = []

    @staticmethod
    def _context_text(context: str) -> str:
        if context in CONTEXTS:
            return CONTEXTS[context]
        if len(context.split()) < 4:
            raise HyperparameterError(f"unknown LLM context {context!r}; use auto, "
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
        return top_k(self.predict_proba(X, keys=keys), JOINT_CLASSES, k)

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
