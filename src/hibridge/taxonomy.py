"""Dialogue acts, addressee classes, joint classes, and the generic decision ``Hierarchy``.

Everything downstream (labels, models, metrics, explanations) indexes classes through this
module, so the orders defined here are part of the file formats and must never change.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from hibridge.errors import ConfigError, DataError, HyperparameterError

#: The 11 fine dialogue acts, in the feature vocabulary order (paper Table A.2).
FINE_ACTS: tuple[str, ...] = (
    "Statement",
    "Factual Question",
    "Opinion Question",
    "Offer",
    "Small Talk",
    "Opinion",
    "Comment",
    "Follow Up",
    "Positive Answer",
    "Negative Answer",
    "Other Answer",
)

#: The 5 leaf dialogue-act classes (prediction targets).
LEAVES: tuple[str, ...] = ("Question", "Statement", "Acknowledgement", "Follow-up", "Answer")

#: fine act -> leaf
FINE_TO_LEAF: dict[str, str] = {
    "Factual Question": "Question",
    "Opinion Question": "Question",
    "Offer": "Question",
    "Small Talk": "Question",
    "Statement": "Statement",
    "Opinion": "Acknowledgement",
    "Comment": "Acknowledgement",
    "Follow Up": "Follow-up",
    "Positive Answer": "Answer",
    "Negative Answer": "Answer",
    "Other Answer": "Answer",
}

#: The two first-level dialogue-act classes and their leaves.
INITIATIVE = "INITIATIVE"
RESPONSIVE = "RESPONSIVE"
LEVEL1: dict[str, tuple[str, ...]] = {
    INITIATIVE: ("Question", "Statement"),
    RESPONSIVE: ("Acknowledgement", "Follow-up", "Answer"),
}
LEAF_TO_LEVEL1: dict[str, str] = {leaf: lv for lv, leaves in LEVEL1.items() for leaf in leaves}

#: Addressee classes.
ALL = "ALL"
INDIVIDUAL = "INDIVIDUAL"
ADDRESSEE_CLASSES: tuple[str, ...] = (ALL, INDIVIDUAL)

#: Root of every behaviour hierarchy (the robot has decided to speak).
SPEAK = "SPEAK"

#: The speak gate's one name (model name, results key, surrogate tree).
GATE = "gate"
#: The speak gate's two classes, in ``predict_proba`` column order.
GATE_CLASSES: tuple[str, str] = ("SILENT", "SPEAK")


def joint_class(leaf: str, addressee_class: str) -> str:
    """Name of a joint class, e.g. ``"Answer|INDIVIDUAL"``."""
    return f"{leaf}|{addressee_class}"


#: The 10 joint classes in their fixed, documented order: leaf-major, ALL before INDIVIDUAL.
JOINT_CLASSES: tuple[str, ...] = tuple(
    joint_class(leaf, a) for leaf in LEAVES for a in ADDRESSEE_CLASSES
)
JOINT_INDEX: dict[str, int] = {c: i for i, c in enumerate(JOINT_CLASSES)}

_FINE_LOOKUP: dict[str, str] = {a.casefold(): a for a in FINE_ACTS}


def canonical_act(label: str) -> str | None:
    """The canonical spelling of a fine act (case- and space-insensitive), or None if unknown."""
    key = " ".join(str(label).split()).casefold()
    return _FINE_LOOKUP.get(key)


def split_joint(name: str) -> tuple[str, str]:
    """``"Answer|ALL"`` -> ``("Answer", "ALL")``; raises DataError for a foreign name."""
    if name not in JOINT_INDEX:
        raise DataError(f"unknown behaviour class {name!r}; expected one of {list(JOINT_CLASSES)}")
    leaf, addr = name.split("|")
    return leaf, addr


def ranking(proba: np.ndarray) -> np.ndarray:
    """Class indices from most to least probable along the last axis (one row or a matrix);
    ties by lower class index first. The one ranking rule of every model, metric and runtime."""
    return np.argsort(-np.asarray(proba, dtype=np.float64), axis=-1, kind="stable")


def top_k(proba: np.ndarray, classes: Sequence[str],
          k: int | None = None) -> list[list[tuple[str, float]]]:
    """The ``k`` most probable ``(class, probability)`` pairs of each row of ``proba`` (a row
    or an (n, C) matrix), most probable first, ties in class order; ``k=None``: every class."""
    p = np.atleast_2d(np.asarray(proba))
    order = ranking(p)[:, :k]
    return [[(classes[int(j)], float(p[i, j])) for j in row] for i, row in enumerate(order)]


def behaviour_index(fine_act: str, addressee_is_all: bool) -> int:
    """Joint class index of a robot turn with ``fine_act`` addressed to ALL or one person."""
    leaf = FINE_TO_LEAF[fine_act]
    return JOINT_INDEX[joint_class(leaf, ALL if addressee_is_all else INDIVIDUAL)]


# --------------------------------------------------------------------------------------
# Generic hierarchy
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Node:
    """One node of a decision hierarchy.

    ``id`` is the path of labels below the root joined by ``/`` (the root's id is its label),
    so ids are unique and readable: ``SPEAK``, ``ALL``, ``INDIVIDUAL/RESPONSIVE``.
    Internal nodes own a classification head over ``children``; leaves carry ``class_label``.
    """

    id: str
    label: str
    parent: str | None
    depth: int
    children: tuple[str, ...]
    class_label: str | None

    @property
    def is_leaf(self) -> bool:
        return not self.children


class Hierarchy:
    """A tree of decision nodes whose root-to-leaf paths are the output classes.

    Build one from a nested mapping ``{label: subtree}``; a leaf is ``label: "class"``
    (the class it stands for). Path probability = product of the conditional head
    probabilities along the path, so any tree defines a distribution over ``classes``.

    >>> h = Hierarchy.from_spec("toy", {"SPEAK": {"A": "a", "B": {"B1": "b1", "B2": "b2"}}})
    >>> h.classes
    ('a', 'b1', 'b2')
    >>> h.distance("a", "b2")
    3
    """

    def __init__(self, name: str, spec: Mapping[str, Any], classes: Sequence[str] | None = None):
        if len(spec) != 1:
            raise ConfigError("a hierarchy spec must have exactly one root")
        self.name = name
        self._spec = spec
        nodes: dict[str, Node] = {}
        leaves: list[str] = []

        def build(label: str, sub: Any, parent: str | None, depth: int) -> str:
            node_id = label if parent is None else (
                label if depth == 1 else f"{parent}/{label}")
            if node_id in nodes:
                raise ConfigError(f"hierarchy {name!r}: duplicate node {node_id!r}")
            if isinstance(sub, Mapping):
                if len(sub) < 2:
                    raise ConfigError(
                        f"hierarchy {name!r}: internal node {node_id!r} needs >= 2 children")
                nodes[node_id] = Node(node_id, label, parent, depth, (), None)  # placeholder
                kids = tuple(build(k, v, node_id, depth + 1) for k, v in sub.items())
                nodes[node_id] = Node(node_id, label, parent, depth, kids, None)
            elif isinstance(sub, str):
                nodes[node_id] = Node(node_id, label, parent, depth, (), sub)
                leaves.append(node_id)
            else:
                raise ConfigError(
                    f"hierarchy {name!r}: node {node_id!r} must map to a dict or a class name")
            return node_id

        (root_label, root_sub), = spec.items()
        self.root = build(root_label, root_sub, None, 0)
        if nodes[self.root].is_leaf:
            raise ConfigError(f"hierarchy {name!r}: the root must have children")
        self.nodes: dict[str, Node] = nodes
        leaf_classes = [nodes[n].class_label for n in leaves]
        if len(set(leaf_classes)) != len(leaf_classes):
            raise ConfigError(f"hierarchy {name!r}: every leaf must stand for a distinct class")
        if classes is None:
            classes = leaf_classes
        if sorted(classes) != sorted(leaf_classes):  # type: ignore[type-var]
            raise ConfigError(
                f"hierarchy {name!r}: leaves {sorted(leaf_classes)} do not match "  # type: ignore[type-var]
                f"classes {sorted(classes)}")
        self.classes: tuple[str, ...] = tuple(classes)
        self.class_index: dict[str, int] = {c: i for i, c in enumerate(self.classes)}
        self._leaf_of_class = {nodes[n].class_label: n for n in leaves}

    # -- construction -------------------------------------------------------------------

    @classmethod
    def from_spec(cls, name: str, spec: Mapping[str, Any],
                  classes: Sequence[str] | None = None) -> Hierarchy:
        return cls(name, spec, classes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe description, enough to rebuild the hierarchy exactly."""
        return {"name": self.name, "spec": _plain(self._spec), "classes": list(self.classes)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Hierarchy:
        try:
            return cls(str(d["name"]), d["spec"], d.get("classes"))
        except (KeyError, TypeError) as e:
            raise ConfigError(f"bad hierarchy description: {e}") from e

    # -- structure ----------------------------------------------------------------------

    @cached_property
    def internal_nodes(self) -> tuple[str, ...]:
        """Internal node ids in breadth-first order; one classification head each."""
        out: list[str] = []
        frontier = [self.root]
        while frontier:
            nxt: list[str] = []
            for n in frontier:
                if not self.nodes[n].is_leaf:
                    out.append(n)
                    nxt.extend(self.nodes[n].children)
            frontier = nxt
        return tuple(out)

    @cached_property
    def levels(self) -> tuple[tuple[str, ...], ...]:
        """Internal nodes grouped by depth (level k has one embedding block in the model)."""
        depth = max(self.nodes[n].depth for n in self.internal_nodes) + 1
        return tuple(
            tuple(n for n in self.internal_nodes if self.nodes[n].depth == k) for k in range(depth)
        )

    def path(self, class_label: str) -> tuple[str, ...]:
        """Node ids from the root to the leaf of ``class_label``."""
        try:
            node = self._leaf_of_class[class_label]
        except KeyError:
            raise DataError(f"class {class_label!r} is not in hierarchy {self.name!r}") from None
        out = [node]
        while self.nodes[out[-1]].parent is not None:
            out.append(self.nodes[out[-1]].parent)  # type: ignore[arg-type]
        return tuple(reversed(out))

    def decisions(self, class_label: str) -> tuple[tuple[str, int], ...]:
        """(head node id, chosen child index) along the path to ``class_label``."""
        p = self.path(class_label)
        return tuple((p[i], self.nodes[p[i]].children.index(p[i + 1])) for i in range(len(p) - 1))

    def distance(self, a: str, b: str) -> int:
        """Tree distance: number of edges between the leaves of classes ``a`` and ``b``."""
        pa, pb = self.path(a), self.path(b)
        common = 0
        for x, y in zip(pa, pb, strict=False):
            if x != y:
                break
            common += 1
        return (len(pa) - common) + (len(pb) - common)

    @cached_property
    def distance_matrix(self) -> np.ndarray:
        """(C, C) tree distances between classes in ``classes`` order."""
        c = self.classes
        return np.array([[self.distance(a, b) for b in c] for a in c], dtype=np.float64)

    @cached_property
    def head_targets(self) -> dict[str, np.ndarray]:
        """For each head, the child index each class's path takes there, or -1 if it does not
        pass through that head. Used to build per-head training targets from class labels."""
        out = {h: np.full(len(self.classes), -1, dtype=np.int64) for h in self.internal_nodes}
        for ci, c in enumerate(self.classes):
            for head, child in self.decisions(c):
                out[head][ci] = child
        return out

    def node_label(self, node_id: str) -> str:
        return self.nodes[node_id].label

    def __repr__(self) -> str:
        heads, classes = len(self.internal_nodes), len(self.classes)
        return f"Hierarchy({self.name!r}, heads={heads}, classes={classes})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Hierarchy) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.name, self.classes))


def _plain(spec: Any) -> Any:
    if isinstance(spec, Mapping):
        return {str(k): _plain(v) for k, v in spec.items()}
    return spec


def _addressee_first_spec() -> dict[str, Any]:
    return {SPEAK: {
        a: {lv: {leaf: joint_class(leaf, a) for leaf in LEVEL1[lv]} for lv in LEVEL1}
        for a in ADDRESSEE_CLASSES
    }}


def _dialogue_act_first_spec() -> dict[str, Any]:
    return {SPEAK: {
        lv: {leaf: {a: joint_class(leaf, a) for a in ADDRESSEE_CLASSES} for leaf in LEVEL1[lv]}
        for lv in LEVEL1
    }}


def _flat_spec() -> dict[str, Any]:
    return {SPEAK: {c: c for c in JOINT_CLASSES}}


#: Built-in structure names accepted everywhere (CLI ``--structure``).
STRUCTURES: tuple[str, ...] = ("flat", "addressee-first", "dialogue-act-first")
#: The two inference strategies of every structure.
INFERENCES: tuple[str, ...] = ("deterministic", "bayesian")


def model_name(structure: str, inference: str) -> str:
    """Name of a proposed model: ``("flat", "bayesian")`` -> ``"flat-bayesian"``."""
    return f"{structure}-{inference}"


def split_model_name(name: str) -> tuple[str, str] | None:
    """``"addressee-first-bayesian"`` -> ``("addressee-first", "bayesian")``; None when the
    name is not ``<structure>-<inference>`` (baselines, the gate). Any structure name is
    accepted, so models over user hierarchies are named the same way."""
    for inference in INFERENCES:
        suffix = f"-{inference}"
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], inference
    return None


def builtin_hierarchy(structure: str) -> Hierarchy:
    """One of the three built-in structures over the 10 joint classes."""
    specs = {
        "flat": _flat_spec,
        "addressee-first": _addressee_first_spec,
        "dialogue-act-first": _dialogue_act_first_spec,
    }
    if structure not in specs:
        raise HyperparameterError(f"unknown structure {structure!r}; choose one of "
                                  f"{', '.join(STRUCTURES)}")
    return Hierarchy(structure, specs[structure](), JOINT_CLASSES)


def _some(names: Sequence[str], at_most: int = 3) -> str:
    shown = ", ".join(names[:at_most])
    return shown + (f" and {len(names) - at_most} more" if len(names) > at_most else "")


def in_joint_order(hierarchy: Hierarchy) -> Hierarchy:
    """``hierarchy`` with its classes in ``JOINT_CLASSES`` order. A behaviour model's labels
    are indices into that order and its ``predict_proba`` columns follow it, so a tree that
    lists its leaves in another order must be read in this one (else index i would train the
    path of the tree's i-th leaf). Leaves that are not the 10 joint classes are a ConfigError
    saying which are needed."""
    leaves = hierarchy.classes
    if tuple(leaves) == JOINT_CLASSES:
        return hierarchy
    if sorted(leaves) != sorted(JOINT_CLASSES):
        missing = [c for c in JOINT_CLASSES if c not in leaves]
        foreign = [c for c in leaves if c not in JOINT_INDEX]
        raise HyperparameterError(
            f"hierarchy {hierarchy.name!r} must have the 10 joint classes as leaves, each "
            f"once, in any tree and any order ({', '.join(JOINT_CLASSES)}); it lacks "
            f"{_some(missing) or 'none'} and has {_some(foreign) or 'no other class'}")
    return Hierarchy(hierarchy.name, hierarchy.to_dict()["spec"], JOINT_CLASSES)


def participant_hierarchy(
    participants: Iterable[str] = ("part_1", "part_2", "part_3"),
) -> Hierarchy:
    """An example user hierarchy that resolves INDIVIDUAL into participants:
    SPEAK -> {ALL, INDIVIDUAL -> {part_1, part_2, ...}} -> {INITIATIVE, RESPONSIVE} -> leaf.
    Its classes are ``Leaf|ALL`` and ``Leaf|part_k``."""
    parts = tuple(participants)

    def acts(addr: str) -> dict[str, Any]:
        return {lv: {leaf: joint_class(leaf, addr) for leaf in LEVEL1[lv]} for lv in LEVEL1}

    spec = {SPEAK: {ALL: acts(ALL), INDIVIDUAL: {p: acts(p) for p in parts}}}
    return Hierarchy("participant-first", spec)
