"""A trainable perception: a text classifier for the dialogue act and the addressee of a turn.

``train_tagger(dataset)`` learns, from any canonical table with text, two multinomial logistic
regressions (scikit-learn) over the same features:

- TF-IDF of word 1-2-grams and of character 2-5-grams (within word boundaries) of the text,
  with sublinear term frequency and l2 row normalisation;
- a few context one-hots: who spoke the previous turn (nobody / the robot / this speaker /
  another human), its dialogue act, and whom it addressed relative to this speaker (nobody /
  unknown / this speaker / the group / the robot / someone else), plus whether the text names
  the robot or another participant.

The **addressee** is learnt as a *relative role*, so a tagger trained on one group works for
any other names: ``ROBOT``, ``ALL``, ``LAST`` (the most recent other human who spoke) or
``OTHER`` (another human). Mentions of participants in the text are replaced by role tokens
(``__robot__``, ``__last__``, ``__other__``) before featurising, and at run time the role is
mapped back to a name (``role_to_name``).

A tagger directory holds ``tagger.json`` (format, configuration, vocabularies, classes,
context feature names, the training report, SHA-256 checksums) and ``weights.safetensors``
(IDF vectors, coefficients and intercepts as float64 arrays). Nothing is pickled: prediction
is recomputed from the arrays with numpy (``Tagger.predict_proba``), by the same code that
featurised the training rows.

``cross_validate`` measures a perception (the rules, or a tagger trained inside each fold)
by folds grouped by conversation: fine-act, leaf-act and addressee accuracy on every human
turn, each turn seeing the gold labels of the turns before it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import BundleDamagedError, BundleError, ConfigError, DataError
from hibridge.runtime.perception import (
    Perceived,
    Perception,
    RuleBasedPerception,
    cased_text,
    is_cased,
    name_spans,
)
from hibridge.taxonomy import ALL, FINE_ACTS, FINE_TO_LEAF

TAGGER_FORMAT_NAME = "hibridge-tagger"
#: 2: names in the text are read by the rule perception's rule (``normalise_text``); a
#: version-1 tagger learnt from other tokens and is refused, to be retrained.
TAGGER_FORMAT_VERSION = 2
TAGGER_FILE = "tagger.json"
TAGGER_WEIGHTS = "weights.safetensors"

#: Relative addressee roles (see the module docstring).
ROBOT_ROLE, ALL_ROLE, LAST_ROLE, OTHER_ROLE = "ROBOT", "ALL", "LAST", "OTHER"
ADDRESSEE_ROLES: tuple[str, ...] = (ROBOT_ROLE, ALL_ROLE, LAST_ROLE, OTHER_ROLE)


@dataclass(frozen=True)
class TaggerConfig:
    """Hyperparameters of ``train_tagger`` (the defaults were chosen by grouped CV on SPRING
    and AMI; see the README)."""

    word_ngrams: tuple[int, int] = (1, 2)
    char_ngrams: tuple[int, int] = (2, 5)
    min_df: int = 2
    C: float = 3.0
    context_weight: float = 1.0
    rule_features: bool = True
    max_iter: int = 2000

    def to_dict(self) -> dict[str, Any]:
        return {"word_ngrams": list(self.word_ngrams), "char_ngrams": list(self.char_ngrams),
                "min_df": self.min_df, "C": self.C, "context_weight": self.context_weight,
                "rule_features": self.rule_features, "max_iter": self.max_iter}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TaggerConfig:
        return cls(tuple(d["word_ngrams"]), tuple(d["char_ngrams"]), int(d["min_df"]),
                   float(d["C"]), float(d["context_weight"]), bool(d["rule_features"]),
                   int(d["max_iter"]))


# --------------------------------------------------------------------------------------
# Roles and context
# --------------------------------------------------------------------------------------


def last_other_human(speaker: str, history: Sequence[Turn], robot: str) -> str | None:
    """The most recent human speaker other than ``speaker`` (None if nobody yet)."""
    for t in reversed(history):
        if t.speaker not in (speaker, robot):
            return t.speaker
    return None


def addressee_role(speaker: str, addressee: str | None, history: Sequence[Turn],
                   robot: str) -> str | None:
    """The relative role of ``addressee`` for a turn by ``speaker`` (None when unknown)."""
    if addressee is None or addressee == speaker:
        return None
    if addressee == robot:
        return ROBOT_ROLE
    if addressee == ALL:
        return ALL_ROLE
    return LAST_ROLE if addressee == last_other_human(speaker, history, robot) else OTHER_ROLE


def role_to_name(role: str, speaker: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> str:
    """A role back to a name: LAST = the most recent other human (else the first other
    participant), OTHER = another human who is not LAST (else LAST)."""
    if role == ROBOT_ROLE:
        return robot
    if role == ALL_ROLE:
        return ALL
    others = [p for p in participants if p not in (speaker, robot, ALL)]
    last = last_other_human(speaker, history, robot)
    if role == OTHER_ROLE:
        rest = [p for p in others if p != last]
        if rest:
            return rest[0]
    if last is not None:
        return last
    return others[0] if others else robot


_ROBOT_WORD = re.compile(r"\brobot\b", re.IGNORECASE)


def normalise_text(speaker: str, text: str, history: Sequence[Turn],
                   participants: Sequence[str], robot: str) -> str:
    """Lower-cased text with participant names replaced by their role tokens. A name counts
    where the rule perception's does (:func:`hibridge.runtime.perception.name_spans`: in
    cased text only capitalised, never "Will you ..." for Will, never a name of one or two
    letters), and the robot is also called "robot"."""
    t = cased_text(text)
    cased = is_cased(t)
    last = last_other_human(speaker, history, robot)
    for name in sorted({*participants, robot}, key=len, reverse=True):
        if name == ALL:
            continue
        if name == robot:
            token = "__robot__"
        elif name == speaker:
            token = "__self__"
        elif name == last:
            token = "__last__"
        else:
            token = "__other__"
        for start, end in reversed(name_spans(t, name, cased)):
            t = t[:start] + token + t[end:]
        if name == robot:  # "the robot" calls it whatever its name, as for the rules
            t = _ROBOT_WORD.sub(token, t)
    return t.lower()


_RULES = RuleBasedPerception()


def context_features(speaker: str, text: str, history: Sequence[Turn], robot: str,
                     raw_text: str | None = None, participants: Sequence[str] = (),
                     rules: bool = False) -> list[str]:
    """Names of the active context one-hots of a turn (module docstring); ``rules`` adds
    the rule-based perception's act, leaf and addressee role of ``raw_text``."""
    feats: list[str] = []
    if rules and raw_text is not None:
        p = _RULES.perceive(speaker, raw_text, history, participants, robot)
        feats.append(f"rule_act={p.dialogue_act}")
        feats.append(f"rule_leaf={FINE_TO_LEAF[p.dialogue_act]}")
        feats.append(f"rule_addressee={addressee_role(speaker, p.addressee, history, robot)}")
    prev = history[-1] if history else None
    if prev is None:
        feats += ["prev_speaker=none", "prev_act=none", "prev_addressee=none"]
    else:
        who = ("robot" if prev.speaker == robot else "self" if prev.speaker == speaker
               else "other")
        feats.append(f"prev_speaker={who}")
        feats.append(f"prev_act={prev.dialogue_act}")
        feats.append(f"prev_act_by={who}:{FINE_TO_LEAF.get(prev.dialogue_act, '?')}")
        a = prev.addressee
        rel = ("unknown" if a is None else "me" if a == speaker else "all" if a == ALL
               else "robot" if a == robot else "other")
        feats.append(f"prev_addressee={rel}")
    if "__robot__" in text:
        feats.append("names_robot")
    if "__last__" in text or "__other__" in text:
        feats.append("names_human")
    return feats


# --------------------------------------------------------------------------------------
# Featurisation (shared by training and prediction)
# --------------------------------------------------------------------------------------


@dataclass
class _Featuriser:
    config: TaggerConfig
    word_vocab: dict[str, int] = field(default_factory=dict)
    char_vocab: dict[str, int] = field(default_factory=dict)
    context_vocab: dict[str, int] = field(default_factory=dict)
    word_idf: np.ndarray = field(default_factory=lambda: np.zeros(0))
    char_idf: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def _counters(self) -> tuple[Any, Any]:
        """Count vectorisers (cached once the vocabularies are known: building them costs
        more than featurising one utterance)."""
        cached = self.__dict__.get("_cache")
        if cached is not None and cached[0] is self.word_vocab and cached[1] is self.char_vocab:
            return cached[2], cached[3]
        from sklearn.feature_extraction.text import CountVectorizer

        c = self.config
        word = CountVectorizer(analyzer="word", ngram_range=tuple(c.word_ngrams),
                               token_pattern=r"(?u)\b\w\w+\b|[?!]", lowercase=False,
                               vocabulary=self.word_vocab or None, min_df=c.min_df)
        char = CountVectorizer(analyzer="char_wb", ngram_range=tuple(c.char_ngrams),
                               lowercase=False, vocabulary=self.char_vocab or None,
                               min_df=c.min_df)
        if self.word_vocab and self.char_vocab:
            self.__dict__["_cache"] = (self.word_vocab, self.char_vocab, word, char)
        return word, char

    def fit(self, texts: Sequence[str], contexts: Sequence[list[str]]) -> None:
        word, char = self._counters()
        for vec, attr, idf_attr in ((word, "word_vocab", "word_idf"),
                                    (char, "char_vocab", "char_idf")):
            counts = vec.fit_transform(texts)
            setattr(self, attr, {k: int(v) for k, v in vec.vocabulary_.items()})
            n = counts.shape[0]
            df = np.bincount(counts.indices, minlength=counts.shape[1]).astype(np.float64)
            setattr(self, idf_attr, np.log((1.0 + n) / (1.0 + df)) + 1.0)
        names = sorted({f for c in contexts for f in c})
        self.context_vocab = {n: i for i, n in enumerate(names)}

    def transform(self, texts: Sequence[str], contexts: Sequence[list[str]]) -> Any:
        from scipy import sparse
        from sklearn.preprocessing import normalize

        word, char = self._counters()
        blocks = []
        for vec, idf in ((word, self.word_idf), (char, self.char_idf)):
            counts = vec.transform(texts).astype(np.float64).tocsr()
            counts.data = 1.0 + np.log(counts.data)
            blocks.append(normalize(counts @ sparse.diags(idf), norm="l2"))
        rows, cols = [], []
        for i, ctx in enumerate(contexts):
            for f in ctx:
                j = self.context_vocab.get(f)
                if j is not None:
                    rows.append(i)
                    cols.append(j)
        ctx_m = sparse.csr_matrix((np.full(len(rows), self.config.context_weight),
                                   (rows, cols)), shape=(len(texts), len(self.context_vocab)))
        blocks.append(ctx_m)
        return sparse.hstack(blocks, format="csr")


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


@dataclass
class _Head:
    classes: tuple[str, ...]
    coef: np.ndarray       # (k, d) or (1, d) for a binary problem
    intercept: np.ndarray  # (k,) or (1,)

    def proba(self, X: Any) -> np.ndarray:
        z = np.asarray(X @ self.coef.T) + self.intercept
        if len(self.classes) == 1:
            return np.ones((z.shape[0], 1))
        if self.coef.shape[0] == 1:  # sklearn's binary layout
            p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
            return np.stack([1.0 - p1, p1], axis=1)
        return _softmax(z)


def _fit_head(X: Any, y: Sequence[str], config: TaggerConfig) -> _Head:
    from sklearn.linear_model import LogisticRegression

    classes = tuple(sorted(set(y)))
    if len(classes) == 1:
        return _Head(classes, np.zeros((1, X.shape[1])), np.zeros(1))
    clf = LogisticRegression(C=config.C, max_iter=config.max_iter)
    clf.fit(X, list(y))
    return _Head(tuple(str(c) for c in clf.classes_), clf.coef_.astype(np.float64),
                 clf.intercept_.astype(np.float64))


# --------------------------------------------------------------------------------------
# The tagger
# --------------------------------------------------------------------------------------


@dataclass
class Tagger:
    """A trained act + addressee text classifier that implements ``Perception``."""

    featuriser: _Featuriser
    act_head: _Head
    addressee_head: _Head
    report: dict[str, Any] = field(default_factory=dict)
    directory: Path | None = None
    source = "tagger"

    @property
    def config(self) -> TaggerConfig:
        return self.featuriser.config

    def _rows(self, items: Sequence[tuple[str, str, Sequence[Turn], Sequence[str], str]]
              ) -> Any:
        texts, ctxs = [], []
        for speaker, text, history, participants, robot in items:
            t = normalise_text(speaker, text, history, participants, robot)
            texts.append(t)
            ctxs.append(context_features(speaker, t, history, robot, text, participants,
                                         self.config.rule_features))
        return self.featuriser.transform(texts, ctxs)

    def predict_proba(self, items: Sequence[tuple[str, str, Sequence[Turn], Sequence[str],
                                                  str]]) -> tuple[np.ndarray, np.ndarray]:
        """(act probabilities over ``act_head.classes``, role probabilities over
        ``addressee_head.classes``) for (speaker, text, history, participants, robot) rows."""
        X = self._rows(items)
        return self.act_head.proba(X), self.addressee_head.proba(X)

    def perceive(self, speaker: str, text: str, history: Sequence[Turn],
                 participants: Sequence[str], robot: str) -> Perceived:
        """The most probable act and addressee role (mapped to a name)."""
        parts = list(participants)
        if robot not in parts:
            parts.insert(0, robot)
        pa, pr = self.predict_proba([(speaker, text, history, parts, robot)])
        act = self.act_head.classes[int(np.argmax(pa[0]))]
        role = self.addressee_head.classes[int(np.argmax(pr[0]))]
        addressee = role_to_name(role, speaker, history, parts, robot)
        return Perceived(act, None if addressee == speaker else addressee, "tagger")

    # -- persistence --------------------------------------------------------------------

    def save(self, directory: str | Path) -> None:
        """Write the tagger directory atomically (module docstring)."""
        from safetensors.numpy import save as st_save

        from hibridge._atomic import atomic_directory, atomic_write_bytes, atomic_write_text
        from hibridge.models.persistence import sha256_file, sha256_json

        f = self.featuriser
        arrays = {"word_idf": f.word_idf, "char_idf": f.char_idf,
                  "act_coef": self.act_head.coef, "act_intercept": self.act_head.intercept,
                  "addressee_coef": self.addressee_head.coef,
                  "addressee_intercept": self.addressee_head.intercept}
        arrays = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in arrays.items()}

        def vocab_list(v: dict[str, int]) -> list[str]:
            out = [""] * len(v)
            for term, i in v.items():
                out[i] = term
            return out

        config = {"tagger": self.config.to_dict(),
                  "word_vocabulary": vocab_list(f.word_vocab),
                  "char_vocabulary": vocab_list(f.char_vocab),
                  "context_features": vocab_list(f.context_vocab),
                  "act_classes": list(self.act_head.classes),
                  "addressee_classes": list(self.addressee_head.classes),
                  "report": self.report}
        d = Path(directory)
        if d.exists() and (not d.is_dir() or (any(d.iterdir()) and not is_tagger_dir(d))):
            raise BundleError(f"refusing to overwrite {d}: it is not empty and not a hibridge "
                              f"tagger directory; choose another output directory")
        with atomic_directory(d) as tmp:
            # the bytes through the shared writer: safetensors' save_file makes 0600 files
            atomic_write_bytes(tmp / TAGGER_WEIGHTS, st_save(arrays))
            doc = {"format": f"{TAGGER_FORMAT_NAME}/{TAGGER_FORMAT_VERSION}", "config": config,
                   "config_sha256": sha256_json(config),
                   "files": {TAGGER_WEIGHTS: sha256_file(tmp / TAGGER_WEIGHTS)}}
            atomic_write_text(tmp / TAGGER_FILE, json.dumps(doc, indent=1) + "\n")
        self.directory = d


def is_tagger_dir(path: str | Path) -> bool:
    """Whether ``path`` looks like a tagger directory (has tagger.json)."""
    return (Path(path) / TAGGER_FILE).is_file()


def _retrain(d: Path) -> str:
    """What to do about a damaged tagger ``d``."""
    from hibridge.models.persistence import retrain_remedy

    return retrain_remedy(d, "train-tagger")


def load_tagger(directory: str | Path) -> Tagger:
    """Load and verify a tagger directory (checksums, format, shapes)."""
    from safetensors.numpy import load_file

    from hibridge.models.persistence import check_format, read_json, sha256_json, verify_files

    d = Path(directory)
    if not d.is_dir():
        raise BundleError(f"{d} is not a tagger directory (it does not exist)")
    doc = read_json(d / TAGGER_FILE, "hibridge tagger")
    check_format(doc.get("format"), str(d / TAGGER_FILE), TAGGER_FORMAT_NAME,
                 TAGGER_FORMAT_VERSION, oldest=TAGGER_FORMAT_VERSION,
                 too_old=f"{d} is a tagger of an older hibridge ({doc.get('format')}), which "
                         f"read participants' names in the text differently; train it again "
                         f"with hibridge train-tagger DATA --out {d} --force")
    cfg = doc.get("config")
    if not isinstance(cfg, dict) or sha256_json(cfg) != doc.get("config_sha256"):
        raise BundleDamagedError(f"{d} was modified: checksum mismatch for the config in "
                                 f"{TAGGER_FILE}; {_retrain(d)}")
    try:
        verify_files(d, doc.get("files"))
    except BundleDamagedError as e:
        raise BundleDamagedError(f"{e}; {_retrain(d)}") from None
    try:
        arrays = load_file(str(d / TAGGER_WEIGHTS))
        f = _Featuriser(TaggerConfig.from_dict(cfg["tagger"]))
        f.word_vocab = {t: i for i, t in enumerate(cfg["word_vocabulary"])}
        f.char_vocab = {t: i for i, t in enumerate(cfg["char_vocabulary"])}
        f.context_vocab = {t: i for i, t in enumerate(cfg["context_features"])}
        f.word_idf, f.char_idf = arrays["word_idf"], arrays["char_idf"]
        act = _Head(tuple(cfg["act_classes"]), arrays["act_coef"], arrays["act_intercept"])
        addr = _Head(tuple(cfg["addressee_classes"]), arrays["addressee_coef"],
                     arrays["addressee_intercept"])
    except (KeyError, TypeError, ValueError) as e:
        raise BundleDamagedError(f"{d} is damaged: {e}; {_retrain(d)}") from e
    width = len(f.word_vocab) + len(f.char_vocab) + len(f.context_vocab)
    if (f.word_idf.shape != (len(f.word_vocab),) or f.char_idf.shape != (len(f.char_vocab),)
            or act.coef.shape[1] != width or addr.coef.shape[1] != width
            or not set(act.classes) <= set(FINE_ACTS)
            or not set(addr.classes) <= set(ADDRESSEE_ROLES)):
        raise BundleDamagedError(f"{d} is damaged: its arrays do not match its vocabularies; "
                                 f"{_retrain(d)}")
    return Tagger(f, act, addr, dict(cfg.get("report") or {}), d)


# --------------------------------------------------------------------------------------
# Training and grouped cross-validation
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Example:
    conversation: str
    speaker: str
    text: str
    history: tuple[Turn, ...]
    participants: tuple[str, ...]
    robot: str
    act: str
    addressee: str | None


def human_turns(convs: Sequence[Conversation]) -> list[_Example]:
    """Every human turn with text, with its gold history."""
    out: list[_Example] = []
    for c in convs:
        parts = tuple(c.participants)
        for i, t in enumerate(c.turns):
            if t.speaker == c.robot or not t.text.strip():
                continue
            out.append(_Example(c.conversation_id, t.speaker, t.text, tuple(c.turns[:i]),
                                parts, c.robot, t.dialogue_act,
                                None if t.addressee == t.speaker else t.addressee))
    return out


def train_tagger(data: Dataset | Sequence[Conversation], config: TaggerConfig | None = None
                 ) -> Tagger:
    """Fit the act and addressee classifiers on every human turn with text."""
    config = config or TaggerConfig()
    convs = list(data)
    ex = human_turns(convs)
    labelled = [e for e in ex if addressee_role(e.speaker, e.addressee, e.history, e.robot)]
    if len(ex) < 2 or not labelled:
        raise DataError("the tagger needs human turns with text (and some with a known "
                        f"addressee); found {len(ex)} human turns with text")
    texts = [normalise_text(e.speaker, e.text, e.history, e.participants, e.robot) for e in ex]
    ctxs = [context_features(e.speaker, t, e.history, e.robot, e.text, e.participants,
                             config.rule_features) for e, t in zip(ex, texts, strict=True)]
    f = _Featuriser(config)
    f.fit(texts, ctxs)
    X = f.transform(texts, ctxs)
    act = _fit_head(X, [e.act for e in ex], config)
    mask = [addressee_role(e.speaker, e.addressee, e.history, e.robot) is not None for e in ex]
    idx = np.flatnonzero(mask)
    roles = [addressee_role(ex[i].speaker, ex[i].addressee, ex[i].history, ex[i].robot)
             for i in idx]
    addr = _fit_head(X[idx], [str(r) for r in roles], config)
    return Tagger(f, act, addr, {"turns": len(ex), "addressee_turns": int(idx.size),
                                 "conversations": len(convs)})


def score(perception: Perception, examples: Sequence[_Example]) -> dict[str, float]:
    """Fine-act, leaf-act and addressee accuracy of ``perception`` on ``examples`` (the
    addressee over the turns whose gold addressee is known)."""
    n = fine = leaf = n_addr = addr = 0
    for e in examples:
        p = perception.perceive(e.speaker, e.text, e.history, e.participants, e.robot)
        n += 1
        fine += p.dialogue_act == e.act
        leaf += FINE_TO_LEAF[p.dialogue_act] == FINE_TO_LEAF[e.act]
        if e.addressee is not None:
            n_addr += 1
            addr += p.addressee == e.addressee
    nan = float("nan")
    return {"turns": n, "fine_act": fine / n if n else nan, "leaf_act": leaf / n if n else nan,
            "addressee_turns": n_addr, "addressee": addr / n_addr if n_addr else nan}


def cross_validate(data: Dataset | Sequence[Conversation],
                   perceptions: dict[str, Callable[[Sequence[Conversation]], Perception]],
                   folds: int = 5, seed: int = 0,
                   progress: Callable[[str, int, int], None] | None = None
                   ) -> dict[str, dict[str, Any]]:
    """Grouped (by conversation) k-fold accuracies of each perception. ``perceptions`` maps a
    name to a factory called with the training conversations of a fold (the rules ignore
    them). Returns {name: {metric: mean over folds, metric + "_sd": SD, "folds": [...]}}."""
    convs = list(data)
    if folds < 2:
        raise ConfigError(f"--folds must be >= 2, got {folds}")
    if len(convs) < 2:
        raise DataError(f"grouped cross-validation needs >= 2 conversations, got {len(convs)}")
    if folds > len(convs):  # as evaluate and tune refuse it, not fewer folds in silence
        raise DataError(f"{len(convs)} conversations cannot fill {folds} conversation-grouped "
                        f"folds: use fewer folds (--folds {len(convs)}), or --folds 0 to "
                        "train without cross-validation")
    k = folds
    order = np.random.default_rng(seed).permutation(len(convs))
    parts = [order[i::k] for i in range(k)]
    per: dict[str, list[dict[str, float]]] = {name: [] for name in perceptions}
    for f_i, test_idx in enumerate(parts):
        test_set = set(int(i) for i in test_idx)
        train = [c for i, c in enumerate(convs) if i not in test_set]
        test = human_turns([convs[i] for i in sorted(test_set)])
        for name, factory in perceptions.items():
            per[name].append(score(factory(train), test))
        if progress is not None:
            progress("cross-validation", f_i + 1, k)
    out: dict[str, dict[str, Any]] = {}
    for name, rows in per.items():
        summary: dict[str, Any] = {"folds": rows}
        for m in ("fine_act", "leaf_act", "addressee"):
            vals = np.array([r[m] for r in rows], dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            summary[m] = float(vals.mean()) if vals.size else math.nan
            summary[m + "_sd"] = float(vals.std(ddof=1)) if vals.size > 1 else math.nan
        # pooled accuracies (each turn counts once)
        n = sum(r["turns"] for r in rows)
        na = sum(r["addressee_turns"] for r in rows)
        summary["pooled_fine_act"] = sum(r["fine_act"] * r["turns"] for r in rows) / n
        summary["pooled_leaf_act"] = sum(r["leaf_act"] * r["turns"] for r in rows) / n
        summary["pooled_addressee"] = (sum(r["addressee"] * r["addressee_turns"] for r in rows
                                           if r["addressee_turns"]) / na) if na else math.nan
        summary["turns"], summary["addressee_turns"] = n, na
        out[name] = summary
    return out
