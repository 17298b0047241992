"""Decision paths through surrogate trees, and the checkable conditions they state.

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

The trees split RAW features and the participation summaries derived from them
(:mod:`hibridge.explain.inputs`), so values are in real units (seconds for durations, pauses and
the interaction graph; percentages for shares of the speaking time; counts; 0/1 for the one-hot
flags). A shown path never ends in another class
than the network's decision: where a head's surrogate disagrees, the path to the nearest
agreeing leaf is shown, with a note, and its steps the point does not meet are marked.

The tree itself is :class:`hibridge.explain.trees.TreeModel`; the objects that carry a whole
explanation (``Decision``, ``Explanation``, ``Narration``, the ``Narrator`` protocol every
narrator implements) live in :mod:`hibridge.explain.explanation`. Both are importable from here
too, as before the split.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hibridge.errors import ConfigError
from hibridge.explain.inputs import (
    TREE_INDEX,
    format_pair,
    format_value,
    is_numeric,
    value_of,
)
from hibridge.explain.trees import TreeModel
from hibridge.taxonomy import LEAVES

__all__ = ["DASHES", "GATE", "Condition", "DecisionPath", "Fact", "PathStep", "TreeModel",
           "display_label", "extract_path", "leaf_routes", "nearest_route"]
#: Names that moved to :mod:`hibridge.explain.explanation` (still importable from here).
_MOVED = frozenset({"Decision", "Explanation", "Narration", "Narrator", "WHO_HEADING",
                    "WHAT_HEADING"})

#: Separator line under "Predicted class: ..." (the paper prints 40 dashes).
DASHES = "-" * 40
#: Name of the surrogate of the speak gate (the behaviour root keeps the paper's name ``SPEAK``).
GATE = "GATE"
_LEAF_UPPER = {leaf: leaf.upper().replace("-", " ") for leaf in LEAVES}


def display_label(label: str) -> str:
    """A class or node label as the paper prints it: ``Follow-up`` -> ``FOLLOW UP``,
    joint ``Follow-up|ALL`` -> ``FOLLOW UP/ALL``; other labels (``ALL``, ``RESPONSIVE``,
    user-defined ones) are kept as they are."""
    return "/".join(_LEAF_UPPER.get(part, part) for part in str(label).split("|"))


# --------------------------------------------------------------------------------------
# Conditions (structured facts that tests check against the data)
# --------------------------------------------------------------------------------------

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, "<": lambda a, b: a < b,
    ">=": lambda a, b: a >= b,
    # printed with one decimal; the data are compared as float32 (as the trees see them),
    # which can move a value that rounds down (14.849999 s -> "14.8 s") just past 0.05
    "==": lambda a, b: abs(a - b) <= 0.05 + 1e-6 * max(1.0, abs(a)),
}


@dataclass(frozen=True)
class Condition:
    """A checkable statement about one decision point's RAW features: the sum of
    ``features`` compared (``op``) with ``value``, or with the sum of ``other`` when given.
    A feature is a raw one or a participation summary, which is computed from the raw values
    (:func:`hibridge.explain.inputs.value_of`). ``==`` allows 0.05 (values are printed with
    one decimal: seconds, counts; shares are printed as percentages)."""

    features: tuple[str, ...]
    op: str
    value: float = 0.0
    other: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise ConfigError(f"unknown comparison {self.op!r}")
        for f in (*self.features, *self.other):
            if f not in TREE_INDEX:
                raise ConfigError(f"unknown feature {f!r}")

    @staticmethod
    def _sum(x: np.ndarray, names: Sequence[str]) -> float:
        return float(sum(float(np.float32(value_of(x, f))) for f in names))

    def lhs(self, x: np.ndarray) -> float:
        return self._sum(x, self.features)

    def rhs(self, x: np.ndarray) -> float:
        if self.other:
            return self._sum(x, self.other)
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


@dataclass(frozen=True)
class PathStep:
    """One split on a shown decision path, in RAW units (seconds, shares, counts, 0/1 flags).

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
    #: How much the split moves the path's class: its share of the fitting points in the
    #: node the path goes on to, minus its share in this node (the path's decomposition of
    #: the leaf's share into the root's and one contribution per split, as treeinterpreter
    #: does). Negative: the condition points away from the class the path ends in.
    contribution: float = 0.0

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
        if self.numeric:
            return format_pair(self.feature, self.value, self.threshold)
        return format_value(self.feature, self.value), f"{self.threshold:.1f}"

    def render(self, units: bool = True) -> str:
        """``Node 3: seq_chunk_duration_4 = 2.4 s <= 3.1 s -> go left`` (paper format, raw
        values); a step the point does not satisfy says what it would need, marked ``(not met
        here)``: ``Node 21: share_addressed_0 = 0.0%, would need > 27.0% -> go right``."""
        v, t = self.shown(units)
        if self.holds:
            return f"Node {self.node}: {self.feature} = {v} {self.op} {t} -> go {self.direction}"
        return (f"Node {self.node}: {self.feature} = {v}, would need {self.op} {t} -> go "
                f"{self.direction}  (not met here)")

    def to_dict(self) -> dict[str, Any]:
        return {
            "node": self.node, "feature": self.feature, "value": self.value,
            "threshold": self.threshold, "direction": self.direction,
            "numeric": self.numeric, "impurity_decrease": self.impurity_decrease,
            "depth": self.depth, "holds": self.holds, "contribution": self.contribution,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PathStep:
        return cls(node=int(d["node"]), feature=str(d["feature"]), value=float(d["value"]),
                   threshold=float(d["threshold"]), went_left=d["direction"] == "left",
                   numeric=bool(d["numeric"]),
                   impurity_decrease=float(d.get("impurity_decrease", 0.0)),
                   depth=int(d.get("depth", 0)), holds=bool(d.get("holds", True)),
                   contribution=float(d.get("contribution", 0.0)))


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
    xf = TreeModel._as_float32(tree.inputs(np.asarray(x).reshape(1, -1)))[0]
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
    x = tree.inputs(np.asarray(x, dtype=np.float64).reshape(-1))
    xf = TreeModel._as_float32(x.reshape(1, -1))[0]
    steps: list[PathStep] = []
    k = int(np.argmax(tree.value[_route_end(tree, route)]))  # the class the path ends in

    def share(node: int) -> float:  # of class k among the node's fitting points
        return float(tree.value[node, k] / max(float(tree.value[node].sum()), 1e-12))

    for depth, (node, left_) in enumerate(route):
        f = int(tree.feature[node])
        name = tree.feature_names[f]
        v = float(np.float32(x[f]))
        thr = float(tree.threshold[node])
        left, right = int(tree.children_left[node]), int(tree.children_right[node])
        n, nl, nr = (float(tree.n_node_samples[i]) for i in (node, left, right))
        decrease = (n * tree.impurity[node] - nl * tree.impurity[left]
                    - nr * tree.impurity[right]) / total
        child = left if left_ else right
        steps.append(PathStep(node=node, feature=name, value=v, threshold=thr, went_left=left_,
                              numeric=is_numeric(name), impurity_decrease=float(decrease),
                              depth=depth, holds=bool((xf[f] <= thr) == left_),
                              contribution=share(child) - share(node)))
    return tuple(steps)


def _route_end(tree: TreeModel, route: Sequence[tuple[int, bool]]) -> int:
    """The node a route of (node, went left) steps arrives at (the root for no steps)."""
    if not route:
        return 0
    node, left_ = route[-1]
    return int(tree.children_left[node] if left_ else tree.children_right[node])


def extract_path(tree: TreeModel, x: np.ndarray, *, head: str | None = None,
                 choice: str | None = None) -> DecisionPath:
    """The path shown for one point ``x`` (158 RAW features) at one head (see
    :class:`DecisionPath`). ``choice`` is the network's choice at this head (a label of the
    head's children); it defaults to the surrogate's own leaf class."""
    x = tree.inputs(np.asarray(x, dtype=np.float64).reshape(-1))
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


def __getattr__(name: str) -> Any:
    # lazily, since hibridge.explain.explanation imports this module
    if name in _MOVED:
        from hibridge.explain import explanation

        return getattr(explanation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
