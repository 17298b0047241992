"""Metrics of the offline protocol (paper Sec. 5.3 plus calibration, gate and end-to-end).

Conventions shared by every function here:

* ``proba`` is ``(n, C)`` over the classes in a fixed order (the 10 ``JOINT_CLASSES`` for the
  built-ins) and ``y`` holds integer class indices ``0..C-1``. Because the columns always
  cover every class, a fold that lacks some classes is scored over all of them (the
  "all labels" rule of the paper's Hit@k).
* **Ties** in the *metrics* get the expected credit of a uniformly random tie-break: a row
  whose true class has ``g`` classes strictly more probable and shares its probability with
  ``e`` classes (itself included) scores ``clip((k - g) / e, 0, 1)`` in Hit@k (and the same
  credit is a head's accuracy and a bin's accuracy in ECE). The paper's "the correct behaviour
  appears among the top k" does not say what a tie at the k-th place counts; breaking it by
  class order (what the runtime does to pick *one* behaviour, ``taxonomy.ranking``) would
  credit a one-hot majority baseline with the classes that happen to come first in
  ``JOINT_CLASSES`` at Hit@3/5, and a uniform prediction with Hit@1 = share of class 0.
  Ties are exact equality, so the value never depends on floating-point noise in sorting.
* Undefined values (e.g. ROC-AUC on a fold with one class) are ``nan``, never an exception:
  the protocol keeps going and the report shows them as "n/a".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import roc_auc_score

from hibridge._json import finite_or_none
from hibridge.errors import DataError
from hibridge.taxonomy import Hierarchy

#: Default cut-offs of Hit@k (paper Table 1).
HIT_KS: tuple[int, ...] = (1, 3, 5)
#: Default number of equal-width confidence bins of ECE and reliability diagrams.
ECE_BINS = 15
#: Probabilities are clipped to this floor inside NLL so a zero never gives ``inf``.
NLL_EPS = 1e-15


def _check(proba: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(proba, dtype=np.float64)
    t = np.asarray(y)
    if p.ndim != 2:
        raise DataError(f"proba must be (n, classes), got shape {p.shape}")
    if t.shape != (p.shape[0],):
        raise DataError(f"y has shape {t.shape}, expected ({p.shape[0]},) like proba's rows")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise DataError(f"y must hold integer class indices, got dtype {t.dtype}")
    t = t.astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= p.shape[1]):
        raise DataError(
            f"y must be class indices in 0..{p.shape[1] - 1}; drop unlabelled (-1) rows first")
    if not np.isfinite(p).all():
        raise DataError("proba contains NaN or infinite values")
    return p, t


def top1(proba: np.ndarray) -> np.ndarray:
    """Top-1 class per row as the runtime picks it (ties: lower class index, ``np.argmax``);
    used where one decision is acted on (end to end), not for Hit@k."""
    return np.argmax(np.asarray(proba, dtype=np.float64), axis=1)


def tie_credit(proba: np.ndarray, true_col: np.ndarray, k: int) -> np.ndarray:
    """Per row, the probability that column ``true_col`` is among the ``k`` most probable when
    ties are broken uniformly at random: ``clip((k - g) / e, 0, 1)`` with ``g`` columns
    strictly above it and ``e`` columns equal to it (itself included). Order-free, so a tie
    never favours the class that happens to come first."""
    p = np.asarray(proba, dtype=np.float64)
    c = np.asarray(true_col, dtype=np.int64)
    if c.size == 0:
        return np.zeros(0)
    mine = p[np.arange(c.size), c][:, None]
    higher = (p > mine).sum(axis=1)
    tied = (p == mine).sum(axis=1)
    return np.clip((k - higher) / tied, 0.0, 1.0)


def hit_at_k(proba: np.ndarray, y: np.ndarray, k: int,
             labels: Sequence[int] | None = None) -> float:
    """Share of rows whose true class is among the ``k`` most probable (Hit@k), a tie at the
    k-th place counted by its expected credit (:func:`tie_credit`, module docstring).

    ``labels`` names the class index of each column (default ``0..C-1``, i.e. all classes);
    it exists so callers whose columns are a permutation can still score against ``y``.
    ``k >= C`` gives 1.0. An empty input gives ``nan``.
    """
    p, t = _check(proba, y)
    if k < 1:
        raise DataError(f"k must be >= 1, got {k}")
    if t.size == 0:
        return float("nan")
    col = t
    if labels is not None:
        lab = np.asarray(labels, dtype=np.int64)
        if lab.shape != (p.shape[1],):
            raise DataError(f"labels must name all {p.shape[1]} columns, got {lab.size}")
        if sorted(lab.tolist()) != list(range(p.shape[1])):
            raise DataError(f"labels must be a permutation of 0..{p.shape[1] - 1}")
        where = np.empty_like(lab)
        where[lab] = np.arange(lab.size)
        col = where[t]
    return float(tie_credit(p, col, k).mean())


def head_accuracy(head_proba: Mapping[str, np.ndarray], y: np.ndarray,
                  hierarchy: Hierarchy) -> dict[str, float]:
    """Accuracy of every hierarchical head on the rows whose true path passes through it.

    ``head_proba`` is a model's ``head_proba(X)``: head id -> ``(n, n_children)`` conditional
    probabilities. A head is right on a row when its most probable child (ties: first child)
    is the child on the true class's path (a tie: the expected credit of :func:`tie_credit`).
    Heads no true path reaches in this data get ``nan``.
    """
    t = np.asarray(y).astype(np.int64)
    out: dict[str, float] = {}
    for head in hierarchy.internal_nodes:
        if head not in head_proba:
            raise DataError(f"head_proba lacks head {head!r} of hierarchy {hierarchy.name!r}")
        hp = np.asarray(head_proba[head], dtype=np.float64)
        n_children = len(hierarchy.nodes[head].children)
        if hp.shape != (t.size, n_children):
            raise DataError(
                f"head {head!r}: probabilities have shape {hp.shape}, expected "
                f"({t.size}, {n_children})")
        target = hierarchy.head_targets[head][t]
        rows = target >= 0
        out[head] = float(tie_credit(hp[rows], target[rows], 1).mean()) \
            if rows.any() else float("nan")
    return out


def classes_below(hierarchy: Hierarchy) -> dict[str, list[int]]:
    """Node id -> the column indices (``hierarchy.classes`` order) of the classes below it:
    a node's probability under a joint is the sum of those columns."""
    below: dict[str, list[int]] = {}
    for ci, c in enumerate(hierarchy.classes):
        for node in hierarchy.path(c):
            below.setdefault(node, []).append(ci)
    return below


def joint_head_proba(proba: np.ndarray, hierarchy: Hierarchy,
                     classes: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Conditional head probabilities implied by a joint distribution over the classes, each
    head's columns in the order of ``hierarchy``'s children.

    For any model (flat ones and baselines included) this gives, e.g., the addressee
    decision of the addressee-first tree, so head accuracies are comparable across models.
    ``classes``: the column order of ``proba`` when it is not ``hierarchy.classes`` (e.g. a
    bundle's ``classes``). Rows where a head's subtree has zero mass get a uniform distribution.
    """
    p = np.asarray(proba, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != len(hierarchy.classes):
        raise DataError(
            f"proba must be (n, {len(hierarchy.classes)}) over {hierarchy.name!r}'s classes")
    if classes is not None and tuple(classes) != tuple(hierarchy.classes):
        if sorted(classes) != sorted(hierarchy.classes):
            raise DataError(f"classes {list(classes)} are not {hierarchy.name!r}'s classes")
        cols = list(classes)
        p = p[:, [cols.index(c) for c in hierarchy.classes]]
    below = classes_below(hierarchy)
    out: dict[str, np.ndarray] = {}
    for head in hierarchy.internal_nodes:
        kids = hierarchy.nodes[head].children
        mass = np.stack([p[:, below[k]].sum(axis=1) for k in kids], axis=1)
        tot = mass.sum(axis=1, keepdims=True)
        uniform = np.full_like(mass, 1.0 / len(kids))
        out[head] = np.where(tot > 0, mass / np.where(tot > 0, tot, 1.0), uniform)
    return out


# -- calibration -----------------------------------------------------------------------------


@dataclass(frozen=True)
class ReliabilityCurve:
    """Top-label reliability diagram data: per equal-width confidence bin, the mean
    confidence, the accuracy and the count (``nan`` confidence/accuracy for empty bins)."""

    edges: np.ndarray       # (bins + 1,)
    confidence: np.ndarray  # (bins,)
    accuracy: np.ndarray    # (bins,)
    count: np.ndarray       # (bins,) int

    def to_dict(self) -> dict[str, list[float | None] | list[int]]:
        def f(a: np.ndarray) -> list[float | None]:
            return [finite_or_none(v) for v in a]
        return {"edges": f(self.edges), "confidence": f(self.confidence),
                "accuracy": f(self.accuracy), "count": [int(c) for c in self.count]}


def reliability_curve(proba: np.ndarray, y: np.ndarray, bins: int = ECE_BINS) -> ReliabilityCurve:
    """Bin rows by top-label confidence into ``bins`` right-closed intervals
    ``(i/bins, (i+1)/bins]`` (a confidence of exactly 0 goes to the first bin); a row's
    accuracy is its Hit@1 credit (a tie for the top: :func:`tie_credit`)."""
    p, t = _check(proba, y)
    if bins < 1:
        raise DataError(f"bins must be >= 1, got {bins}")
    conf = p.max(axis=1) if p.size else np.zeros(0)
    correct = tie_credit(p, t, 1) if p.size else np.zeros(0)
    b = np.clip(np.ceil(conf * bins).astype(np.int64) - 1, 0, bins - 1)
    count = np.bincount(b, minlength=bins)
    sum_conf = np.bincount(b, weights=conf, minlength=bins)
    sum_acc = np.bincount(b, weights=correct.astype(np.float64), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.where(count > 0, sum_conf / np.maximum(count, 1), np.nan)
        acc = np.where(count > 0, sum_acc / np.maximum(count, 1), np.nan)
    return ReliabilityCurve(np.linspace(0.0, 1.0, bins + 1), mean_conf, acc, count)


def ece(proba: np.ndarray, y: np.ndarray, bins: int = ECE_BINS) -> float:
    """Top-label expected calibration error: ``sum_b n_b/n * |acc_b - conf_b|`` over the
    bins of :func:`reliability_curve`. ``nan`` for empty input."""
    curve = reliability_curve(proba, y, bins)
    n = int(curve.count.sum())
    if n == 0:
        return float("nan")
    used = curve.count > 0
    gap = np.abs(curve.accuracy[used] - curve.confidence[used])
    return float((curve.count[used] * gap).sum() / n)


def brier(proba: np.ndarray, y: np.ndarray) -> float:
    """Multi-class Brier score: mean over rows of ``sum_c (p_c - 1[c = y])^2`` (0 best, 2 worst)."""
    p, t = _check(proba, y)
    if t.size == 0:
        return float("nan")
    onehot = np.zeros_like(p)
    onehot[np.arange(t.size), t] = 1.0
    return float(((p - onehot) ** 2).sum(axis=1).mean())


def nll(proba: np.ndarray, y: np.ndarray) -> float:
    """Mean negative log-likelihood of the true class (natural log, clipped at ``NLL_EPS``)."""
    p, t = _check(proba, y)
    if t.size == 0:
        return float("nan")
    return float(-np.log(np.clip(p[np.arange(t.size), t], NLL_EPS, 1.0)).mean())


def behaviour_metrics(proba: np.ndarray, y: np.ndarray, ks: Sequence[int] = HIT_KS,
                      bins: int = ECE_BINS) -> dict[str, float]:
    """Every per-fold behaviour metric under its ``folds.csv`` name:
    ``hit@k`` for each k, ``ece``, ``brier``, ``nll``."""
    out = {f"hit@{k}": hit_at_k(proba, y, k) for k in ks}
    out.update(ece=ece(proba, y, bins), brier=brier(proba, y), nll=nll(proba, y))
    return out


# -- speak gate ------------------------------------------------------------------------------


def _binary(y: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(y)
    if a.ndim != 1:
        raise DataError(f"{name} must be one-dimensional, got shape {a.shape}")
    if a.size and not np.isin(a, (0, 1)).all():
        raise DataError(f"{name} must hold only 0 and 1")
    return a.astype(np.int64)


#: The gate metrics :func:`binary_score` computes (a threshold is tuned on either).
BINARY_METRICS: tuple[str, ...] = ("balanced_accuracy", "f1")


def binary_score(metric: str, speak: np.ndarray, predicted: np.ndarray) -> float:
    """Balanced accuracy (mean of the recalls of "speak" and "stay silent") or F1 of "speak"
    from 0/1 arrays, by counting (fast enough to score every candidate threshold). A class
    without rows contributes a recall of 0, and F1 with nothing to count is 0: the raw value,
    without the ``nan`` rules of :func:`balanced_accuracy` and :func:`f1`."""
    tp = float(np.sum((predicted == 1) & (speak == 1)))
    tn = float(np.sum((predicted == 0) & (speak == 0)))
    fp = float(np.sum((predicted == 1) & (speak == 0)))
    fn = float(np.sum((predicted == 0) & (speak == 1)))
    if metric == "f1":
        return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn > 0 else 0.0
    tpr = tp / (tp + fn) if tp + fn > 0 else 0.0
    tnr = tn / (tn + fp) if tn + fp > 0 else 0.0
    return 0.5 * (tpr + tnr)


def balanced_accuracy(speak: np.ndarray, predicted: np.ndarray) -> float:
    """Mean of the recall of "speak" and of "stay silent"; ``nan`` if only one class is present."""
    t, p = _binary(speak, "speak"), _binary(predicted, "predicted")
    if t.size == 0 or np.unique(t).size < 2:
        return float("nan")
    return binary_score("balanced_accuracy", t, p)


def f1(speak: np.ndarray, predicted: np.ndarray) -> float:
    """F1 of the "speak" class (0 when the gate never speaks correctly); ``nan`` when empty."""
    t, p = _binary(speak, "speak"), _binary(predicted, "predicted")
    if t.size == 0:
        return float("nan")
    return binary_score("f1", t, p)


def roc_auc(speak: np.ndarray, p_speak: np.ndarray) -> float:
    """Area under the ROC curve of ``p(speak)``; ``nan`` if only one class is present."""
    t = _binary(speak, "speak")
    s = np.asarray(p_speak, dtype=np.float64)
    if s.shape != t.shape:
        raise DataError(f"p_speak has shape {s.shape}, expected {t.shape}")
    if t.size == 0 or np.unique(t).size < 2:
        return float("nan")
    return float(roc_auc_score(t, s))


def speaks(p_speak: np.ndarray, threshold: float) -> np.ndarray:
    """The gate's decision: speak when ``p(speak) >= threshold``."""
    return (np.asarray(p_speak, dtype=np.float64) >= threshold).astype(np.int64)


def gate_metrics(p_speak: np.ndarray, speak: np.ndarray, threshold: float) -> dict[str, float]:
    """Per-fold gate metrics under their ``folds.csv`` names."""
    pred = speaks(p_speak, threshold)
    return {"balanced_accuracy": balanced_accuracy(speak, pred), "f1": f1(speak, pred),
            "roc_auc": roc_auc(speak, p_speak)}


def end_to_end(p_speak: np.ndarray, threshold: float, proba: np.ndarray, speak: np.ndarray,
               y: np.ndarray) -> float:
    """Share of decision points where gate + behaviour model together do the right thing.

    A point is right when the robot should stay silent and the gate says silent, or when it
    should speak, the gate says speak and the top-1 behaviour equals the true one. Points where
    the robot spoke but its behaviour is unknown (``y = -1``, ``speak = 1``) are judged on the
    speak decision alone. ``proba`` rows of silent points are ignored (they may be anything).
    """
    t = _binary(speak, "speak")
    pred = speaks(p_speak, threshold)
    yy = np.asarray(y).astype(np.int64)
    p = np.asarray(proba, dtype=np.float64)
    if pred.shape != t.shape or yy.shape != t.shape or p.shape[:1] != t.shape:
        raise DataError("p_speak, proba, speak and y must have one row per decision point")
    if t.size == 0:
        return float("nan")
    if ((t == 0) & (yy >= 0)).any():
        raise DataError("a silent decision point (speak = 0) cannot have a behaviour label")
    right = np.where(t == 0, pred == 0, pred == 1)
    known = (t == 1) & (yy >= 0)
    if known.any():
        right[known] &= top1(p[known]) == yy[known]
    return float(right.mean())


def fold_metrics(proba: np.ndarray, behaviour: np.ndarray, speak: np.ndarray, *,
                 p_speak: np.ndarray | None = None, threshold: float | None = None,
                 head_proba: Mapping[str, np.ndarray] | None = None,
                 hierarchy: Hierarchy | None = None, ks: Sequence[int] = HIT_KS,
                 bins: int = ECE_BINS) -> dict[str, float]:
    """Every per-fold number of one behaviour model on one test fold, under the ``folds.csv``
    names, so every caller scores models the same way.

    ``proba`` (and each ``head_proba`` array) has one row per test decision point, labelled or
    not; Hit@k, calibration and ``head_acc:<head>`` use the rows with a behaviour label
    (``behaviour >= 0``), ``end_to_end`` uses all rows and needs the gate's ``p_speak`` and
    ``threshold``. Head accuracies are reported only for hierarchies with more than one head
    (a flat model's single head is Hit@1).
    """
    p = np.asarray(proba, dtype=np.float64)
    b = np.asarray(behaviour).astype(np.int64)
    if p.ndim != 2 or p.shape[0] != b.size:
        raise DataError(f"proba has shape {p.shape}, expected ({b.size}, classes)")
    lab = b >= 0
    out = behaviour_metrics(p[lab], b[lab], ks, bins)
    if head_proba is not None and hierarchy is not None and len(hierarchy.internal_nodes) > 1:
        acc = head_accuracy({h: np.asarray(v)[lab] for h, v in head_proba.items()}, b[lab],
                            hierarchy)
        out.update({f"head_acc:{h}": v for h, v in acc.items()})
    if p_speak is not None:
        if threshold is None:
            raise DataError("end_to_end needs the gate's threshold with p_speak")
        out["end_to_end"] = end_to_end(p_speak, threshold, p, speak, b)
    return out
