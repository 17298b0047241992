"""Decision paths through surrogate trees, the ``Explanation`` object and the ``Narrator`` protocol.

A decision path is read from a fitted tree's structure (the arrays of scikit-learn's ``tree_``:
``children_left/right``, ``feature``, ``threshold``, ``value``), one split per internal node
visited, the leaf excluded, exactly what ``DecisionTreeClassifier.decision_path`` implies.
Paths render in the paper's Appendix C text format::

    Decision path for head 'SPEAK':
    Predicted class: ALL
    ----------------------------------------
    Node 0: seq_chunk_speaker_3_ROBOT = 0.000 <= 0.500 -> go left
    ...
    => Leaf node 45: predict class ALL

Values are shown in model units (z-scores for the standardised numeric features, 0/1 for
one-hots), as the paper does; ``units=True`` adds the value in the user's units, e.g.
``(= 2.4 s)``, because z-scores mean nothing to a person reading an explanation.

Narrators (``hibridge.explain.narrate.TemplateNarrator``, ``hibridge.explain.llm_narrator``) all
implement :class:`Narrator`: ``narrate(explanation) -> Narration``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hibridge.errors import BundleError
from hibridge.features import FEATURE_INDEX, FEATURE_NAMES, NUMERIC_FEATURES
from hibridge.taxonomy import LEAVES

#: Separator line under "Predicted class: ..." (the paper prints 40 dashes).
DASHES = "-" * 40
#: Name of the surrogate of the speak gate (the behaviour root keeps the paper's name ``SPEAK``).
GATE = "GATE"
_NUMERIC = frozenset(NUMERIC_FEATURES)
#: numeric window column -> column of its position's ``present`` flag
_PRESENT_COL = {n: FEATURE_INDEX[f"seq_chunk_present_{n.rsplit('_', 1)[1]}"]
                for n in NUMERIC_FEATURES if n.startswith("seq_chunk_")}
_LEAF_UPPER = {leaf: leaf.upper().replace("-", " ") for leaf in LEAVES}


def _secs(v: float) -> str:
    """Seconds with one decimal, never ``-0.0``."""
    return f"{v + 0.0:.1f} s" if round(v, 1) != 0 else "0.0 s"


def display_label(label: str) -> str:
    """A class or node label as the paper prints it: ``Follow-up`` -> ``FOLLOW UP``,
    joint ``Follow-up|ALL`` -> ``FOLLOW UP/ALL``; other labels (``ALL``, ``RESPONSIVE``,
    user-defined ones) are kept as they are."""
    return "/".join(_LEAF_UPPER.get(part, part) for part in str(label).split("|"))


# --------------------------------------------------------------------------------------
# Tree structure
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TreeModel:
    """A fitted binary classification tree held as plain arrays (no pickle, no sklearn object).

    The arrays mirror scikit-learn's ``tree_``: ``feature[i] < 0`` marks a leaf; a sample goes
    left at node ``i`` when ``x[feature[i]] <= threshold[i]`` (compared, as scikit-learn does,
    after casting the features to float32). ``value`` is ``(n_nodes, n_classes)`` class
    fractions; ``classes`` names the columns of ``value``.
    """

    name: str
    classes: tuple[str, ...]
    children_left: np.ndarray
    children_right: np.ndarray
    feature: np.ndarray
    threshold: np.ndarray
    value: np.ndarray
    n_node_samples: np.ndarray
    impurity: np.ndarray
    feature_names: tuple[str, ...] = FEATURE_NAMES

    @classmethod
    def from_sklearn(cls, name: str, tree: Any, classes: Sequence[str],
                     feature_names: Sequence[str] = FEATURE_NAMES) -> TreeModel:
        """Copy a fitted ``DecisionTreeClassifier``; ``classes[k]`` names ``tree.classes_[k]``."""
        t = tree.tree_
        value = np.asarray(t.value, dtype=np.float64)[:, 0, :]
        if len(classes) != value.shape[1]:
            raise ValueError(f"tree {name!r}: {value.shape[1]} classes but {len(classes)} names")
        return cls(
            name=name, classes=tuple(str(c) for c in classes),
            children_left=np.asarray(t.children_left, dtype=np.int64).copy(),
            children_right=np.asarray(t.children_right, dtype=np.int64).copy(),
            feature=np.asarray(t.feature, dtype=np.int64).copy(),
            threshold=np.asarray(t.threshold, dtype=np.float64).copy(),
            value=value.copy(),
            n_node_samples=np.asarray(t.n_node_samples, dtype=np.int64).copy(),
            impurity=np.asarray(t.impurity, dtype=np.float64).copy(),
            feature_names=tuple(feature_names),
        )

    def __post_init__(self) -> None:
        n = len(self.children_left)
        for arr_name in ("children_right", "feature", "threshold", "n_node_samples", "impurity"):
            if len(getattr(self, arr_name)) != n:
                raise BundleError(f"surrogate tree {self.name!r}: array {arr_name} has the wrong "
                                  f"length ({len(getattr(self, arr_name))} != {n})")
        if self.value.shape != (n, len(self.classes)):
            raise BundleError(f"surrogate tree {self.name!r}: value has shape {self.value.shape}, "
                              f"expected {(n, len(self.classes))}")
        internal = self.feature >= 0
        if np.any(self.feature[internal] >= len(self.feature_names)):
            raise BundleError(f"surrogate tree {self.name!r}: a split uses an unknown feature")
        kids = np.concatenate([self.children_left[internal], self.children_right[internal]])
        if np.any(kids <= 0) or np.any(kids >= n):
            raise BundleError(f"surrogate tree {self.name!r}: broken child links")

    @property
    def n_nodes(self) -> int:
        return len(self.children_left)

    @property
    def depth(self) -> int:
        """Longest root-to-leaf number of splits."""
        best, stack = 0, [(0, 0)]
        while stack:
            node, d = stack.pop()
            if self.feature[node] < 0:
                best = max(best, d)
            else:
                stack += [(int(self.children_left[node]), d + 1),
                          (int(self.children_right[node]), d + 1)]
        return best

    def is_leaf(self, node: int) -> bool:
        return bool(self.feature[node] < 0)

    def node_class(self, node: int) -> str:
        """The class a node predicts (majority of its training samples)."""
        return self.classes[int(np.argmax(self.value[node]))]

    @staticmethod
    def _as_float32(X: np.ndarray) -> np.ndarray:
        # scikit-learn compares float32 features with float64 thresholds; do the same so every
        # point lands in the same leaf as it would in the original tree.
        return np.asarray(X, dtype=np.float32).astype(np.float64)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Leaf index of each row of ``X`` (n, n_features)."""
        Xf = self._as_float32(np.atleast_2d(X))
        node = np.zeros(len(Xf), dtype=np.int64)
        active = self.feature[node] >= 0
        while np.any(active):
            idx = np.nonzero(active)[0]
            cur = node[idx]
            go_left = Xf[idx, self.feature[cur]] <= self.threshold[cur]
            node[idx] = np.where(go_left, self.children_left[cur], self.children_right[cur])
            active = self.feature[node] >= 0
        return node

    def predict_index(self, X: np.ndarray) -> np.ndarray:
        """Index into ``classes`` predicted for each row."""
        return np.argmax(self.value[self.apply(X)], axis=1)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class name predicted for each row."""
        return np.asarray(self.classes, dtype=object)[self.predict_index(X)]

    def node_path(self, x: np.ndarray) -> list[int]:
        """Node ids visited by one point, root first, leaf last (sklearn's ``decision_path``)."""
        xf = self._as_float32(np.asarray(x).reshape(1, -1))[0]
        out, node = [0], 0
        while self.feature[node] >= 0:
            f = int(self.feature[node])
            node = int(self.children_left[node] if xf[f] <= self.threshold[node]
                       else self.children_right[node])
            out.append(node)
        return out

    def decision_path(self, X: np.ndarray) -> np.ndarray:
        """Dense (n, n_nodes) 0/1 indicator of visited nodes, like sklearn's ``decision_path``."""
        X = np.atleast_2d(X)
        out = np.zeros((len(X), self.n_nodes), dtype=np.int64)
        for i, row in enumerate(X):
            out[i, self.node_path(row)] = 1
        return out

    # -- persistence as plain arrays --------------------------------------------------------

    def arrays(self) -> dict[str, np.ndarray]:
        """The tree's arrays (for safetensors); names are prefixed by the caller."""
        return {
            "children_left": self.children_left, "children_right": self.children_right,
            "feature": self.feature, "threshold": self.threshold, "value": self.value,
            "n_node_samples": self.n_node_samples, "impurity": self.impurity,
        }

    @classmethod
    def from_arrays(cls, name: str, classes: Sequence[str], arrays: Mapping[str, np.ndarray],
                    feature_names: Sequence[str] = FEATURE_NAMES) -> TreeModel:
        try:
            return cls(
                name=name, classes=tuple(classes),
                children_left=np.asarray(arrays["children_left"], dtype=np.int64),
                children_right=np.asarray(arrays["children_right"], dtype=np.int64),
                feature=np.asarray(arrays["feature"], dtype=np.int64),
                threshold=np.asarray(arrays["threshold"], dtype=np.float64),
                value=np.asarray(arrays["value"], dtype=np.float64),
                n_node_samples=np.asarray(arrays["n_node_samples"], dtype=np.int64),
                impurity=np.asarray(arrays["impurity"], dtype=np.float64),
                feature_names=tuple(feature_names),
            )
        except KeyError as e:
            raise BundleError(f"surrogate tree {name!r}: missing array {e}") from None


# --------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------

#: Converts a standardised numeric feature back to user units: ``(name, z) -> seconds``.
RawConverter = Callable[[str, float], float]


@dataclass(frozen=True)
class PathStep:
    """One split on a decision path.

    ``value``/``threshold`` are in model units (z-scores for numeric features);
    ``raw_value``/``raw_threshold`` in the user's units (seconds for numeric, 0/1 for one-hots).
    """

    node: int
    feature: str
    value: float
    threshold: float
    raw_value: float
    raw_threshold: float
    went_left: bool
    numeric: bool
    #: Weighted impurity decrease of this split (a relevance score for narrators).
    impurity_decrease: float = 0.0
    #: Number of splits above this one (0 = the root).
    depth: int = 0

    @property
    def direction(self) -> str:
        return "left" if self.went_left else "right"

    @property
    def op(self) -> str:
        return "<=" if self.went_left else ">"

    def render(self, units: bool = False) -> str:
        """``Node 3: seq_chunk_duration_4 = 0.276 <= 0.302 -> go left`` (paper format)."""
        v, t = f"{self.value:.3f}", f"{self.threshold:.3f}"
        if units and self.numeric:
            v += f" (= {_secs(self.raw_value)})"
            t += f" (= {_secs(self.raw_threshold)})"
        return f"Node {self.node}: {self.feature} = {v} {self.op} {t} -> go {self.direction}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "node": self.node, "feature": self.feature, "value": self.value,
            "threshold": self.threshold, "raw_value": self.raw_value,
            "raw_threshold": self.raw_threshold, "direction": self.direction,
            "numeric": self.numeric, "impurity_decrease": self.impurity_decrease,
            "depth": self.depth,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PathStep:
        return cls(node=int(d["node"]), feature=str(d["feature"]), value=float(d["value"]),
                   threshold=float(d["threshold"]), raw_value=float(d["raw_value"]),
                   raw_threshold=float(d["raw_threshold"]), went_left=d["direction"] == "left",
                   numeric=bool(d["numeric"]),
                   impurity_decrease=float(d.get("impurity_decrease", 0.0)),
                   depth=int(d.get("depth", 0)))


@dataclass(frozen=True)
class DecisionPath:
    """The path one decision point takes through the surrogate tree of one head.

    ``head`` is the head id (``SPEAK``, ``ALL``, ``INDIVIDUAL/RESPONSIVE``, ``GATE``);
    ``predicted`` the model's choice at this head as the paper prints it (``ALL``, ``FOLLOW UP``,
    flat ``FOLLOW UP/ALL``); ``choice`` the same choice as a raw child label / class name;
    ``leaf_class`` what the surrogate's leaf predicts (equal to ``predicted`` whenever the
    surrogate agrees with the network at this point).
    """

    head: str
    predicted: str
    choice: str
    steps: tuple[PathStep, ...]
    leaf: int
    leaf_class: str

    @property
    def agrees(self) -> bool:
        """Whether the surrogate predicts the network's choice at this point."""
        return self.leaf_class == self.predicted

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(s.feature for s in self.steps)

    def render_text(self, units: bool = False, header: bool = True) -> str:
        """The paper's Appendix C format; ``header=False`` omits the ``Decision path for head``
        line, as the paper does for a flat model's single path."""
        lines = [f"Decision path for head '{self.head}':"] if header else []
        lines += [f"Predicted class: {self.predicted}", DASHES]
        lines += [s.render(units) for s in self.steps]
        lines.append(f"=> Leaf node {self.leaf}: predict class {self.leaf_class}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"head": self.head, "predicted": self.predicted, "choice": self.choice,
                "steps": [s.to_dict() for s in self.steps], "leaf": self.leaf,
                "leaf_class": self.leaf_class}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DecisionPath:
        return cls(head=str(d["head"]), predicted=str(d["predicted"]), choice=str(d["choice"]),
                   steps=tuple(PathStep.from_dict(s) for s in d["steps"]), leaf=int(d["leaf"]),
                   leaf_class=str(d["leaf_class"]))


def extract_path(tree: TreeModel, x: np.ndarray, *, head: str | None = None,
                 choice: str | None = None, raw: RawConverter | None = None) -> DecisionPath:
    """The decision path of one point ``x`` (158 standardised features) through ``tree``.

    ``choice`` is the model's choice at this head (a raw label of ``tree.classes``); it defaults
    to the surrogate's own leaf class. ``raw`` converts numeric z-scores to seconds (usually
    ``Standardizer.inverse_numeric``); without it raw values equal model values.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape[0] != len(tree.feature_names):
        raise ValueError(f"expected {len(tree.feature_names)} features, got {x.shape[0]}")
    nodes = tree.node_path(x)
    total = float(tree.n_node_samples[0])
    steps: list[PathStep] = []
    for depth, (node, nxt) in enumerate(zip(nodes[:-1], nodes[1:], strict=True)):
        f = int(tree.feature[node])
        name = tree.feature_names[f]
        xf = float(np.float32(x[f]))
        thr = float(tree.threshold[node])
        numeric = name in _NUMERIC
        if numeric and raw is not None:
            raw_v, raw_t = float(raw(name, xf)), float(raw(name, thr))
            if name.startswith("seq_chunk_") and x[_PRESENT_COL[name]] < 0.5:
                raw_v = 0.0  # a window position with no turn yet: nothing lasted any time
        else:
            raw_v, raw_t = xf, thr
        left, right = int(tree.children_left[node]), int(tree.children_right[node])
        n, nl, nr = (float(tree.n_node_samples[i]) for i in (node, left, right))
        decrease = (n * tree.impurity[node] - nl * tree.impurity[left]
                    - nr * tree.impurity[right]) / total
        steps.append(PathStep(node=node, feature=name, value=xf, threshold=thr, raw_value=raw_v,
                              raw_threshold=raw_t, went_left=nxt == left, numeric=numeric,
                              impurity_decrease=float(decrease), depth=depth))
    leaf = nodes[-1]
    leaf_class = tree.node_class(leaf)
    chosen = leaf_class if choice is None else str(choice)
    return DecisionPath(head=head or tree.name, predicted=display_label(chosen), choice=chosen,
                        steps=tuple(steps), leaf=leaf, leaf_class=display_label(leaf_class))


# --------------------------------------------------------------------------------------
# Explanation
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Decision:
    """What the robot decided at one decision point, with uncertainty.

    ``behaviour`` is the model's argmax joint class (e.g. ``Follow-up|ALL``); ``top`` the
    top-k classes with probabilities; ``entropy`` / ``mutual_information`` in nats
    (mutual information 0 for deterministic models).
    """

    p_speak: float
    speak: bool
    behaviour: str
    top: tuple[tuple[str, float], ...]
    entropy: float
    mutual_information: float
    threshold: float = 0.5

    def to_dict(self) -> dict[str, Any]:
        return {"p_speak": self.p_speak, "speak": self.speak, "threshold": self.threshold,
                "behaviour": self.behaviour,
                "top": [{"class": c, "probability": p} for c, p in self.top],
                "entropy": self.entropy, "mutual_information": self.mutual_information}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Decision:
        return cls(p_speak=float(d["p_speak"]), speak=bool(d["speak"]),
                   behaviour=str(d["behaviour"]),
                   top=tuple((str(t["class"]), float(t["probability"])) for t in d["top"]),
                   entropy=float(d["entropy"]), mutual_information=float(d["mutual_information"]),
                   threshold=float(d.get("threshold", 0.5)))


@dataclass(frozen=True)
class Explanation:
    """Everything needed to explain one decision: the decision, the surrogate paths of the heads
    along the model's predicted hierarchy path (root first), the speak gate's path, the recent
    speakers and how the user names the participants.

    ``participant_names`` maps feature slots (``ROBOT``, ``part_1``, ``part_2``, ``part_3``) to
    the names the user knows (``robot``, ``left``, ``right``); ``speaker_list`` is the speakers
    of the recent turns, oldest first, in those names (the paper's ``{speaker_list}``).
    """

    decision: Decision
    structure: str
    paths: tuple[DecisionPath, ...]
    speaker_list: tuple[str, ...]
    participant_names: Mapping[str, str]
    gate_path: DecisionPath | None = None
    conversation_id: str | None = None
    after_turn: int | None = None
    #: Raw feature values of the point (model units), so narrators can read context.
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def flat(self) -> bool:
        """A flat model has one head deciding addressee and act at once."""
        return len(self.paths) == 1 and "|" in self.paths[0].choice

    def render_text(self, units: bool = False) -> str:
        """The behaviour paths in the paper's Appendix C format (blank line between heads); a
        flat model's single path has no ``Decision path for head`` line, as in the paper."""
        flat = self.flat
        return "\n\n".join(p.render_text(units=units, header=not flat) for p in self.paths)

    def name(self, slot: str) -> str:
        """The user's name for a feature slot (``part_1`` -> ``left``)."""
        return self.participant_names.get(slot, slot)

    def to_dict(self) -> dict[str, Any]:
        return {
            "conversation_id": self.conversation_id, "after_turn": self.after_turn,
            "structure": self.structure, "decision": self.decision.to_dict(),
            "paths": [p.to_dict() for p in self.paths],
            "gate_path": None if self.gate_path is None else self.gate_path.to_dict(),
            "speaker_list": list(self.speaker_list),
            "participant_names": dict(self.participant_names),
            "extras": _jsonable(self.extras),
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Explanation:
        gp = d.get("gate_path")
        return cls(decision=Decision.from_dict(d["decision"]), structure=str(d["structure"]),
                   paths=tuple(DecisionPath.from_dict(p) for p in d["paths"]),
                   speaker_list=tuple(d.get("speaker_list", ())),
                   participant_names=dict(d.get("participant_names", {})),
                   gate_path=None if gp is None else DecisionPath.from_dict(gp),
                   conversation_id=d.get("conversation_id"), after_turn=d.get("after_turn"),
                   extras=dict(d.get("extras", {})))


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


# --------------------------------------------------------------------------------------
# Narrators
# --------------------------------------------------------------------------------------

#: The two mandated headings of every narration (Appendix C's output form; Appendix B's prompt
#: spells them "How the robot decided who to address?", we output the "How did ..." form).
WHO_HEADING = "How did the robot decide who to address?"
WHAT_HEADING = "How did the robot decide what to say?"


@dataclass(frozen=True)
class Narration:
    """A natural-language explanation. ``source`` names the narrator that produced it
    (``template``, ``llm``); ``fallback_reason`` says why a fallback narrator was used."""

    text: str
    source: str
    fallback_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "source": self.source, "fallback_reason": self.fallback_reason}


@runtime_checkable
class Narrator(Protocol):
    """Turns an :class:`Explanation` into the paper's two-part text."""

    def narrate(self, explanation: Explanation) -> Narration:
        ...
