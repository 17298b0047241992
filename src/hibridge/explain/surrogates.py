"""Decision-tree surrogates of a behaviour model and its speak gate, fitted by distillation.

A network gives no feature-level reasons, so we fit decision trees on the 158 RAW features and
the 14 participation summaries derived from them (:mod:`hibridge.explain.inputs`; so every
threshold is in real units: seconds, 0/1 flags, shares of the speaking time, counts) to the
*network's own decisions*: one
tree for a flat model (target = its argmax joint class), one per head of a hierarchical model
(target = that head's argmax child; tree named by the head id: ``SPEAK``, ``ALL``,
``INDIVIDUAL/RESPONSIVE`` ...), and one for the speak gate (``GATE``; target = the gate's
decision at its threshold).

**Distillation.** The real decision points are split (seeded, stratified) into a fitting part
and a held-out part (25 %). The trees are fitted on the fitting part *plus* many synthetic
points drawn around it and labelled by the network (:mod:`hibridge.explain.distill`: re-timed
conversations, re-sampled window turns, simulated continuations); nothing drawn around a
held-out point is used. **Fidelity** is the tree's agreement with the network on the held-out
*real* points only. By default this runs once per fold of a 4-fold split (cross-fitting, so
every real point is held out once and the fidelities pool the folds), and the trees kept are
fitted the same way on every real point (:func:`fit_surrogates`). The synthetic points of all
these fits come from one pool drawn around every real point and labelled by the network once;
each fit takes its share drawn around its own fitting points.

**Depth.** Each tree's depth is the smallest (up to ``max_depth``) whose fidelity reaches the
``target`` and is within :data:`DEPTH_TOLERANCE` of the best depth's, judged on a validation
part of the fitting points and every synthetic point drawn around them (a tree fitted without
them; :data:`VALIDATION_POINTS`), so the held-out points never choose the depth. The reported
depth table (held-out fidelity at depths 1..8 of the same greedy tree, cut at each depth) is
the fidelity-vs-depth curve; ``fidelity_by_depth.png`` draws it per tree. A cut tree drops
splits whose two sides predict the same class, so every split on a path matters.

Which rows: behaviour heads are fitted on the decision points where the robot speaks next (the
distribution the behaviour model was trained on and whose behaviour we explain; pass
``behaviour_rows="all"`` to use every point); the gate tree on every decision point.

Storage (``BUNDLE/surrogates/``, no pickle): ``trees.safetensors`` holds every tree's arrays
(and, per node, how many of its fitting points were real decision points: ``n_real_samples``),
``manifest.json`` the names, classes, fidelities, depth tables and the SHA-256 of the tensor
file, one PNG drawing per tree and the fidelity-vs-depth PNG. Trees load back into
:class:`~hibridge.explain.trees.TreeModel`, which checks their structure (a tree, no loops).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_directory, atomic_write_bytes, atomic_write_text
from hibridge._seeds import sklearn_seed
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.explain import _access
from hibridge.explain.distill import Synthetic, synthesize
from hibridge.explain.inputs import TIMING_FEATURES, TREE_FEATURES, tree_inputs
from hibridge.explain.paths import GATE
from hibridge.explain.trees import TreeModel
from hibridge.features import FEATURE_NAMES, N_FEATURES
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import Hierarchy

SURROGATE_DIR = "surrogates"
MANIFEST = "manifest.json"
TENSORS = "trees.safetensors"
CURVE_PNG = "fidelity_by_depth.png"
FORMAT = "hibridge-surrogates"
#: 4 = the trees split the raw features, the participation summaries, the grouped flags and
#: the timing summaries (:data:`~hibridge.explain.inputs.TREE_FEATURES`); 3 = the same without
#: the timing summaries; 2 = the raw 158 features only (3 and 2 are still read: their trees
#: predict on a prefix of the same columns); version 1 trees split standardised values
#: (refused).
VERSION = 4
_RAW_ONLY_VERSION = 2
_NO_TIMING_VERSION = 3
#: Depths of the depth-vs-fidelity table.
TABLE_DEPTHS: tuple[int, ...] = tuple(range(1, 9))
#: Default deepest tree and fidelity target (issue 12: depth <= 6, fidelity >= 0.90).
DEFAULT_MAX_DEPTH = 6
DEFAULT_TARGET = 0.90
#: Default number of synthetic points for the behaviour trees and for the gate tree.
DEFAULT_SYNTHETIC = 8000
DEFAULT_GATE_SYNTHETIC = 10000
#: Whether fidelity is measured by cross-fitting (every real point held out once; see
#: :func:`fit_surrogates`) rather than on one held-out part.
CROSS_FIT = True
#: Fraction of the fitting points that choose the depth (validation).
VALIDATION = 0.2
#: Which points judge the depth: "real" (the validation part of the real fitting points) or
#: "pooled" (those and every synthetic point drawn around them: the same points a tree fitted
#: without them never saw, 40x more of them, so the choice is less noisy).
VALIDATION_POINTS = "pooled"
#: A depth reaching the target is kept only if its validation fidelity is within this of the
#: best depth's (up to ``max_depth``).
DEPTH_TOLERANCE = 0.005
#: Experiment (docs/history.md, "Explanations": a root lookahead; off): the root split of a
#: classification tree chosen among the greedy root and the best single splits on
#: ``ROOT_CANDIDATES - 1`` other inputs, by inner cross-validation on the real fitting points
#: (``ROOT_FOLDS`` groups; a group's synthetic points are left out with it), the rest grown
#: greedily. 1 = greedy CART.
ROOT_CANDIDATES = 1
ROOT_FOLDS = 4
#: Weight of a real fitting point relative to a synthetic one.
REAL_WEIGHT = 1.0
#: Regression trees on the network's probabilities (True) or classification trees on its
#: decisions (False); and how a head's rows are weighted ("none", or "mass": by the
#: probability of reaching the head, floored at ``_MASS_FLOOR``). Measured with
#: ``benchmarks/fidelity.py`` (docs/decisions.md, "Surrogate fidelity").
SOFT = False
WEIGHTING = "none"
_MASS_FLOOR = 0.2
#: Class names of the gate surrogate.
GATE_CLASSES: tuple[str, str] = ("SILENT", "SPEAK")
#: Experiment: the behaviour trees are also fitted on the fitting part's real decision points
#: where the robot stays silent (labelled by the network; they are not measured).
SILENT_ROWS = False
#: Whether the trees split the participation summaries too (the default; off = version 2).
PARTICIPATION = True
_FEATURE_LISTS: dict[int, tuple[str, ...]] = {
    _RAW_ONLY_VERSION: FEATURE_NAMES,
    _NO_TIMING_VERSION: TREE_FEATURES[:len(TREE_FEATURES) - len(TIMING_FEATURES)],
    VERSION: TREE_FEATURES}
_FEATURES_SHA = {v: hashlib.sha256("\n".join(names).encode()).hexdigest()
                 for v, names in _FEATURE_LISTS.items()}


#: The manifest's key holding the checksum of its other fields.
MANIFEST_SHA = "manifest_sha256"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------------------
# Targets from the network
# --------------------------------------------------------------------------------------


@dataclass
class HeadTarget:
    """What one head's tree imitates: ``y`` = the network's decision at the head per row (an
    index into ``labels``), ``proba`` = its conditional probabilities (n, len(labels)) and
    ``mass`` = the network's probability of reaching the head at all (n,)."""

    y: np.ndarray
    labels: tuple[str, ...]
    proba: np.ndarray
    mass: np.ndarray


def network_heads(bundle: Any, X_raw: np.ndarray) -> dict[str, HeadTarget]:
    """The network's decision, probabilities and path mass at every head, per row.

    The decision at a head on the path to the network's chosen joint class (its argmax) is the
    child on that path; elsewhere it is the head's own argmax. The two differ only where the
    greedy walk down the heads misses the joint argmax (0.7-7 % of the robot decisions of the
    default bundles on SPRING and the simulator, 23 % for the deterministic ones on AMI),
    and the explanation always states the joint argmax, so the trees imitate that."""
    h: Hierarchy = _access.hierarchy(bundle)
    raw_joint = _access.joint_probabilities(bundle, X_raw)   # in classes(bundle) order
    joint = _access.in_hierarchy_order(bundle, raw_joint)
    heads = _access.heads_from_joint(bundle, raw_joint)
    chosen = np.argmax(joint, axis=1)
    below: dict[str, list[int]] = {}
    for ci, c in enumerate(h.classes):
        for node in h.path(c):
            below.setdefault(node, []).append(ci)
    out: dict[str, HeadTarget] = {}
    for head in h.internal_nodes:
        if head not in heads:
            raise ConfigError(f"the model gives no probabilities for head {head!r}")
        p = np.asarray(heads[head], dtype=np.float64)
        labels = tuple(h.nodes[c].label for c in h.nodes[head].children)
        if p.shape != (len(X_raw), len(labels)):
            raise ConfigError(f"head {head!r}: probabilities of shape {p.shape}, expected "
                              f"{(len(X_raw), len(labels))}")
        out[head] = HeadTarget(np.argmax(p, axis=1), labels, p,
                               joint[:, below[head]].sum(axis=1))
    for ci, c in enumerate(h.classes):
        rows = chosen == ci
        for head, child in h.decisions(c):
            out[head].y[rows] = child
    return out


def head_targets(bundle: Any, X_raw: np.ndarray
                 ) -> dict[str, tuple[np.ndarray, tuple[str, ...]]]:
    """For each head of the bundle's model: (the network's decision there per row, as a child
    index; child labels); see :func:`network_heads`.

    A flat model's single head is the root over the joint classes (target = argmax class)."""
    return {k: (t.y, t.labels) for k, t in network_heads(bundle, X_raw).items()}


def gate_targets(bundle: Any, X_raw: np.ndarray) -> np.ndarray:
    """The gate's decision (1 = speak) per row, at its threshold."""
    p = _access.gate_probabilities(bundle, X_raw)
    return (p >= _access.gate_threshold(bundle)).astype(np.int64)


# --------------------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------------------


@dataclass
class TreeReport:
    """Fidelity of one surrogate tree.

    ``fidelity`` = agreement with the network on held-out real rows; ``train_fidelity`` on the
    real rows it was fitted on; ``routed_fidelity`` on held-out rows whose predicted hierarchy
    path passes through this head (the rows where its path is shown; NaN when there are none
    or for the gate). ``depth_table`` = held-out fidelity per depth (the curve);
    ``validation_table`` = the validation fidelity that chose ``depth``. Cross-fitted
    (:func:`fit_surrogates`): ``fidelity``, ``routed_fidelity`` and ``depth_table`` pool the
    folds' held-out rows, ``fold_fidelity`` / ``fold_n_holdout`` give each fold's own (the
    spread one held-out part would show), and the rest describes the tree kept (fitted on
    every real row)."""

    name: str
    classes: tuple[str, ...]
    depth: int
    n_leaves: int
    fidelity: float
    train_fidelity: float
    routed_fidelity: float
    n_train: int
    n_holdout: int
    n_routed: int
    depth_table: dict[int, float]
    png: str | None = None
    n_synthetic: int = 0
    validation_table: dict[int, float] = field(default_factory=dict)
    target: float = DEFAULT_TARGET
    reached: bool = False
    fold_fidelity: tuple[float, ...] = ()
    fold_n_holdout: tuple[int, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "classes": list(self.classes), "depth": self.depth,
                "n_leaves": self.n_leaves, "fidelity": _num(self.fidelity),
                "train_fidelity": _num(self.train_fidelity),
                "routed_fidelity": _num(self.routed_fidelity), "n_train": self.n_train,
                "n_holdout": self.n_holdout, "n_routed": self.n_routed,
                "n_synthetic": self.n_synthetic, "target": self.target,
                "target_reached_on_validation": self.reached,
                "depth_table": {str(k): _num(v) for k, v in self.depth_table.items()},
                "validation_table": {str(k): _num(v)
                                     for k, v in self.validation_table.items()},
                "fold_fidelity": [_num(v) for v in self.fold_fidelity],
                "fold_n_holdout": list(self.fold_n_holdout),
                "png": self.png}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TreeReport:
        return cls(name=str(d["name"]), classes=tuple(d["classes"]), depth=int(d["depth"]),
                   n_leaves=int(d["n_leaves"]), fidelity=_flt(d["fidelity"]),
                   train_fidelity=_flt(d["train_fidelity"]),
                   routed_fidelity=_flt(d["routed_fidelity"]), n_train=int(d["n_train"]),
                   n_holdout=int(d["n_holdout"]), n_routed=int(d["n_routed"]),
                   depth_table={int(k): _flt(v) for k, v in d["depth_table"].items()},
                   png=d.get("png"), n_synthetic=int(d.get("n_synthetic", 0)),
                   validation_table={int(k): _flt(v)
                                     for k, v in d.get("validation_table", {}).items()},
                   target=float(d.get("target", DEFAULT_TARGET)),
                   reached=bool(d.get("target_reached_on_validation", False)),
                   fold_fidelity=tuple(_flt(v) for v in d.get("fold_fidelity", [])),
                   fold_n_holdout=tuple(int(v) for v in d.get("fold_n_holdout", [])))


def _num(v: float | None) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _flt(v: Any) -> float:
    return float("nan") if v is None else float(v)


# --------------------------------------------------------------------------------------
# The set of trees
# --------------------------------------------------------------------------------------


@dataclass
class SurrogateSet:
    """The surrogate trees of one bundle: ``trees`` keyed by name (``GATE`` first, then the
    heads in the hierarchy's breadth-first order), their fidelity reports, and how they were
    fitted. ``joint_fidelity`` = how often following the head trees from the root reaches the
    network's argmax joint class on held-out real rows (pooled over the ``folds`` of the
    cross-fitting when ``folds`` > 1)."""

    hierarchy: Hierarchy
    trees: dict[str, TreeModel]
    reports: dict[str, TreeReport]
    max_depth: int
    seed: int
    holdout: float
    behaviour_rows: str
    joint_fidelity: float
    n_points: int
    bundle_fingerprint: str | None = None
    target: float = DEFAULT_TARGET
    n_synthetic: int = 0
    fit_seconds: float | None = None
    #: Folds of the cross-fitting that measured the fidelities (1: one held-out part, and
    #: the trees kept are the ones measured).
    folds: int = 1
    #: The held-out real rows of the last fit (behaviour, gate), for diagnostics; not saved.
    holdout_points: dict[str, np.ndarray] | None = field(default=None, repr=False)

    @property
    def heads(self) -> tuple[str, ...]:
        return tuple(n for n in self.trees if n != GATE)

    def tree(self, name: str) -> TreeModel:
        try:
            return self.trees[name]
        except KeyError:
            raise BundleError(f"no surrogate tree {name!r}; the bundle's surrogates have "
                              f"{list(self.trees)}; run hibridge surrogates again") from None

    def follow(self, X_raw: np.ndarray) -> np.ndarray:
        """Joint class index reached by following the head trees from the root, per row."""
        h = self.hierarchy
        X = np.atleast_2d(X_raw)
        node = np.full(len(X), h.root, dtype=object)
        out = np.full(len(X), -1, dtype=np.int64)
        pending = np.ones(len(X), dtype=bool)
        while pending.any():
            for head in {str(n) for n in node[pending]}:
                rows = np.nonzero(pending & (node == head))[0]
                t = self.tree(head)
                labels = np.asarray(t.classes, dtype=object)[t.predict_index(X[rows])]
                by_label = {h.nodes[c].label: c for c in h.nodes[head].children}
                for r, lab in zip(rows, labels, strict=True):
                    child = by_label[lab]
                    if h.nodes[child].is_leaf:
                        out[r] = h.class_index[h.nodes[child].class_label]  # type: ignore[index]
                        pending[r] = False
                    node[r] = child
        return out

    # -- persistence ------------------------------------------------------------------------

    @property
    def version(self) -> int:
        """Format version of these trees: the oldest whose feature list holds every input
        they were fitted on (2: the 158 raw features only)."""
        names = {t.feature_names for t in self.trees.values()}
        for v in sorted(_FEATURE_LISTS):
            if names <= {_FEATURE_LISTS[v]}:
                return v
        return VERSION

    def manifest(self, tensor_sha: str) -> dict[str, Any]:
        """The manifest's fields and their own checksum (``manifest_sha256``), as a bundle's
        ``bundle.json`` carries its own: an edited class list or fidelity is refused."""
        from hibridge.models.persistence import sha256_json

        doc = self._manifest_fields(tensor_sha)
        return {**doc, MANIFEST_SHA: sha256_json(doc)}

    def _manifest_fields(self, tensor_sha: str) -> dict[str, Any]:
        v = self.version
        return {
            "format": FORMAT, "version": v,
            "features": {_RAW_ONLY_VERSION: "raw", _NO_TIMING_VERSION: "raw+participation"}
            .get(v, "raw+participation+timing"),
            "hierarchy": self.hierarchy.to_dict(),
            "feature_names_sha256": _FEATURES_SHA[v], "n_features": len(_FEATURE_LISTS[v]),
            "max_depth": self.max_depth, "target": self.target, "seed": self.seed,
            "holdout": self.holdout, "folds": self.folds,
            "behaviour_rows": self.behaviour_rows,
            "n_points": self.n_points, "n_synthetic": self.n_synthetic,
            "joint_fidelity": _num(self.joint_fidelity),
            "fit_seconds": self.fit_seconds,
            "bundle_fingerprint": self.bundle_fingerprint,
            "curve_png": CURVE_PNG,
            "trees": [self.reports[n].to_dict() for n in self.trees],
            "tensors": TENSORS, "tensors_sha256": tensor_sha,
        }

    def save(self, bundle_dir: str | os.PathLike[str], *, plots: bool = True,
             progress: ProgressCallback | None = None) -> Path:
        """Write ``bundle_dir/surrogates/`` all at once: the folder is built beside the target
        and swapped in, so a failure leaves the previous surrogates (or none) intact."""
        from safetensors.numpy import save as st_save

        bundle = Path(bundle_dir)
        if bundle.exists() and not bundle.is_dir():
            raise BundleError(f"{bundle}: not a directory; give the bundle directory")
        bundle.mkdir(parents=True, exist_ok=True)
        tensors: dict[str, np.ndarray] = {}
        for i, name in enumerate(self.trees):
            for key, arr in self.trees[name].arrays().items():
                tensors[f"tree{i}.{key}"] = np.ascontiguousarray(arr)
        data = st_save(tensors)
        target = bundle / SURROGATE_DIR
        with atomic_directory(target) as tmp:
            atomic_write_bytes(tmp / TENSORS, data)
            if plots:
                names = list(self.trees)
                for i, name in enumerate(names):
                    png = f"tree_{i:02d}_{name.replace('/', '-')}.png"
                    atomic_write_bytes(tmp / png, self._draw(name))
                    self.reports[name].png = png
                    if progress is not None:
                        progress("drawing trees", i + 1, len(names))
                atomic_write_bytes(tmp / CURVE_PNG, self.draw_curve())
            atomic_write_text(tmp / MANIFEST,
                              json.dumps(self.manifest(_sha256(data)), indent=2) + "\n")
        return target

    def tree_title(self, name: str) -> str:
        """The title of a tree's drawing. A flat model's one behaviour tree is named by what
        it decides - "behaviour (10 classes): surrogate of the flat model" - not by its head
        id ``SPEAK``, which beside the GATE tree (leaves SPEAK / SILENT) read as a speak
        decision; a hierarchical head keeps its id (``surrogate 'ALL/RESPONSIVE'``)."""
        rep = self.reports[name]
        h = self.hierarchy
        kids = h.nodes[name].children if name in h.nodes else ()
        if name == h.root and kids and all(h.nodes[c].is_leaf for c in kids):
            what = f"behaviour ({len(kids)} classes): surrogate of the flat model"
        else:
            what = f"surrogate '{name}'"
        below = (f", below the {rep.target:.0%} target"
                 if np.isfinite(rep.fidelity) and rep.fidelity < rep.target else "")
        tree = self.trees.get(name)
        if tree is not None and tree.n_nodes == 1:  # one leaf: say what it always says
            cls = tree.classes[int(np.argmax(tree.value[0]))]
            if rep.fidelity >= 1.0:
                return (f"{what}: constant, the network always chooses {cls} here (one leaf; "
                        f"held-out fidelity {rep.fidelity:.1%})")
            return (f"{what}: constant, always {cls} (one leaf; the network chooses it on "
                    f"{rep.fidelity:.1%} of the held-out points{below})")
        return f"{what} (depth {rep.depth}, held-out fidelity {rep.fidelity:.1%}{below})"

    def class_colours(self) -> dict[str, tuple[float, float, float]]:
        """One colour per class name for every tree of the set (trees in order, each tree's
        classes in order), so a class looks the same in every drawing."""
        from hibridge.explain.drawing import class_colours

        return class_colours([c for t in self.trees.values() for c in t.classes])

    def _draw(self, name: str) -> bytes:
        from hibridge.explain.drawing import draw_tree

        return draw_tree(self.trees[name], self.tree_title(name), colours=self.class_colours())

    def draw_curve(self) -> bytes:
        """PNG of held-out fidelity vs depth, one line per tree, chosen depths marked."""
        from hibridge.explain.drawing import draw_curve

        return draw_curve(self.reports, self.target, self.max_depth,
                          joint=self.joint_fidelity if len(self.heads) > 1 else None,
                          folds=self.folds)


# --------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------


def _split(y: np.ndarray, holdout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded stratified train/holdout indices; classes too rare to stratify are pooled."""
    from sklearn.model_selection import train_test_split

    idx = np.arange(len(y))
    strata = np.asarray(y).copy()
    values, counts = np.unique(strata, return_counts=True)
    rare = values[counts < 2]
    if len(rare):
        strata[np.isin(strata, rare)] = -99
    try:
        tr, ho = train_test_split(idx, test_size=holdout,
                                  random_state=sklearn_seed(seed), stratify=strata)
    except ValueError:
        tr, ho = train_test_split(idx, test_size=holdout, random_state=sklearn_seed(seed))
    return np.sort(tr), np.sort(ho)


def _fit_tree(name: str, X: np.ndarray, y: np.ndarray, soft: np.ndarray | None,
              w: np.ndarray | None, depth: int, seed: int, labels: Sequence[str],
              feature_names: Sequence[str] | None = None,
              root: tuple[int, float] | None = None) -> TreeModel:
    """A greedy tree on the rows ``X`` (raw 158 columns, or already one column per input of
    ``feature_names``, default :data:`TREE_FEATURES`; the raw ones get the participation
    summaries appended): a classification tree on the decisions ``y``, or, with
    ``soft`` (n, len(labels)) probabilities, a multi-output regression tree on them (each
    leaf predicts its mean probability vector's argmax): a split is then chosen by how much it
    explains of the network's probabilities, not only of its argmax, which spends the depth
    on the boundaries the network actually draws. ``root`` = (input, threshold) forces the
    root split of a classification tree (see :func:`_choose_root`)."""
    names = tuple(TREE_FEATURES if feature_names is None else feature_names)
    Xf = tree_inputs(X, names).astype(np.float32)
    if root is not None and soft is None and depth >= 2:
        return _rooted_tree(name, Xf, y, w, depth, seed, labels, names, root)
    if soft is None:
        sk = _classifier(Xf, y, w, depth, seed)
        return TreeModel.from_sklearn(name, sk, [labels[int(c)] for c in sk.classes_],
                                      feature_names=names)
    from sklearn.tree import DecisionTreeRegressor

    sk = DecisionTreeRegressor(max_depth=depth,
                               random_state=sklearn_seed(seed)).fit(Xf, soft, sample_weight=w)
    t = sk.tree_
    value = np.asarray(t.value, dtype=np.float64).reshape(t.node_count, -1)
    return TreeModel(name=name, classes=tuple(labels),
                     children_left=np.asarray(t.children_left, dtype=np.int64).copy(),
                     children_right=np.asarray(t.children_right, dtype=np.int64).copy(),
                     feature=np.asarray(t.feature, dtype=np.int64).copy(),
                     threshold=np.asarray(t.threshold, dtype=np.float64).copy(),
                     value=value, n_node_samples=np.asarray(t.n_node_samples,
                                                            dtype=np.int64).copy(),
                     impurity=np.asarray(t.impurity, dtype=np.float64).copy(),
                     feature_names=names)


def _classifier(Xf: np.ndarray, y: np.ndarray, w: np.ndarray | None, depth: int,
                seed: int) -> Any:
    from sklearn.tree import DecisionTreeClassifier

    return DecisionTreeClassifier(max_depth=depth,
                                  random_state=sklearn_seed(seed)).fit(Xf, y, sample_weight=w)


def _rooted_tree(name: str, Xf: np.ndarray, y: np.ndarray, w: np.ndarray | None, depth: int,
                 seed: int, labels: Sequence[str], names: tuple[str, ...],
                 root: tuple[int, float]) -> TreeModel:
    """A classification tree whose root splits on ``root``, each side grown greedily to
    ``depth - 1``; the arrays are laid out as scikit-learn's (root 0, then the left subtree,
    then the right one)."""
    f, t = int(root[0]), float(root[1])
    ww = np.ones(len(y)) if w is None else np.asarray(w, dtype=np.float64)
    present = np.unique(y)
    col = {int(c): i for i, c in enumerate(present)}
    go_left = Xf[:, f].astype(np.float64) <= t
    if go_left.all() or not go_left.any():
        sk = _classifier(Xf, y, w, depth, seed)
        return TreeModel.from_sklearn(name, sk, [labels[int(c)] for c in sk.classes_],
                                      feature_names=names)
    frac = np.bincount(np.searchsorted(present, y), weights=ww, minlength=len(present))
    frac = frac / frac.sum()
    arrays: dict[str, list[np.ndarray]] = {
        "children_left": [np.zeros(1, np.int64)], "children_right": [np.zeros(1, np.int64)],
        "feature": [np.array([f], np.int64)], "threshold": [np.array([t])],
        "value": [frac[None, :]], "n_node_samples": [np.array([len(y)], np.int64)],
        "impurity": [np.array([1.0 - float(np.sum(frac ** 2))])]}
    offset = 1
    for k, side in enumerate((go_left, ~go_left)):
        sk = _classifier(Xf[side], y[side], ww[side], depth - 1, seed).tree_
        value = np.zeros((sk.node_count, len(present)))
        value[:, [col[int(c)] for c in np.unique(y[side])]] = \
            np.asarray(sk.value, dtype=np.float64)[:, 0, :]
        (arrays["children_left"] if k == 0 else arrays["children_right"])[0][0] = offset
        for key in ("children_left", "children_right"):
            a = np.asarray(getattr(sk, key), dtype=np.int64)
            arrays[key].append(np.where(a >= 0, a + offset, a))
        arrays["feature"].append(np.asarray(sk.feature, dtype=np.int64))
        arrays["threshold"].append(np.asarray(sk.threshold, dtype=np.float64))
        arrays["value"].append(value)
        arrays["n_node_samples"].append(np.asarray(sk.n_node_samples, dtype=np.int64))
        arrays["impurity"].append(np.asarray(sk.impurity, dtype=np.float64))
        offset += sk.node_count
    return TreeModel(name=name, classes=tuple(labels[int(c)] for c in present),
                     feature_names=names,
                     **{key: np.concatenate(parts) for key, parts in arrays.items()})


def _choose_root(rows: _Rows, n_real: int, depth: int, seed: int,
                 n_candidates: int) -> tuple[int, float] | None:
    """The root of a classification tree (None: the greedy one): the greedy root or the best
    single split on one of ``n_candidates - 1`` other inputs, whichever makes the depth-``depth``
    tree most faithful on real fitting points it did not see (``ROOT_FOLDS`` groups of real
    points, each left out with the synthetic points drawn around it). The greedy choice of
    CART is a split's immediate purity; a different first question can leave two halves that
    the remaining depth separates better, and the real points are what fidelity is judged on.
    Ties keep the greedy root."""
    X, y, w = rows.X.astype(np.float32), rows.y, rows.w
    real_seeds = np.unique(rows.seed[:n_real])
    if n_candidates <= 1 or depth < 2 or len(real_seeds) < ROOT_FOLDS or \
            len(np.unique(y)) < 2:
        return None
    cands: list[tuple[int, float] | None] = [None]
    Xb = X.copy()
    for k in range(n_candidates):
        stump = _classifier(Xb, y, w, 1, seed).tree_
        if stump.feature[0] < 0:
            break
        f = int(stump.feature[0])
        if k:  # the first stump is the greedy root itself
            cands.append((f, float(stump.threshold[0])))
        Xb[:, f] = 0.0  # constant: never split again
    if len(cands) == 1:
        return None

    # the rows are already the trees' inputs, so any names of their width pass through
    names = tuple(f"x{i}" for i in range(X.shape[1]))
    labels = [str(c) for c in range(int(y.max()) + 1)]

    def predict(fit: np.ndarray, cand: tuple[int, float] | None, Xe: np.ndarray) -> np.ndarray:
        tree = _fit_tree("root", X[fit], y[fit], None, w[fit], depth, seed, labels, names,
                         root=cand)
        return np.array([int(c) for c in tree.classes])[tree.predict_index(Xe)]

    groups = np.array_split(np.random.default_rng(seed).permutation(real_seeds), ROOT_FOLDS)
    hits = np.zeros(len(cands))
    for g in groups:
        fit = ~np.isin(rows.seed, g)
        ev = np.isin(rows.seed[:n_real], g)
        Xe, ye = X[:n_real][ev], y[:n_real][ev]
        for i, cand in enumerate(cands):
            hits[i] += np.sum(predict(fit, cand, Xe) == ye)
    best = int(np.argmax(hits))  # the first maximum: the greedy root on a tie
    return cands[best]


def _soft_target(proba: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The probabilities a regression tree fits: the network's, except where its decision at
    the head is not the head's argmax (see :func:`network_heads`), where it is the decision."""
    p = np.asarray(proba, dtype=np.float64).copy()
    off = np.argmax(p, axis=1) != y
    if off.any():
        p[off] = 0.0
        p[np.nonzero(off)[0], y[off]] = 1.0
    return p


def _agree(tree: TreeModel, labels: Sequence[str], X: np.ndarray, y: np.ndarray) -> float:
    if len(y) == 0:
        return float("nan")
    want = np.asarray(labels, dtype=object)[y]
    return float(np.mean(tree.predict(X) == want))


@dataclass
class _Rows:
    """Fitting rows of one tree: real fitting rows first, then synthetic ones; ``soft`` = the
    probability targets of a regression tree (None: a classification tree on ``y``)."""

    X: np.ndarray
    y: np.ndarray
    w: np.ndarray
    seed: np.ndarray  # real row each was drawn around (itself for a real row)
    soft: np.ndarray | None = None


def _fit_one(name: str, rows: _Rows, labels: Sequence[str], val_seeds: np.ndarray,
             real_val: tuple[np.ndarray, np.ndarray], holdout: tuple[np.ndarray, np.ndarray],
             real_fit: tuple[np.ndarray, np.ndarray], max_depth: int, target: float,
             seed: int, routed: tuple[np.ndarray, np.ndarray] | None,
             n_synthetic: int, auto: bool = False,
             feature_names: Sequence[str] = TREE_FEATURES,
             root_candidates: int = 1) -> tuple[TreeModel, TreeReport]:
    top = max(max(TABLE_DEPTHS), max_depth)
    keep = ~np.isin(rows.seed, val_seeds)
    # a forced root applies to classification trees only (a soft tree stays greedy)
    root = _choose_root(rows, len(real_fit[1]), max_depth, seed, root_candidates) \
        if root_candidates > 1 and (rows.soft is None or auto) else None
    val_table: dict[int, float] = {}
    Xv, yv = real_val
    soft = rows.soft
    if len(yv) and keep.any() and len(np.unique(rows.y[keep])) >= 1:
        # auto: the soft (probability) tree only where it beats the hard one on validation
        kinds = [None, soft] if auto and soft is not None else [soft]
        best = -1.0
        for kind in kinds:
            sub_tree = _fit_tree(name, rows.X[keep], rows.y[keep],
                                 None if kind is None else kind[keep], rows.w[keep],
                                 max_depth, seed, labels, feature_names, root=root)
            if VALIDATION_POINTS == "pooled":
                Xv, yv = rows.X[~keep], rows.y[~keep]
            vt = {d: _agree(sub_tree.truncated(d), labels, Xv, yv)
                  for d in range(1, max_depth + 1)}
            if vt[max_depth] > best:
                best, val_table, soft = vt[max_depth], vt, kind
    elif auto:
        soft = None
    full_tree = _fit_tree(name, rows.X, rows.y, soft, rows.w, top, seed, labels, feature_names,
                          root=root)
    table = {d: _agree(full_tree.truncated(d), labels, *holdout) for d in TABLE_DEPTHS}
    reached = [d for d, v in val_table.items() if v >= target]
    # the smallest depth reaching the target and within DEPTH_TOLERANCE of the best validation
    # fidelity (a depth-1 tree at 0.93 is not kept when depth 2 gives 0.98); else the deepest
    # allowed (the most faithful on average: a small validation set is too noisy to prefer a
    # shallower tree)
    best = max(val_table.values()) if val_table else float("nan")
    good = [d for d in reached if val_table[d] >= best - DEPTH_TOLERANCE]
    depth = min(good) if good else max_depth
    # the real fitting rows (``real_fit``; first in ``rows``) counted per node for the
    # drawings; the rest of each node's points are synthetic (with the SILENT_ROWS experiment
    # the real silent states count among those)
    tree = full_tree.truncated(depth).with_real_counts(real_fit[0])
    if depth not in table:
        table[depth] = _agree(tree, labels, *holdout)
    if routed is not None:
        routed_fid, n_routed = _agree(tree, labels, *routed), int(len(routed[1]))
    else:
        routed_fid, n_routed = float("nan"), 0
    rep = TreeReport(name=name, classes=tree.classes, depth=tree.depth,
                     n_leaves=int(np.sum(tree.feature < 0)), fidelity=table[depth],
                     train_fidelity=_agree(tree, labels, *real_fit),
                     routed_fidelity=routed_fid, n_train=int(len(real_fit[1])),
                     n_holdout=int(len(holdout[1])), n_routed=n_routed, depth_table=table,
                     n_synthetic=n_synthetic, validation_table=val_table, target=target,
                     reached=bool(reached))
    return tree, rep


def _check_args(max_depth: int, holdout: float, behaviour_rows: str, target: float) -> None:
    if not isinstance(max_depth, int) or not 1 <= max_depth <= 30:
        raise ConfigError(f"--max-depth must be an integer between 1 and 30, got {max_depth!r}")
    if not 0.05 <= holdout <= 0.5:
        raise ConfigError(f"holdout fraction must be between 0.05 and 0.5, got {holdout}")
    if behaviour_rows not in ("speak", "all"):
        raise ConfigError(f"behaviour_rows must be 'speak' or 'all', got {behaviour_rows!r}")
    if not 0.0 < target <= 1.0:
        raise ConfigError(f"--target must be a fidelity in (0, 1], got {target}")


@dataclass
class _Pool:
    """Synthetic points drawn once around every real row and labelled by the network once:
    the real row each was drawn around, the trees' inputs, and the labels (the head targets
    for the behaviour trees, p(speak) for the gate)."""

    seed: np.ndarray
    inputs: np.ndarray
    targets: dict[str, HeadTarget] = field(default_factory=dict)
    p_speak: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass
class _Prep:
    """What every fit of one :func:`fit_surrogates` call shares: the real rows, the network's
    decisions on them, and the settings."""

    X: np.ndarray
    bundle: Any
    hierarchy: Hierarchy
    behaviour: np.ndarray      # (n,) bool: the behaviour trees' rows
    b_idx: np.ndarray          # their indices
    joint: np.ndarray          # network's joint class per behaviour row (hierarchy order)
    gate: bool
    pg_real: np.ndarray
    yg_real: np.ndarray
    real_targets: dict[str, HeadTarget]   # the network at each head, per behaviour row
    Xi_real: np.ndarray        # the trees' inputs of the behaviour rows
    Xg_real: np.ndarray        # the trees' inputs of every row (the gate's)
    names: tuple[str, ...]
    max_depth: int
    target: float
    seed: int
    behaviour_rows: str
    n_synthetic: int
    n_gate_synthetic: int
    soft: bool
    soft_auto: bool
    weighting: str
    root_candidates: int
    pool_b: _Pool | None = None   # the behaviour trees' synthetic points (fit_surrogates)
    pool_g: _Pool | None = None   # the gate tree's


def _pool_size(n_per_fit: int, seeds: np.ndarray,
               fitting: Sequence[np.ndarray]) -> int:
    """How many points to draw around all of ``seeds`` once so that each fit, which may use
    only those drawn around its own fitting seeds (``fitting``), still has ``n_per_fit``
    (10 % spare: how many land around a given set of seeds varies a little)."""
    fewest = min(int(np.isin(seeds, f).sum()) for f in fitting)
    return int(np.ceil(1.1 * n_per_fit * len(seeds) / max(1, fewest)))


def _pick(seed_of: np.ndarray, fitting: np.ndarray, cap: int,
          rng: np.random.Generator) -> np.ndarray:
    """Rows of a synthetic pool drawn around the real rows ``fitting`` (bool per real row),
    at most ``cap`` of them (a random subset, kept in pool order)."""
    rows = np.nonzero(fitting[seed_of])[0]
    if len(rows) > cap:
        rows = np.sort(rng.choice(rows, size=cap, replace=False))
    return rows


def _subset(targets: dict[str, HeadTarget], rows: np.ndarray) -> dict[str, HeadTarget]:
    return {h: HeadTarget(t.y[rows], t.labels, t.proba[rows], t.mass[rows])
            for h, t in targets.items()}


@dataclass
class _Part:
    """One fit: its trees, their reports, and its held-out rows with the agreement of each
    tree (and of following the head trees) on them."""

    trees: dict[str, TreeModel]
    reports: dict[str, TreeReport]
    n_synthetic: int
    ho_behaviour: np.ndarray   # held-out behaviour rows (raw)
    ho_gate: np.ndarray        # held-out gate rows (raw)
    joint_hits: int
    joint_n: int


@dataclass
class _Draws:
    """The random choices of one fit, made before any fit runs (in the order of the fits), so
    fits running side by side in threads give the trees a serial run gives."""

    val: np.ndarray                    # the validation part of the fitting rows
    pick_b: np.ndarray | None = None   # its rows of the behaviour pool
    pick_g: np.ndarray | None = None   # its rows of the gate pool


def _draws(c: _Prep, tr: np.ndarray, rng: np.random.Generator) -> _Draws:
    tr_set = np.zeros(len(c.X), dtype=bool)
    tr_set[tr] = True
    d = _Draws(val=rng.permutation(tr)[: max(1, int(round(VALIDATION * len(tr))))])
    if c.pool_b is not None:
        d.pick_b = _pick(c.pool_b.seed, tr_set, c.n_synthetic, rng)
    if c.gate and c.pool_g is not None:
        d.pick_g = _pick(c.pool_g.seed, tr_set, c.n_gate_synthetic, rng)
    return d


def _fit_part(c: _Prep, tr: np.ndarray, ho: np.ndarray, draws: _Draws, tick: Any) -> _Part:
    """Trees fitted on the real rows ``tr`` (and synthetic points drawn around them only),
    judged on the real rows ``ho``."""
    X, h, names = c.X, c.hierarchy, c.names
    n = len(X)
    tr_set = np.zeros(n, dtype=bool)
    tr_set[tr] = True
    val = draws.val
    val_mask = np.zeros(n, dtype=bool)
    val_mask[val] = True
    trees: dict[str, TreeModel] = {}
    reports: dict[str, TreeReport] = {}
    total_syn = 0

    # -- behaviour heads ------------------------------------------------------------------
    b_idx = c.b_idx
    b_tr = b_idx[tr_set[b_idx]]
    # the synthetic points drawn around this part's fitting rows (never a held-out one)
    if c.pool_b is not None and draws.pick_b is not None:
        seeds_s, Xi_s = c.pool_b.seed[draws.pick_b], c.pool_b.inputs[draws.pick_b]
        syn_targets: dict[str, HeadTarget] | None = _subset(c.pool_b.targets, draws.pick_b)
    else:
        seeds_s, Xi_s = np.zeros(0, dtype=np.int64), np.zeros((0, c.Xi_real.shape[1]))
        syn_targets = None
    total_syn += len(seeds_s)
    if SILENT_ROWS and c.behaviour_rows == "speak":
        # the fitting part's real states where the robot stays silent, labelled by the
        # network like the synthetic points (never a held-out one)
        silent = tr[~c.behaviour[tr]]
        seeds_s = np.concatenate([seeds_s, silent])
        syn_targets = _with_rows(syn_targets, network_heads(c.bundle, X[silent])) \
            if syn_targets is not None else network_heads(c.bundle, X[silent])
        Xi_s = np.concatenate([Xi_s, c.Xg_real[silent]])
    # the real rows' network decisions and tree inputs are the same in every fit, and so are
    # the synthetic ones' (labelled once): a fit only picks its rows
    targets = _with_rows(c.real_targets, syn_targets if len(seeds_s) else None)
    Xi = np.concatenate([c.Xi_real, Xi_s]) if len(seeds_s) else c.Xi_real
    pos = {int(r): i for i, r in enumerate(b_idx)}  # real row -> its row of Xi
    fit_rows = np.array([pos[int(r)] for r in b_tr], dtype=np.int64)
    ho_rows = np.array([pos[int(r)] for r in b_idx if not tr_set[r]], dtype=np.int64)
    val_rows = np.array([pos[int(r)] for r in b_tr if val_mask[r]], dtype=np.int64)
    syn_rows = np.arange(len(b_idx), len(b_idx) + len(seeds_s))
    rows_idx = np.concatenate([fit_rows, syn_rows])
    w = np.concatenate([np.full(len(fit_rows), REAL_WEIGHT), np.ones(len(syn_rows))])
    seed_of = np.concatenate([b_tr, seeds_s])
    joint_ho = c.joint[ho_rows]
    through = {head: np.zeros(len(ho_rows), dtype=bool) for head in h.internal_nodes}
    for ci, cname in enumerate(h.classes):
        m = joint_ho == ci
        for head, _ in h.decisions(cname):
            through[head] |= m
    for head in h.internal_nodes:
        tg = targets[head]
        y, labels = tg.y, tg.labels
        wh = w * _MASS_FLOOR + w * (1 - _MASS_FLOOR) * tg.mass[rows_idx] \
            if c.weighting == "mass" else w
        rows = _Rows(Xi[rows_idx], y[rows_idx], wh, seed_of,
                     _soft_target(tg.proba, y)[rows_idx] if c.soft else None)
        trees[head], reports[head] = _fit_one(
            head, rows, labels, val, (Xi[val_rows], y[val_rows]),
            (Xi[ho_rows], y[ho_rows]), (Xi[fit_rows], y[fit_rows]), c.max_depth, c.target,
            c.seed, (Xi[ho_rows][through[head]], y[ho_rows][through[head]]), len(syn_rows),
            auto=c.soft_auto, feature_names=names, root_candidates=c.root_candidates)
        tick()

    # -- the gate -------------------------------------------------------------------------
    if c.gate:
        if c.pool_g is not None and draws.pick_g is not None:
            gpick = draws.pick_g
            g_seed, pg_syn, gXi = (c.pool_g.seed[gpick], c.pool_g.p_speak[gpick],
                                   c.pool_g.inputs[gpick])
        else:
            g_seed, pg_syn = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
            gXi = np.zeros((0, c.Xg_real.shape[1]))
        total_syn += len(g_seed)
        pg = np.concatenate([c.pg_real[tr], pg_syn])
        thr = _access.gate_threshold(c.bundle)
        # soft: the regression on p(speak) with a constant threshold column, so a leaf says
        # SPEAK exactly when its mean p(speak) reaches the gate's threshold
        Xg = c.Xg_real
        rows = _Rows(np.concatenate([Xg[tr], gXi]),
                     (pg >= thr).astype(np.int64),
                     np.concatenate([np.full(len(tr), REAL_WEIGHT), np.ones(len(g_seed))]),
                     np.concatenate([tr, g_seed]),
                     np.stack([np.full(len(pg), thr), pg], axis=1) if c.soft else None)
        yg = c.yg_real
        trees[GATE], reports[GATE] = _fit_one(
            GATE, rows, GATE_CLASSES, val, (Xg[val], yg[val]), (Xg[ho], yg[ho]),
            (Xg[tr], yg[tr]), c.max_depth, c.target, c.seed, None, len(g_seed),
            auto=c.soft_auto, feature_names=names, root_candidates=c.root_candidates)
        trees = {GATE: trees.pop(GATE), **trees}
        reports = {GATE: reports.pop(GATE), **reports}
    tick()
    ho_b = X[b_idx[ho_rows]]  # the held-out behaviour rows, raw
    part = _Part(trees=trees, reports=reports, n_synthetic=total_syn,
                 ho_behaviour=ho_b, ho_gate=X[ho], joint_hits=0, joint_n=len(ho_rows))
    if len(ho_rows):
        tmp = SurrogateSet(hierarchy=h, trees=trees, reports=reports, max_depth=c.max_depth,
                           seed=c.seed, holdout=0.0, behaviour_rows=c.behaviour_rows,
                           joint_fidelity=float("nan"), n_points=n)
        part.joint_hits = int(np.sum(tmp.follow(ho_b) == joint_ho))
    return part


def _with_rows(real: dict[str, HeadTarget], more: dict[str, HeadTarget] | None
               ) -> dict[str, HeadTarget]:
    """Head targets of the real rows followed by those of more rows (every field is
    per row)."""
    if more is None:
        return real
    return {h: HeadTarget(np.concatenate([t.y, more[h].y]), t.labels,
                          np.concatenate([t.proba, more[h].proba]),
                          np.concatenate([t.mass, more[h].mass])) for h, t in real.items()}


def _pooled(final: TreeReport, parts: Sequence[TreeReport]) -> TreeReport:
    """The report of a tree refitted on every real row, with the held-out figures of the
    cross-fitted trees pooled over their folds (each real row judged once, by trees that
    never saw it or anything drawn around it)."""

    def pool(value: Any, count: Any) -> tuple[float, int]:
        vals = [(float(value(p)), int(count(p))) for p in parts]
        vals = [(v, k) for v, k in vals if k > 0 and np.isfinite(v)]
        total = sum(k for _, k in vals)
        return (sum(v * k for v, k in vals) / total if total else float("nan")), total

    fid, n_ho = pool(lambda p: p.fidelity, lambda p: p.n_holdout)
    routed, n_routed = pool(lambda p: p.routed_fidelity, lambda p: p.n_routed)
    table = {d: pool(lambda p, d=d: p.depth_table.get(d, float("nan")),
                     lambda p: p.n_holdout)[0] for d in TABLE_DEPTHS}
    return TreeReport(name=final.name, classes=final.classes, depth=final.depth,
                      n_leaves=final.n_leaves, fidelity=fid,
                      train_fidelity=final.train_fidelity, routed_fidelity=routed,
                      n_train=final.n_train, n_holdout=n_ho, n_routed=n_routed,
                      depth_table=table, n_synthetic=final.n_synthetic,
                      validation_table=final.validation_table, target=final.target,
                      reached=final.reached,
                      fold_fidelity=tuple(p.fidelity for p in parts),
                      fold_n_holdout=tuple(p.n_holdout for p in parts))


def _folds(strata: np.ndarray, k: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Seeded stratified k-fold (fit, held-out) indices; strata too rare to spread over the
    folds are pooled."""
    import warnings

    from sklearn.model_selection import KFold, StratifiedKFold

    idx = np.arange(len(strata))
    s = np.asarray(strata).copy()
    values, counts = np.unique(s, return_counts=True)
    s[np.isin(s, values[counts < k])] = -99
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            folds = list(StratifiedKFold(k, shuffle=True,
                                         random_state=sklearn_seed(seed)).split(idx, s))
        except ValueError:
            folds = list(KFold(k, shuffle=True, random_state=sklearn_seed(seed)).split(idx))
    return [(np.sort(a), np.sort(b)) for a, b in folds]


def fit_surrogates(X_raw: np.ndarray, bundle: Any, *, speak: np.ndarray | None = None,
                   synthesizer: Any | None = None, max_depth: int = DEFAULT_MAX_DEPTH,
                   target: float = DEFAULT_TARGET, seed: int = 0, holdout: float = 0.25,
                   cross_fit: bool | None = None,
                   behaviour_rows: str = "speak", n_synthetic: int = DEFAULT_SYNTHETIC,
                   n_gate_synthetic: int = DEFAULT_GATE_SYNTHETIC,
                   soft: bool | str | None = None,
                   weighting: str | None = None, participation: bool | None = None,
                   root_candidates: int | None = None, workers: int = 1,
                   progress: ProgressCallback | None = None) -> SurrogateSet:
    """Fit the surrogate trees of ``bundle`` (its behaviour model and, when it has one, its
    gate) on raw decision points ``X_raw``.

    ``cross_fit`` (default :data:`CROSS_FIT`): the real points are split into
    ``round(1 / holdout)`` stratified folds; for each fold the trees are fitted without it
    (and without anything drawn around it) and judged on it, so every real point measures
    fidelity once, and the reported fidelities pool the folds. The trees kept are then
    fitted on every real point by the same rule. Off: one split, ``holdout`` of the real
    points held out, and the trees kept are the ones measured. Why: with a few hundred
    decisions one held-out quarter is ~70 points, and a head's fidelity moves by +-0.04 from
    one split to the next.

    ``participation`` (default :data:`PARTICIPATION`): the trees also split the participation
    summaries of each raw row (:mod:`hibridge.explain.inputs`); off, the 158 raw features
    only (the version-2 trees).

    ``soft`` fits regression trees on the network's probabilities instead of classification
    trees on its decisions (``"auto"``: per tree, whichever is more faithful on the
    validation points; default :data:`SOFT`); ``weighting="mass"`` weights each row of a
    head's tree by the network's probability of reaching that head (default
    :data:`WEIGHTING`).

    ``root_candidates`` (default :data:`ROOT_CANDIDATES`): the number of root splits each
    classification tree chooses among by inner cross-validation on the real fitting points
    (:func:`_choose_root`); 1 = greedy CART.

    ``workers``: threads running the fits (the folds and the kept trees) side by side; the
    trees are the same whatever the number.

    ``speak`` (0/1 per row, whether the robot spoke next) selects the behaviour rows when
    ``behaviour_rows="speak"``; without it every row is used. ``synthesizer(seeds, n, rng)``
    returns :class:`~hibridge.explain.distill.Synthetic` points drawn around the real rows
    ``seeds`` (without one, the trees are fitted on the real rows only). It is called once for
    the behaviour trees and once for the gate, around every real row, with enough points that
    each fit gets ``n_synthetic`` (``n_gate_synthetic``) of those drawn around its own fitting
    rows; the network labels the pool once, which is most of the cost of a Bayesian bundle.
    """
    import time

    t0 = time.perf_counter()
    _check_args(max_depth, holdout, behaviour_rows, target)
    soft = SOFT if soft is None else soft
    soft_auto = soft == "auto"
    if soft not in (True, False, "auto"):
        raise ConfigError(f"soft must be True, False or 'auto', got {soft!r}")
    weighting = WEIGHTING if weighting is None else weighting
    if weighting not in ("none", "mass"):
        raise ConfigError(f"weighting must be 'none' or 'mass', got {weighting!r}")
    participation = PARTICIPATION if participation is None else bool(participation)
    cross_fit = CROSS_FIT if cross_fit is None else bool(cross_fit)
    root_candidates = ROOT_CANDIDATES if root_candidates is None else int(root_candidates)
    if root_candidates < 1:
        raise ConfigError(f"root_candidates must be at least 1, got {root_candidates}")
    if int(workers) < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    workers = int(workers)
    X = np.asarray(X_raw, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise DataError(f"expected raw features of shape (n, {N_FEATURES}), got {X.shape}")
    n = len(X)
    behaviour = np.ones(n, dtype=bool)
    if behaviour_rows == "speak" and speak is not None:
        behaviour = np.asarray(speak).astype(bool)
    b_idx = np.nonzero(behaviour)[0]
    if len(b_idx) < 8:
        raise DataError(f"only {len(b_idx)} decision points to fit surrogates on (need at "
                        "least 8); use more conversations")
    h: Hierarchy = _access.hierarchy(bundle)
    gate = _access.has_gate(bundle)
    joint = np.argmax(_access.in_hierarchy_order(
        bundle, _access.joint_probabilities(bundle, X[b_idx])), axis=1)
    pg_real = _access.gate_probabilities(bundle, X) if gate else np.zeros(n)
    yg_real = ((pg_real >= _access.gate_threshold(bundle)).astype(np.int64) if gate
               else np.zeros(n, dtype=np.int64))
    names = tuple(TREE_FEATURES if participation else FEATURE_NAMES)
    Xg_real = tree_inputs(X, names)
    prep = _Prep(X=X, bundle=bundle, hierarchy=h, behaviour=behaviour, b_idx=b_idx,
                 joint=joint, gate=gate, pg_real=pg_real, yg_real=yg_real,
                 real_targets=network_heads(bundle, X[b_idx]), Xi_real=Xg_real[b_idx],
                 Xg_real=Xg_real, names=names,
                 max_depth=max_depth, target=target, seed=seed,
                 behaviour_rows=behaviour_rows, n_synthetic=n_synthetic,
                 n_gate_synthetic=n_gate_synthetic, soft=bool(soft), soft_auto=soft_auto,
                 weighting=weighting, root_candidates=root_candidates)
    # the real points' strata: behaviour rows by the network's joint class (numbered by
    # name, so the folds do not depend on the order of a hierarchy's children), the others
    # by the gate's decision
    by_name = np.argsort(np.argsort(np.asarray(h.classes, dtype=object)))
    strata = np.full(n, -1, dtype=np.int64)
    strata[b_idx] = by_name[joint] if cross_fit else joint
    strata[~behaviour] = -2 - yg_real[~behaviour]
    k = max(2, int(round(1.0 / holdout))) if cross_fit else 1
    splits = _folds(strata, k, seed) if cross_fit else [_split(strata, holdout, seed)]
    n_fits = len(splits) + int(cross_fit)
    # the pool draws (behaviour, gate), then per fit: each head, gate + end
    n_jobs = 2 + n_fits * (1 + len(h.internal_nodes))
    done = 0

    lock = threading.Lock()

    def tick(what: str = "fitting surrogates") -> None:
        nonlocal done
        with lock:  # fits may run in threads
            done += 1
            if progress is not None:
                progress(what, done, n_jobs)

    rng = np.random.default_rng(seed)
    # every fit's synthetic points come from one pool, drawn around all real rows and labelled
    # by the network once (the network is what costs: a Bayesian net's thousands of
    # predictive passes); a fit takes up to n of those drawn around its own fitting rows only,
    # so a fold's trees still never see anything drawn around the fold
    fitting = [tr for tr, _ in splits] + ([np.arange(n)] if cross_fit else [])
    if progress is not None:  # the labelling can take a while (a Bayesian net): say so first
        progress("labelling synthetic points", 0, n_jobs)
    if synthesizer is not None and n_synthetic > 0:
        syn = synthesizer(b_idx, _pool_size(n_synthetic, b_idx, fitting), rng)
        if len(syn):
            prep.pool_b = _Pool(syn.seed, tree_inputs(syn.X, names),
                                targets=network_heads(bundle, syn.X))
    tick("labelling synthetic points")
    if synthesizer is not None and n_gate_synthetic > 0 and gate:
        syn = synthesizer(np.arange(n), _pool_size(n_gate_synthetic, np.arange(n), fitting),
                          rng)
        if len(syn):
            prep.pool_g = _Pool(syn.seed, tree_inputs(syn.X, names),
                                p_speak=_access.gate_probabilities(bundle, syn.X))
    tick("labelling synthetic points")
    jobs = list(splits)
    if cross_fit:
        jobs.append((np.arange(n), np.zeros(0, dtype=np.int64)))
    draws = [_draws(prep, tr, rng) for tr, _ in jobs]
    if workers > 1 and len(jobs) > 1:
        # scikit-learn grows a tree without the GIL, so the fits share the cores in threads
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=min(workers, len(jobs))) as threads:
            fitted = list(threads.map(lambda j: _fit_part(prep, *jobs[j], draws[j], tick),
                                    range(len(jobs))))
    else:
        fitted = [_fit_part(prep, tr, ho, d, tick) for (tr, ho), d in zip(jobs, draws,
                                                                            strict=True)]
    parts = fitted[:len(splits)]
    if cross_fit:
        final = fitted[-1]
        reports = {name: _pooled(rep, [p.reports[name] for p in parts])
                   for name, rep in final.reports.items()}
        trees, total_syn = final.trees, final.n_synthetic
    else:
        final = parts[0]
        trees, reports, total_syn = final.trees, final.reports, final.n_synthetic
    joint_n = sum(p.joint_n for p in parts)
    out = SurrogateSet(hierarchy=h, trees=trees, reports=reports, max_depth=max_depth,
                       seed=seed, holdout=holdout, behaviour_rows=behaviour_rows,
                       joint_fidelity=(sum(p.joint_hits for p in parts) / joint_n
                                       if joint_n else float("nan")),
                       n_points=n, target=target, n_synthetic=total_syn,
                       folds=k if cross_fit else 1)
    out.holdout_points = {"behaviour": np.concatenate([p.ho_behaviour for p in parts]),
                          "gate": np.concatenate([p.ho_gate for p in parts])}
    out.fit_seconds = round(time.perf_counter() - t0, 2)
    return out


# --------------------------------------------------------------------------------------
# Bundles
# --------------------------------------------------------------------------------------


def bundle_fingerprint(bundle_dir: str | os.PathLike[str]) -> str | None:
    """Identity of the bundle the surrogates belong to (detects a retrained bundle): the
    SHA-256 of its ``bundle.json`` (which checksums every model file), else of all its files
    outside ``surrogates/``."""
    root = Path(bundle_dir)
    manifest = root / "bundle.json"
    if manifest.is_file():
        return hashlib.sha256(manifest.read_bytes()).hexdigest()
    files = sorted(p for p in root.rglob("*") if p.is_file()
                   and SURROGATE_DIR not in p.relative_to(root).parts[:1]
                   and not p.name.startswith("."))
    if not files:
        return None
    hsh = hashlib.sha256()
    for p in files:
        hsh.update(str(p.relative_to(root)).encode())
        hsh.update(hashlib.sha256(p.read_bytes()).digest())
    return hsh.hexdigest()


def dataset_synthesizer(dataset: Any, hierarchy: Hierarchy | None = None) -> tuple[Any, Any]:
    """(decision points, synthesizer) of a dataset, for :func:`fit_surrogates`; for a
    hierarchical ``hierarchy`` the synthesizer plays more and longer continuations
    (:data:`hibridge.explain.distill.HIER_CONTINUATIONS`)."""
    from hibridge.explain import distill
    from hibridge.features import decision_points

    convs = list(dataset)
    dp = decision_points(convs)
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in convs])[:-1]]).astype(np.int64)
    deep = hierarchy is not None and len(hierarchy.internal_nodes) > 1
    cont = distill.HIER_CONTINUATIONS if deep else None
    turns = distill.HIER_CONTINUATION_TURNS if deep else None

    def synth(seeds: np.ndarray, n: int, rng: np.random.Generator) -> Synthetic:
        return synthesize(convs, offsets, seeds, n_target=n, rng=rng, continuations=cont,
                          continuation_turns=turns)

    return dp, synth


def fit_bundle_surrogates(bundle: Any, dataset: Any, *, max_depth: int = DEFAULT_MAX_DEPTH,
                          target: float = DEFAULT_TARGET, seed: int = 0,
                          holdout: float = 0.25, cross_fit: bool | None = None,
                          behaviour_rows: str = "speak",
                          n_synthetic: int = DEFAULT_SYNTHETIC,
                          n_gate_synthetic: int = DEFAULT_GATE_SYNTHETIC,
                          soft: bool | str | None = None, weighting: str | None = None,
                          participation: bool | None = None,
                          root_candidates: int | None = None, workers: int = 1,
                          progress: ProgressCallback | None = None) -> SurrogateSet:
    """Surrogates of a loaded bundle on a dataset, by distillation (module docstring)."""
    _check_args(max_depth, holdout, behaviour_rows, target)
    dp, synth = dataset_synthesizer(dataset, _access.hierarchy(bundle))
    if len(dp) == 0:
        raise DataError("the dataset has no decision points")
    out = fit_surrogates(dp.X, bundle, speak=dp.speak, synthesizer=synth, max_depth=max_depth,
                         target=target, seed=seed, holdout=holdout, cross_fit=cross_fit,
                         behaviour_rows=behaviour_rows, n_synthetic=n_synthetic,
                         n_gate_synthetic=n_gate_synthetic, soft=soft, weighting=weighting,
                         participation=participation, root_candidates=root_candidates,
                         workers=workers, progress=progress)
    directory = getattr(bundle, "directory", None)
    if directory is not None:
        out.bundle_fingerprint = bundle_fingerprint(directory)
    return out


def load_surrogates(bundle_dir: str | os.PathLike[str],
                    hierarchy: Hierarchy | None = None) -> SurrogateSet:
    """Read ``bundle_dir/surrogates/``; checks format, hash, features, hierarchy and that every
    tree is a tree (valid child links, no loops)."""
    from safetensors import SafetensorError
    from safetensors.numpy import load as st_load

    folder = Path(bundle_dir) / SURROGATE_DIR
    man_path = folder / MANIFEST
    if not man_path.is_file():
        raise BundleError(f"{Path(bundle_dir)}: the bundle has no surrogate trees; run "
                          f"`hibridge surrogates {bundle_dir} DATA` first")
    try:
        man = json.loads(man_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BundleError(f"{man_path}: unreadable surrogate manifest ({e}); run hibridge "
                          "surrogates again") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise BundleError(f"{man_path}: not a hibridge surrogate manifest")
    if MANIFEST_SHA in man:  # (a manifest of an older hibridge has none)
        from hibridge.models.persistence import sha256_json

        if sha256_json({k: v for k, v in man.items() if k != MANIFEST_SHA}) != man[MANIFEST_SHA]:
            raise BundleError(f"{man_path}: checksum mismatch (file damaged or edited); run "
                              f"`hibridge surrogates {bundle_dir} DATA` again")
    if man.get("version") == 1:
        raise BundleError(f"{man_path}: these surrogates were fitted by an older hibridge on "
                          f"standardised features; run `hibridge surrogates {bundle_dir} DATA` "
                          "again")
    version = man.get("version")
    if version not in _FEATURES_SHA:
        raise BundleError(f"{man_path}: unsupported surrogate format version "
                          f"{version!r} (this hibridge reads {sorted(_FEATURE_LISTS)})")
    feature_names = _FEATURE_LISTS[version]
    if man.get("feature_names_sha256") != _FEATURES_SHA[version]:
        raise BundleError(f"{man_path}: the surrogates were fitted on different features; run "
                          "hibridge surrogates again")
    tpath = folder / str(man.get("tensors", TENSORS))
    try:
        data = tpath.read_bytes()
    except FileNotFoundError:
        raise BundleError(f"{tpath}: the surrogate trees file is missing (the manifest "
                          f"{man_path.name} names it); run `hibridge surrogates {bundle_dir} "
                          f"DATA` again") from None
    except OSError as e:
        raise BundleError(f"{tpath}: cannot read the surrogate trees ({e.strerror or e}); "
                          f"check the file's permissions, or run `hibridge surrogates "
                          f"{bundle_dir} DATA` again") from None
    if _sha256(data) != man.get("tensors_sha256"):
        raise BundleError(f"{tpath}: checksum mismatch (file damaged or edited); run hibridge "
                          "surrogates again")
    try:
        arrays = st_load(data)
        h = Hierarchy.from_dict(man["hierarchy"])
        if hierarchy is not None and h != hierarchy:
            raise BundleError(f"{man_path}: the surrogates were fitted for hierarchy "
                              f"{h.name!r}, but the bundle's model uses {hierarchy.name!r}; run "
                              "hibridge surrogates again")
        trees: dict[str, TreeModel] = {}
        reports: dict[str, TreeReport] = {}
        for i, rd in enumerate(man["trees"]):
            rep = TreeReport.from_dict(rd)
            prefix = f"tree{i}."
            arr = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
            trees[rep.name] = TreeModel.from_arrays(rep.name, rep.classes, arr, feature_names)
            reports[rep.name] = rep
        missing = [n for n in h.internal_nodes if n not in trees]
        if missing:
            raise BundleError(f"{man_path}: no surrogate for heads {missing}")
        for head in h.internal_nodes:
            labels = {h.nodes[c].label for c in h.nodes[head].children}
            extra = set(trees[head].classes) - labels
            if extra:
                raise BundleError(f"{man_path}: surrogate {head!r} predicts {sorted(extra)}, "
                                  f"which are not children of that head")
        return SurrogateSet(hierarchy=h, trees=trees, reports=reports,
                            max_depth=int(man["max_depth"]), seed=int(man["seed"]),
                            holdout=float(man["holdout"]),
                            behaviour_rows=str(man["behaviour_rows"]),
                            joint_fidelity=_flt(man.get("joint_fidelity")),
                            n_points=int(man["n_points"]),
                            bundle_fingerprint=man.get("bundle_fingerprint"),
                            target=float(man.get("target", DEFAULT_TARGET)),
                            n_synthetic=int(man.get("n_synthetic", 0)),
                            fit_seconds=man.get("fit_seconds"),
                            folds=int(man.get("folds", 1)))
    except (KeyError, TypeError, ValueError, SafetensorError) as e:
        raise BundleError(f"{man_path}: damaged surrogate description ({e}); run hibridge "
                          "surrogates again") from None


def check_fresh(surrogates: SurrogateSet, bundle_dir: str | os.PathLike[str]) -> bool:
    """Whether the surrogates were fitted for the bundle as it is now (not retrained since)."""
    if surrogates.bundle_fingerprint is None:
        return True
    return surrogates.bundle_fingerprint == bundle_fingerprint(bundle_dir)


def depth_table(surrogates: SurrogateSet) -> list[tuple[int, dict[str, float]]]:
    """Rows ``(depth, {tree name: held-out fidelity})`` for every depth of the curve (each tree
    cut at depths 1..) and every stored depth: a tree stored at a depth the curve has no
    point for (one leaf: depth 0) has its held-out fidelity there, the others NaN."""
    reports = surrogates.reports
    depths = sorted({d for r in reports.values() for d in (*r.depth_table, r.depth)})

    def at(r: TreeReport, d: int) -> float:
        v = r.depth_table.get(d, float("nan"))
        return r.fidelity if d == r.depth and not np.isfinite(v) else v

    return [(d, {n: at(r, d) for n, r in reports.items()}) for d in depths]
