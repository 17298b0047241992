"""Decision-tree surrogates of a behaviour model and its speak gate (paper Sec. 4.4).

A network gives no feature-level reasons, so we fit scikit-learn decision trees on the 158
standardised features to the *network's own predictions*: one tree for a flat model (target =
its argmax joint class), one per head of a hierarchical model (target = that head's argmax
child; tree named by the head id: ``SPEAK``, ``ALL``, ``INDIVIDUAL/RESPONSIVE`` ...), and one for
the speak gate (``GATE``; target = the gate's decision at its threshold).

Fidelity is the tree's agreement with the network on *held-out* decision points (a seeded,
stratified 75/25 split of the given data; the stored tree is the one fitted on the 75 %, so the
reported number describes it honestly). A depth-vs-fidelity table (depths 1..8 and the chosen
depth) shows what a deeper, less readable tree would buy.

Which rows: behaviour heads are fitted on the decision points where the robot speaks next (the
distribution the behaviour model was trained on and whose behaviour we explain; pass
``behaviour_rows="all"`` to use every point); the gate tree on every decision point.

Storage (``BUNDLE/surrogates/``, no pickle): ``trees.safetensors`` holds every tree's arrays
(``tree_`` children, feature, threshold, value, n_node_samples, impurity), ``manifest.json`` the
names, classes, fidelities, depth table and the SHA-256 of the tensor file, and one PNG drawing per
tree. Trees load back into :class:`~hibridge.explain.paths.TreeModel`, which predicts and gives
decision paths identically to scikit-learn.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_directory, atomic_write_bytes, atomic_write_text
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.explain.paths import GATE, TreeModel
from hibridge.features import FEATURE_NAMES, N_FEATURES
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import GATE_CLASSES, Hierarchy

SURROGATE_DIR = "surrogates"
MANIFEST = "manifest.json"
TENSORS = "trees.safetensors"
FORMAT = "hibridge-surrogates"
VERSION = 1
#: Depths of the depth-vs-fidelity table (plus the chosen ``max_depth``).
TABLE_DEPTHS: tuple[int, ...] = tuple(range(1, 9))
#: Smallest leaf (scikit-learn's default; 5 and 10 measured no better held-out fidelity on
#: simulated mall data, so depth alone controls readability, as in the paper).
MIN_SAMPLES_LEAF = 1
#: Class names of the gate surrogate.
_FEATURES_SHA = hashlib.sha256("\n".join(FEATURE_NAMES).encode()).hexdigest()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------------------
# Targets from the network
# --------------------------------------------------------------------------------------


def head_targets(model: Any, X: np.ndarray) -> dict[str, tuple[np.ndarray, tuple[str, ...]]]:
    """For each head of ``model``: (argmax child index per row, child labels).

    A flat model's single head is the root over the joint classes (target = argmax class)."""
    h: Hierarchy = model.hierarchy
    heads = model.head_proba(X)
    out: dict[str, tuple[np.ndarray, tuple[str, ...]]] = {}
    for head in h.internal_nodes:
        if head not in heads:
            raise ConfigError(f"model {getattr(model, 'name', '?')!r} gives no probabilities for "
                              f"head {head!r}")
        p = np.asarray(heads[head], dtype=np.float64)
        labels = tuple(h.nodes[c].label for c in h.nodes[head].children)
        if p.shape != (len(X), len(labels)):
            raise ConfigError(f"head {head!r}: probabilities of shape {p.shape}, expected "
                              f"{(len(X), len(labels))}")
        out[head] = (np.argmax(p, axis=1), labels)
    return out


# --------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------


@dataclass
class TreeReport:
    """Fidelity of one surrogate tree.

    ``fidelity`` = agreement with the network on held-out rows; ``train_fidelity`` on the rows
    it was fitted on; ``routed_fidelity`` on held-out rows whose predicted hierarchy path passes
    through this head (the rows where its path is shown; NaN when there are none or for the
    gate)."""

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

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "classes": list(self.classes), "depth": self.depth,
                "n_leaves": self.n_leaves, "fidelity": _num(self.fidelity),
                "train_fidelity": _num(self.train_fidelity),
                "routed_fidelity": _num(self.routed_fidelity), "n_train": self.n_train,
                "n_holdout": self.n_holdout, "n_routed": self.n_routed,
                "depth_table": {str(k): _num(v) for k, v in self.depth_table.items()},
                "png": self.png}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TreeReport:
        return cls(name=str(d["name"]), classes=tuple(d["classes"]), depth=int(d["depth"]),
                   n_leaves=int(d["n_leaves"]), fidelity=_flt(d["fidelity"]),
                   train_fidelity=_flt(d["train_fidelity"]),
                   routed_fidelity=_flt(d["routed_fidelity"]), n_train=int(d["n_train"]),
                   n_holdout=int(d["n_holdout"]), n_routed=int(d["n_routed"]),
                   depth_table={int(k): _flt(v) for k, v in d["depth_table"].items()},
                   png=d.get("png"))


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _flt(v: Any) -> float:
    return float("nan") if v is None else float(v)


@dataclass
class SurrogateSet:
    """The surrogate trees of one bundle: ``trees`` keyed by name (``GATE`` first, then the
    heads in the hierarchy's breadth-first order), their fidelity reports, and how they were
    fitted. ``joint_fidelity`` = how often following the head trees from the root reaches the
    network's argmax joint class on held-out rows."""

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
    #: fitted sklearn trees (only right after fitting; used to draw the PNGs)
    _sklearn: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def heads(self) -> tuple[str, ...]:
        return tuple(n for n in self.trees if n != GATE)

    def tree(self, name: str) -> TreeModel:
        try:
            return self.trees[name]
        except KeyError:
            raise BundleError(f"no surrogate tree {name!r}; the bundle's surrogates have "
                              f"{list(self.trees)}; run hibridge surrogates again") from None

    def follow(self, X: np.ndarray) -> np.ndarray:
        """Joint class index reached by following the head trees from the root, per row."""
        h = self.hierarchy
        out = np.empty(len(X), dtype=np.int64)
        for i, x in enumerate(np.atleast_2d(X)):
            node = h.root
            while not h.nodes[node].is_leaf:
                t = self.tree(node)
                label = t.classes[int(t.predict_index(x[None])[0])]
                node = next(c for c in h.nodes[node].children if h.nodes[c].label == label)
            out[i] = h.class_index[h.nodes[node].class_label]  # type: ignore[index]
        return out

    # -- persistence ------------------------------------------------------------------------

    def manifest(self, tensor_sha: str) -> dict[str, Any]:
        return {
            "format": FORMAT, "version": VERSION, "hierarchy": self.hierarchy.to_dict(),
            "feature_names_sha256": _FEATURES_SHA, "n_features": N_FEATURES,
            "max_depth": self.max_depth, "seed": self.seed, "holdout": self.holdout,
            "behaviour_rows": self.behaviour_rows, "n_points": self.n_points,
            "joint_fidelity": _num(self.joint_fidelity),
            "bundle_fingerprint": self.bundle_fingerprint,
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
            atomic_write_text(tmp / MANIFEST,
                              json.dumps(self.manifest(_sha256(data)), indent=2) + "\n")
        return target

    def _draw(self, name: str) -> bytes:
        import matplotlib
        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
        from sklearn.tree import plot_tree

        clf = self._sklearn.get(name)
        if clf is None:
            raise BundleError(f"cannot draw tree {name!r}: it was loaded, not fitted")
        tree = self.trees[name]
        n_leaves = int(np.sum(tree.feature < 0))
        width = min(60.0, max(8.0, 1.6 * n_leaves))
        height = min(30.0, max(4.0, 2.0 * (tree.depth + 1)))
        fig, ax = plt.subplots(figsize=(width, height))
        try:
            plot_tree(clf, feature_names=list(FEATURE_NAMES), class_names=list(tree.classes),
                      filled=True, impurity=False, rounded=True, fontsize=7, ax=ax)
            rep = self.reports[name]
            ax.set_title(f"surrogate '{name}' (depth {tree.depth}, held-out fidelity "
                         f"{rep.fidelity:.1%})")
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
        finally:
            plt.close(fig)
        return buf.getvalue()


def _split(y: np.ndarray, holdout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded stratified train/holdout indices; classes too rare to stratify are pooled."""
    from sklearn.model_selection import train_test_split

    idx = np.arange(len(y))
    strata = np.asarray(y).copy()
    values, counts = np.unique(strata, return_counts=True)
    rare = values[counts < 2]
    if len(rare):
        strata[np.isin(strata, rare)] = -1
    try:
        tr, ho = train_test_split(idx, test_size=holdout, random_state=seed, stratify=strata)
    except ValueError:
        tr, ho = train_test_split(idx, test_size=holdout, random_state=seed)
    return np.sort(tr), np.sort(ho)


def _fit_tree(X: np.ndarray, y: np.ndarray, depth: int, seed: int) -> Any:
    from sklearn.tree import DecisionTreeClassifier

    return DecisionTreeClassifier(max_depth=depth, random_state=seed,
                                  min_samples_leaf=MIN_SAMPLES_LEAF).fit(X, y)


def _fit_one(name: str, X: np.ndarray, y: np.ndarray, labels: Sequence[str], tr: np.ndarray,
             ho: np.ndarray, max_depth: int, seed: int,
             routed: np.ndarray | None) -> tuple[TreeModel, TreeReport, Any]:
    depths = sorted(set(TABLE_DEPTHS) | {max_depth})
    table: dict[int, float] = {}
    chosen = None
    for d in depths:
        clf = _fit_tree(X[tr], y[tr], d, seed)
        table[d] = float(np.mean(clf.predict(X[ho]) == y[ho])) if len(ho) else float("nan")
        if d == max_depth:
            chosen = clf
    assert chosen is not None
    tree = TreeModel.from_sklearn(name, chosen, [labels[int(c)] for c in chosen.classes_])
    train_fid = float(np.mean(chosen.predict(X[tr]) == y[tr]))
    if routed is not None:
        r = ho[routed[ho]]
        routed_fid = float(np.mean(chosen.predict(X[r]) == y[r])) if len(r) else float("nan")
        n_routed = int(len(r))
    else:
        routed_fid, n_routed = float("nan"), 0
    rep = TreeReport(name=name, classes=tree.classes, depth=tree.depth,
                     n_leaves=int(np.sum(tree.feature < 0)), fidelity=table[max_depth],
                     train_fidelity=train_fid, routed_fidelity=routed_fid, n_train=int(len(tr)),
                     n_holdout=int(len(ho)), n_routed=n_routed, depth_table=table)
    return tree, rep, chosen


def fit_surrogates(X: np.ndarray, model: Any, gate: Any | None = None, *,
                   speak: np.ndarray | None = None, max_depth: int = 5, seed: int = 0,
                   holdout: float = 0.25, behaviour_rows: str = "speak",
                   progress: ProgressCallback | None = None) -> SurrogateSet:
    """Fit the surrogate trees of ``model`` (and ``gate``) on standardised features ``X``.

    ``speak`` (0/1 per row, whether the robot spoke next) selects the behaviour rows when
    ``behaviour_rows="speak"``; without it every row is used.
    """
    if not isinstance(max_depth, int) or not 1 <= max_depth <= 30:
        raise ConfigError(f"--max-depth must be an integer between 1 and 30, got {max_depth!r}")
    if not 0.05 <= holdout <= 0.5:
        raise ConfigError(f"holdout fraction must be between 0.05 and 0.5, got {holdout}")
    if behaviour_rows not in ("speak", "all"):
        raise ConfigError(f"behaviour_rows must be 'speak' or 'all', got {behaviour_rows!r}")
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise DataError(f"expected standardised features of shape (n, {N_FEATURES}), got "
                        f"{X.shape}")
    rows = np.ones(len(X), dtype=bool)
    if behaviour_rows == "speak" and speak is not None:
        rows = np.asarray(speak).astype(bool)
    Xb = X[rows]
    if len(Xb) < 8:
        raise DataError(f"only {len(Xb)} decision points to fit surrogates on (need at least 8); "
                        "use more conversations")
    h: Hierarchy = model.hierarchy
    n_jobs = len(h.internal_nodes) + (gate is not None)
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress("fitting surrogates", done, n_jobs)

    trees: dict[str, TreeModel] = {}
    reports: dict[str, TreeReport] = {}
    sk: dict[str, Any] = {}
    if gate is not None:
        p = np.asarray(gate.predict_proba(X), dtype=np.float64).reshape(-1)
        yg = (p >= float(getattr(gate, "threshold", 0.5))).astype(np.int64)
        tr_g, ho_g = _split(yg, holdout, seed)
        trees[GATE], reports[GATE], sk[GATE] = _fit_one(GATE, X, yg, GATE_CLASSES, tr_g, ho_g,
                                                        max_depth, seed, None)
        tick()

    proba = np.asarray(model.predict_proba(Xb), dtype=np.float64)
    joint = np.argmax(proba, axis=1)  # the model's behaviour decision
    tr, ho = _split(joint, holdout, seed)
    targets = head_targets(model, Xb)
    # rows whose predicted (argmax joint) path passes through each head
    through = {head: np.zeros(len(Xb), dtype=bool) for head in h.internal_nodes}
    for ci, cname in enumerate(h.classes):
        m = joint == ci
        for head, _ in h.decisions(cname):
            through[head] |= m
    for head in h.internal_nodes:
        y, labels = targets[head]
        trees[head], reports[head], sk[head] = _fit_one(head, Xb, y, labels, tr, ho, max_depth,
                                                        seed, through[head])
        tick()
    out = SurrogateSet(hierarchy=h, trees=trees, reports=reports, max_depth=max_depth,
                       seed=seed, holdout=holdout, behaviour_rows=behaviour_rows,
                       joint_fidelity=float("nan"), n_points=int(len(X)), _sklearn=sk)
    if len(ho):
        out.joint_fidelity = float(np.mean(out.follow(Xb[ho]) == joint[ho]))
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
    h = hashlib.sha256()
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def fit_bundle_surrogates(bundle: Any, dataset: Any, *, max_depth: int = 5, seed: int = 0,
                          holdout: float = 0.25, behaviour_rows: str = "speak",
                          progress: ProgressCallback | None = None) -> SurrogateSet:
    """Surrogates of a loaded bundle (``.model``, ``.gate``, ``.standardizer``) on a dataset."""
    from hibridge.features import decision_points

    dp = decision_points(dataset, progress=progress)
    if len(dp) == 0:
        raise DataError("the dataset has no decision points")
    from hibridge.explain.explainer import scaled_views

    model, gate = scaled_views(bundle)
    Xs = model.standardizer.transform(dp.X)
    out = fit_surrogates(Xs, model, gate, speak=dp.speak,
                         max_depth=max_depth, seed=seed, holdout=holdout,
                         behaviour_rows=behaviour_rows, progress=progress)
    directory = getattr(bundle, "directory", None)
    if directory is not None:
        out.bundle_fingerprint = bundle_fingerprint(directory)
    return out


def load_surrogates(bundle_dir: str | os.PathLike[str],
                    hierarchy: Hierarchy | None = None) -> SurrogateSet:
    """Read ``bundle_dir/surrogates/``; checks format, hash, features and hierarchy."""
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
    if man.get("version") != VERSION:
        raise BundleError(f"{man_path}: unsupported surrogate format version "
                          f"{man.get('version')!r} (this hibridge reads {VERSION})")
    if man.get("feature_names_sha256") != _FEATURES_SHA:
        raise BundleError(f"{man_path}: the surrogates were fitted on different features; run "
                          "hibridge surrogates again")
    tpath = folder / str(man.get("tensors", TENSORS))
    try:
        data = tpath.read_bytes()
    except OSError as e:
        raise BundleError(f"{tpath}: cannot read the surrogate trees ({e})") from None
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
            trees[rep.name] = TreeModel.from_arrays(rep.name, rep.classes, arr)
            reports[rep.name] = rep
        missing = [n for n in h.internal_nodes if n not in trees]
        if missing:
            raise BundleError(f"{man_path}: no surrogate for heads {missing}")
        return SurrogateSet(hierarchy=h, trees=trees, reports=reports,
                            max_depth=int(man["max_depth"]), seed=int(man["seed"]),
                            holdout=float(man["holdout"]),
                            behaviour_rows=str(man["behaviour_rows"]),
                            joint_fidelity=_flt(man.get("joint_fidelity")),
                            n_points=int(man["n_points"]),
                            bundle_fingerprint=man.get("bundle_fingerprint"))
    except (KeyError, TypeError, ValueError, SafetensorError) as e:
        raise BundleError(f"{man_path}: damaged surrogate description ({e}); run hibridge "
                          "surrogates again") from None


def check_fresh(surrogates: SurrogateSet, bundle_dir: str | os.PathLike[str]) -> bool:
    """Whether the surrogates were fitted for the bundle as it is now (not retrained since)."""
    if surrogates.bundle_fingerprint is None:
        return True
    return surrogates.bundle_fingerprint == bundle_fingerprint(bundle_dir)


def depth_table(surrogates: SurrogateSet) -> list[tuple[int, dict[str, float]]]:
    """Rows ``(depth, {tree name: held-out fidelity})`` for every depth in the table."""
    depths = sorted({d for r in surrogates.reports.values() for d in r.depth_table})
    return [(d, {n: r.depth_table.get(d, float("nan")) for n, r in surrogates.reports.items()})
            for d in depths]
