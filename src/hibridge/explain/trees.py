"""The surrogate tree itself: :class:`TreeModel`, a checked copy of a fitted scikit-learn tree's
arrays (``children_left/right``, ``feature``, ``threshold``, ``value``) that predicts, cuts to a
depth and walks paths without scikit-learn, and refuses a structure that is not a tree (broken
child links, loops) so that walking it always ends at a leaf.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hibridge.errors import BundleError
from hibridge.features import FEATURE_NAMES


@dataclass(frozen=True)
class TreeModel:
    """A fitted binary classification tree held as plain arrays (no pickle, no sklearn object).

    The arrays mirror scikit-learn's ``tree_``: ``feature[i] < 0`` marks a leaf; a sample goes
    left at node ``i`` when ``x[feature[i]] <= threshold[i]`` (compared, as scikit-learn does,
    after casting the features to float32). ``value`` is ``(n_nodes, n_classes)`` class
    fractions; ``classes`` names the columns of ``value``. ``n_node_samples`` counts every
    fitting point that reached a node (real and synthetic); ``n_real``, when known, the real
    decision points among them (:meth:`with_real_counts`; None for trees stored without it).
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
    n_real: np.ndarray | None = None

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
        if self.n_real is not None and (len(self.n_real) != n or np.any(
                self.n_real < 0) or np.any(self.n_real > self.n_node_samples)):
            raise BundleError(f"surrogate tree {self.name!r}: array n_real_samples is not a "
                              f"count per node of at most its points")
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
                         impurity=self.impurity[idx].copy(), feature_names=self.feature_names,
                         n_real=None if self.n_real is None else self.n_real[idx].copy())

    def node_counts(self, X: np.ndarray) -> np.ndarray:
        """(n_nodes,) how many rows of ``X`` reach each node (:meth:`decision_path`)."""
        return self.decision_path(X).sum(axis=0)

    def with_real_counts(self, X_real: np.ndarray) -> TreeModel:
        """This tree knowing how many of its fitting points at each node are real: ``X_real``
        the real rows it was fitted on (the rest of ``n_node_samples`` are synthetic)."""
        return replace(self, n_real=self.node_counts(X_real))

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

    def inputs(self, X_raw: np.ndarray) -> np.ndarray:
        """The rows in this tree's input space: raw rows (158 features) get the participation
        summaries appended when the tree splits on them (:mod:`hibridge.explain.inputs`); rows
        that already have one column per input pass through."""
        from hibridge.explain.inputs import tree_inputs

        return tree_inputs(X_raw, self.feature_names)

    @staticmethod
    def _as_float32(X: np.ndarray) -> np.ndarray:
        # scikit-learn compares float32 features with float64 thresholds; do the same so every
        # point lands in the same leaf as it would in the original tree.
        return np.asarray(X, dtype=np.float32).astype(np.float64)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Leaf index of each row of ``X`` (n, 158 raw features, or n, n_inputs)."""
        Xf = self._as_float32(self.inputs(np.atleast_2d(X)))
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
        xf = self._as_float32(self.inputs(np.asarray(x).reshape(1, -1)))[0]
        out, node = [0], 0
        while self.feature[node] >= 0:
            f = int(self.feature[node])
            node = int(self.children_left[node] if xf[f] <= self.threshold[node]
                       else self.children_right[node])
            out.append(node)
        return out

    def decision_path(self, X: np.ndarray) -> np.ndarray:
        """Dense (n, n_nodes) 0/1 indicator of visited nodes, like sklearn's ``decision_path``
        (every row routed at once, as :meth:`apply` routes them)."""
        Xf = self._as_float32(self.inputs(np.atleast_2d(X)))
        out = np.zeros((len(Xf), self.n_nodes), dtype=np.int64)
        node = np.zeros(len(Xf), dtype=np.int64)
        rows = np.arange(len(Xf))
        while len(rows):
            out[rows, node[rows]] = 1
            rows = rows[self.feature[node[rows]] >= 0]
            cur = node[rows]
            go_left = Xf[rows, self.feature[cur]] <= self.threshold[cur]
            node[rows] = np.where(go_left, self.children_left[cur], self.children_right[cur])
        return out

    # -- persistence as plain arrays --------------------------------------------------------

    def arrays(self) -> dict[str, np.ndarray]:
        """The tree's arrays (for safetensors); names are prefixed by the caller."""
        out = {
            "children_left": self.children_left, "children_right": self.children_right,
            "feature": self.feature, "threshold": self.threshold, "value": self.value,
            "n_node_samples": self.n_node_samples, "impurity": self.impurity,
        }
        if self.n_real is not None:
            out["n_real_samples"] = self.n_real
        return out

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
                n_real=(np.asarray(arrays["n_real_samples"], dtype=np.int64)
                        if "n_real_samples" in arrays else None),
            )
        except KeyError as e:
            raise BundleError(f"surrogate tree {name!r}: missing array {e}") from None
