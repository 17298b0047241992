"""Decision paths through surrogate trees, the ``Explanation`` object and the ``Narrator`` protocol.

A decision path is read from a fitted tree's structure (the arrays of scikit-learn's ``tree_``:
``children_left/right``, ``feature``, ``threshold``, ``value``), one split per internal node
visited, the leaf excluded, exactly what ``DecisionTreeClassifier.decision_path`` implies.
Paths render in the paper's Appendix C text format::

    Decision path for head 'SPEAK':
    Predicted class: ALL
    ----------------------------------------
    Node 0: seq_chunk_speaker_5_ROBOT = 0 <= 0.5 -> go left
    Node 4: seq_chunk_duration_5 = 2.4 s > 1.9 s -> go right
    ...
    => Leaf node 45: predict class ALL

The trees split RAW features, so values are in real units (seconds for durations, pauses and
the interaction graph; 0/1 for the one-hot flags). A shown path never ends in another class
than the network's decision: where a head's surrogate disagrees, the path to the nearest
agreeing leaf is shown, with a note, and its steps the point does not meet are marked.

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
        if n == 0:
            raise BundleError(f"surrogate tree {self.name!r}: has no nodes")
        kids = np.concatenate([self.children_left[internal], self.children_right[internal]])
        if np.any(kids <= 0) or np.any(kids >= n):
            raise BundleError(f"surrogate tree {self.name!r}: broken child links (a child "
                              f"index outside 1..{n - 1})")
        # a tree: no node is reached twice from the root (no loop, no shared child), so
        # walking it always ends at a leaf (nodes never reached are harmless)
        seen = np.zeros(n, dtype=bool)
        stack = [0]
        while stack:
            node = stack.pop()
            if seen[node]:
                raise BundleError(f"surrogate tree {self.name!r}: the child links loop or "
                                  f"join (node {node} is reached twice); the file is not a "
                                  "tree")
            seen[node] = True
            if self.feature[node] >= 0:
                stack += [int(self.children_left[node]), int(self.children_right[node])]
        if not np.all(np.isfinite(self.threshold[internal])) or \
                not np.all(np.isfinite(self.value)):
            raise BundleError(f"surrogate tree {self.name!r}: non-finite thresholds or values")

    @property
    def n_nodes(self) -> int:
        return len(self.children_left)

    def truncated(self, max_depth: int) -> TreeModel:
        """This greedy tree cut at ``max_depth`` splits (a cut node becomes a leaf predicting
        its majority), dropping every split whose two sides predict the same class, so each
        split on a path changes the prediction somewhere below it."""
        cl: list[int] = []
        cr: list[int] = []
        keep: list[int] = []  # old node of each new node

        def build(node: int, depth: int) -> int:
            new = len(keep)
            keep.append(node)
            cl.append(-1)
            cr.append(-1)
            if self.feature[node] < 0 or depth >= max_depth:
                return new
            left = build(int(self.children_left[node]), depth + 1)
            right = build(int(self.children_right[node]), depth + 1)
            leafy = cl[left] < 0 and cl[right] < 0
            same = leafy and self.node_class(keep[left]) == self.node_class(keep[right]) == \
                self.node_class(node)
            if same:
                del keep[left:], cl[left:], cr[left:]
                return new
            cl[new], cr[new] = left, right
            return new

        build(0, 0)
        idx = np.asarray(keep, dtype=np.int64)
        left = np.asarray(cl, dtype=np.int64)
        feature = np.where(left >= 0, self.feature[idx], -2)
        threshold = np.where(left >= 0, self.threshold[idx], -2.0)
        return TreeModel(name=self.name, classes=self.classes, children_left=left,
                         children_right=np.asarray(cr, dtype=np.int64), feature=feature,
                         threshold=threshold, value=self.value[idx].copy(),
                         n_node_samples=self.n_node_samples[idx].copy(),
                         impurity=self.impurity[idx].copy(), feature_names=self.feature_names)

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
# Conditions (structured facts that tests check against the data)
# --------------------------------------------------------------------------------------

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, "<": lambda a, b: a < b,
    ">=": lambda a, b: a >= b, "==": lambda a, b: abs(a - b) <= 0.05,
}


@dataclass(frozen=True)
class Condition:
    """A checkable statement about one decision point's RAW features: the sum of
    ``features`` compared (``op``) with ``value``, or with the sum of ``other`` when given.
    ``==`` allows 0.05 (values are printed with one decimal)."""

    features: tuple[str, ...]
    op: str
    value: float = 0.0
    other: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise ValueError(f"unknown comparison {self.op!r}")
        for f in (*self.features, *self.other):
            if f not in FEATURE_INDEX:
                raise ValueError(f"unknown feature {f!r}")

    def lhs(self, x: np.ndarray) -> float:
        return float(sum(float(np.float32(x[FEATURE_INDEX[f]])) for f in self.features))

    def rhs(self, x: np.ndarray) -> float:
        if self.other:
            return float(sum(float(np.float32(x[FEATURE_INDEX[f]])) for f in self.other))
        return float(self.value)

    def holds(self, x: np.ndarray) -> bool:
        """Whether the statement is true of the raw feature vector ``x`` (158,)."""
        return bool(_OPS[self.op](self.lhs(x), self.rhs(x)))

    def to_dict(self) -> dict[str, Any]:
        return {"features": list(self.features), "op": self.op, "value": self.value,
                "other": list(self.other)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Condition:
        return cls(tuple(d["features"]), str(d["op"]), float(d.get("value", 0.0)),
                   tuple(d.get("other", ())))


@dataclass(frozen=True)
class Fact:
    """One sentence of a narration and the conditions on the data it states."""

    text: str
    conditions: tuple[Condition, ...] = ()
    kind: str = "reason"

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "kind": self.kind,
                "conditions": [c.to_dict() for c in self.conditions]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Fact:
        return cls(str(d["text"]), tuple(Condition.from_dict(c) for c in d["conditions"]),
                   str(d.get("kind", "reason")))


# --------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------


def _fmt(name: str, v: float) -> str:
    """A raw value as a person reads it: seconds for numeric features, 0/1 for flags."""
    if name in _NUMERIC:
        return _secs(v)
    return f"{v:.0f}" if v in (0.0, 1.0) else f"{v:.3f}"


@dataclass(frozen=True)
class PathStep:
    """One split on a shown decision path, in RAW units (seconds, 0/1 flags).

    ``went_left`` is the direction the shown path takes; ``holds`` whether the point itself
    satisfies it (False only on the nearest agreeing path of a head whose surrogate disagrees
    with the network). ``raw_value``/``raw_threshold`` equal ``value``/``threshold`` (kept
    for readers of older JSON)."""

    node: int
    feature: str
    value: float
    threshold: float
    went_left: bool
    numeric: bool
    #: Weighted impurity decrease of this split (a relevance score for narrators).
    impurity_decrease: float = 0.0
    #: Number of splits above this one (0 = the root).
    depth: int = 0
    holds: bool = True

    @property
    def raw_value(self) -> float:
        return self.value

    @property
    def raw_threshold(self) -> float:
        return self.threshold

    @property
    def direction(self) -> str:
        return "left" if self.went_left else "right"

    @property
    def op(self) -> str:
        return "<=" if self.went_left else ">"

    def condition(self) -> Condition:
        """The split as a checkable statement (true of the point when ``holds``)."""
        return Condition((self.feature,), self.op, float(self.threshold))

    def shown(self, units: bool = True) -> tuple[str, str]:
        """(value, threshold) as printed: real units, or plain numbers."""
        if not units:
            return f"{self.value:.3f}", f"{self.threshold:.3f}"
        t = _fmt(self.feature, self.threshold) if self.numeric else f"{self.threshold:.1f}"
        return _fmt(self.feature, self.value), t

    def render(self, units: bool = True) -> str:
        """``Node 3: seq_chunk_duration_4 = 2.4 s <= 3.1 s -> go left`` (paper format, raw
        values); a step the point does not satisfy is marked ``(not met here)``."""
        v, t = self.shown(units)
        mark = "" if self.holds else "  (not met here)"
        return f"Node {self.node}: {self.feature} = {v} {self.op} {t} -> go {self.direction}{mark}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "node": self.node, "feature": self.feature, "value": self.value,
            "threshold": self.threshold, "direction": self.direction,
            "numeric": self.numeric, "impurity_decrease": self.impurity_decrease,
            "depth": self.depth, "holds": self.holds,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PathStep:
        return cls(node=int(d["node"]), feature=str(d["feature"]), value=float(d["value"]),
                   threshold=float(d["threshold"]), went_left=d["direction"] == "left",
                   numeric=bool(d["numeric"]),
                   impurity_decrease=float(d.get("impurity_decrease", 0.0)),
                   depth=int(d.get("depth", 0)), holds=bool(d.get("holds", True)))


@dataclass(frozen=True)
class DecisionPath:
    """The path shown for one head: the point's own path through the head's surrogate when
    the surrogate agrees with the network there, else the path to the NEAREST leaf that
    predicts the network's choice (fewest conditions the point fails), so a shown path never
    ends in another class than the decision.

    ``predicted``/``choice``: the network's choice at this head (display / raw label);
    ``leaf``/``leaf_class``: the shown path's leaf; ``agrees``: whether the surrogate itself
    predicts the choice at this point; ``surrogate_leaf``/``surrogate_class``: where the point
    itself lands and what that leaf predicts."""

    head: str
    predicted: str
    choice: str
    steps: tuple[PathStep, ...]
    leaf: int
    leaf_class: str
    agrees: bool = True
    surrogate_leaf: int | None = None
    surrogate_class: str | None = None

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(s.feature for s in self.steps)

    @property
    def holding_steps(self) -> tuple[PathStep, ...]:
        """The shown steps that are true of the point (the only ones a narrator states)."""
        return tuple(s for s in self.steps if s.holds)

    def render_text(self, units: bool = True, header: bool = True) -> str:
        """The paper's Appendix C format; ``header=False`` omits the ``Decision path for head``
        line, as the paper does for a flat model's single path."""
        lines = [f"Decision path for head '{self.head}':"] if header else []
        lines += [f"Predicted class: {self.predicted}"]
        if not self.agrees:
            own = ("" if self.surrogate_class is None else
                   f" (its own leaf {self.surrogate_leaf} predicts {self.surrogate_class})")
            lines.append(f"Note: the surrogate tree disagrees with the network here{own}; "
                         f"shown is the nearest path to a leaf predicting {self.predicted}.")
        lines.append(DASHES)
        lines += [s.render(units) for s in self.steps]
        if self.leaf < 0:
            lines.append(f"=> no leaf of this surrogate predicts {self.predicted}")
        else:
            lines.append(f"=> Leaf node {self.leaf}: predict class {self.leaf_class}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"head": self.head, "predicted": self.predicted, "choice": self.choice,
                "steps": [s.to_dict() for s in self.steps], "leaf": self.leaf,
                "leaf_class": self.leaf_class, "agrees": self.agrees,
                "surrogate_leaf": self.surrogate_leaf, "surrogate_class": self.surrogate_class}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DecisionPath:
        return cls(head=str(d["head"]), predicted=str(d["predicted"]), choice=str(d["choice"]),
                   steps=tuple(PathStep.from_dict(s) for s in d["steps"]), leaf=int(d["leaf"]),
                   leaf_class=str(d["leaf_class"]), agrees=bool(d.get("agrees", True)),
                   surrogate_leaf=d.get("surrogate_leaf"),
                   surrogate_class=d.get("surrogate_class"))


def leaf_routes(tree: TreeModel) -> list[tuple[int, list[tuple[int, bool]]]]:
    """Every leaf with its route from the root: [(node, goes_left), ...]."""
    out: list[tuple[int, list[tuple[int, bool]]]] = []
    stack: list[tuple[int, list[tuple[int, bool]]]] = [(0, [])]
    while stack:
        node, route = stack.pop()
        if tree.is_leaf(node):
            out.append((node, route))
            continue
        stack.append((int(tree.children_right[node]), [*route, (node, False)]))
        stack.append((int(tree.children_left[node]), [*route, (node, True)]))
    return out


def nearest_route(tree: TreeModel, x: np.ndarray, target: str
                  ) -> tuple[int, list[tuple[int, bool]], int] | None:
    """The leaf predicting ``target`` whose route the point fails least often (ties: smallest
    total distance of the point's values to the failed thresholds, then node id), as
    (leaf, route, number of failed conditions); None if no leaf predicts ``target``."""
    xf = TreeModel._as_float32(np.asarray(x).reshape(1, -1))[0]
    best: tuple[int, float, int] | None = None
    best_route: list[tuple[int, bool]] = []
    for leaf, route in leaf_routes(tree):
        if tree.node_class(leaf) != target:
            continue
        failed = [(n, left) for n, left in route
                  if (xf[tree.feature[n]] <= tree.threshold[n]) != left]
        gap = float(sum(abs(xf[tree.feature[n]] - tree.threshold[n]) for n, _ in failed))
        key = (len(failed), gap, leaf)
        if best is None or key < best:
            best, best_route = key, route
    if best is None:
        return None
    return best[2], best_route, best[0]


def _steps(tree: TreeModel, x: np.ndarray, route: Sequence[tuple[int, bool]]
           ) -> tuple[PathStep, ...]:
    total = float(tree.n_node_samples[0])
    xf = TreeModel._as_float32(np.asarray(x).reshape(1, -1))[0]
    steps: list[PathStep] = []
    for depth, (node, left_) in enumerate(route):
        f = int(tree.feature[node])
        name = tree.feature_names[f]
        v = float(np.float32(x[f]))
        thr = float(tree.threshold[node])
        left, right = int(tree.children_left[node]), int(tree.children_right[node])
        n, nl, nr = (float(tree.n_node_samples[i]) for i in (node, left, right))
        decrease = (n * tree.impurity[node] - nl * tree.impurity[left]
                    - nr * tree.impurity[right]) / total
        steps.append(PathStep(node=node, feature=name, value=v, threshold=thr, went_left=left_,
                              numeric=name in _NUMERIC, impurity_decrease=float(decrease),
                              depth=depth, holds=bool((xf[f] <= thr) == left_)))
    return tuple(steps)


def extract_path(tree: TreeModel, x: np.ndarray, *, head: str | None = None,
                 choice: str | None = None) -> DecisionPath:
    """The path shown for one point ``x`` (158 RAW features) at one head (see
    :class:`DecisionPath`). ``choice`` is the network's choice at this head (a label of the
    head's children); it defaults to the surrogate's own leaf class."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape[0] != len(tree.feature_names):
        raise ValueError(f"expected {len(tree.feature_names)} features, got {x.shape[0]}")
    nodes = tree.node_path(x)
    own_leaf = nodes[-1]
    own_class = tree.node_class(own_leaf)
    chosen = own_class if choice is None else str(choice)
    route = [(n, nxt == int(tree.children_left[n])) for n, nxt in zip(nodes[:-1], nodes[1:],
                                                                       strict=True)]
    leaf, agrees = own_leaf, own_class == chosen
    if not agrees:
        near = nearest_route(tree, x, chosen)
        if near is not None:
            leaf, route, _ = near
        else:  # the surrogate never predicts the choice: show no conditions
            leaf, route = own_leaf, []
    if not agrees and not route:
        leaf = -1
    leaf_class = tree.node_class(leaf) if leaf >= 0 else chosen
    return DecisionPath(head=head or tree.name, predicted=display_label(chosen), choice=chosen,
                        steps=_steps(tree, x, route), leaf=leaf,
                        leaf_class=display_label(leaf_class), agrees=agrees,
                        surrogate_leaf=own_leaf, surrogate_class=display_label(own_class))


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
    #: Context for narrators: head probabilities, joint probabilities, the RAW features ``x``.
    extras: Mapping[str, Any] = field(default_factory=dict)
    #: For an INDIVIDUAL decision: the person the robot addresses (feature slot, e.g.
    #: ``part_2``) and the rule that chose them (hibridge.runtime.addressee), as the runtime
    #: resolves it; None otherwise or when unknown.
    addressee_slot: str | None = None
    addressee_rule: str | None = None

    @property
    def flat(self) -> bool:
        """A flat model has one head deciding addressee and act at once."""
        return len(self.paths) == 1 and "|" in self.paths[0].choice

    def render_text(self, units: bool = True) -> str:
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
            "addressee_slot": self.addressee_slot, "addressee_rule": self.addressee_rule,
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
                   extras=dict(d.get("extras", {})),
                   addressee_slot=d.get("addressee_slot"),
                   addressee_rule=d.get("addressee_rule"))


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
    #: The facts the text states (structured, so tests can check them against the data).
    facts: tuple[Fact, ...] = ()
    #: The decision the text states: joint class, whether the robot speaks, and whom it
    #: addresses (a person's name, or ALL).
    stated: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "source": self.source, "fallback_reason": self.fallback_reason,
                "facts": [f.to_dict() for f in self.facts], "stated": dict(self.stated)}


@runtime_checkable
class Narrator(Protocol):
    """Turns an :class:`Explanation` into the paper's two-part text."""

    def narrate(self, explanation: Explanation) -> Narration:
        ...
