"""Ensembles of independently trained members, mixed into one predictive distribution.

Member k is initialised from its own seed and early-stops on its own *grouped* validation part
(fold k of a stratified group k-fold over the training rows), so together the members train on
every row and each stopping decision stays honest. Their predictions are averaged: for
deterministic members a deep ensemble, for Bayesian members one posterior predictive made of
all K x S weight samples, so mutual information (H[mean] - mean H) still measures epistemic
uncertainty — between members as well as within each posterior.

The members' out-of-sample predictions on their own validation rows are then used once more:
``prior_mix`` fits the weight ``a`` of a mixture ``(1 - a) p + a prior`` with the training class
frequencies (by validation NLL over a grid), so the ranking of unlikely classes falls back to
their frequencies instead of a network's noise (the tail that Hit@5 reads). ``linear_mix``
adds a second, different expert before that: an L1 logistic regression of the same inputs,
one fitted beside each member on the member's training part, so its held-out predictions are
as honest as the members'; ``(1 - b) p + b linear`` with ``b`` fitted jointly with ``a``. A
linear model and a network err on different rows, and the weight follows the data: large
where the linear model is nearly right, small where the network's interactions matter.

``tail_keep`` m re-ranks what lies below a row's top m classes: their probabilities and order
stay, and the tail's mass is shared out as ``p^(1 - t) prior^t`` (``prior`` the training
frequencies smoothed by half a count), ``t`` fitted on the same held-out rows. A network's 4th
and 5th choices rest on a handful of training turns, the frequencies on all of them; the top m
(and so Hit@1 .. Hit@m) cannot change. A hierarchy's heads are read from the final joint, so a
head off the chosen path (what the robot would say were it to address the group) moves with
the tail too.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_write_text
from hibridge._seeds import sklearn_seed
from hibridge.errors import BundleError
from hibridge.evaluation.metrics import classes_below, joint_head_proba
from hibridge.models.base import Prediction, entropy
from hibridge.taxonomy import Hierarchy, ranking

ENSEMBLE_FILE = "ensemble.json"
#: Formats read: 1 (members + prior mixture), 2 (and linear experts; written only with them),
#: 3 (and a re-ranked tail; written only with one). A reader that ignored either would predict
#: differently, so each is written under a format older readers refuse.
ENSEMBLE_FORMATS: tuple[str, ...] = ("hibridge-ensemble/1", "hibridge-ensemble/2",
                                     "hibridge-ensemble/3")
#: Mixture weights tried for the class prior.
MIX_GRID: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)
#: Mixture weights tried for the linear expert.
LINEAR_GRID: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
#: Exponents tried for the class frequencies in the re-ranked tail.
TAIL_GRID: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)


def member_splits(y: np.ndarray, groups: np.ndarray | None, n_members: int, seed: int
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, validation) positions of each member: fold k of a stratified (group) k-fold
    with ``max(n_members, 5)`` folds (so each validation part is at most a fifth)."""
    from sklearn.model_selection import GroupKFold, StratifiedGroupKFold, StratifiedKFold

    n_splits = max(int(n_members), 5)
    idx = np.arange(len(y))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        if groups is not None and len(np.unique(groups)) >= n_splits:
            codes = np.unique(np.asarray(groups).astype(str), return_inverse=True)[1]
            # stratifying needs a class with a row per fold; with fewer (a tiny table),
            # the folds are grouped only
            split = (StratifiedGroupKFold(n_splits, shuffle=True, random_state=sklearn_seed(seed))
                     if np.bincount(y).max() >= n_splits else GroupKFold(n_splits))
            folds = list(split.split(idx, y, codes))
        else:
            k = min(n_splits, max(2, int(np.bincount(y).max())))
            folds = list(StratifiedKFold(k, shuffle=True,
                                         random_state=sklearn_seed(seed)).split(idx, y)) \
                if np.bincount(y).max() >= k else [
                    (np.setdiff1d(idx, v), v) for v in np.array_split(
                        np.random.default_rng(seed).permutation(idx), k)]
    out = [(np.sort(tr), np.sort(va)) for tr, va in folds]
    return [out[k % len(out)] for k in range(int(n_members))]


def fit_mixture(proba: np.ndarray, y: np.ndarray, prior: np.ndarray | None,
                linear: np.ndarray | None = None) -> tuple[float, float]:
    """(b, a): the grid weights minimising the NLL on (y) of
    ``(1 - a) ((1 - b) proba + b linear) + a prior`` (``b`` = 0 without ``linear``, ``a`` = 0
    without ``prior``); ties keep the smaller weights."""
    best_b, best_a, best = 0.0, 0.0, np.inf
    rows = np.arange(len(y))
    for b in LINEAR_GRID if linear is not None else (0.0,):
        q = proba[rows, y] if b == 0 else (1 - b) * proba[rows, y] + b * linear[rows, y]
        for a in MIX_GRID if prior is not None else (0.0,):
            p = q if a == 0 else (1 - a) * q + a * prior[y]
            nll = float(-np.log(np.clip(p, 1e-12, None)).mean())
            if nll < best - 1e-9:
                best_b, best_a, best = b, a, nll
    return best_b, best_a


def mix(proba: np.ndarray, prior: np.ndarray | None, a: float,
        linear: np.ndarray | None = None, b: float = 0.0) -> np.ndarray:
    """``(1 - a) ((1 - b) proba + b linear) + a prior``, the weights :func:`fit_mixture` fits."""
    if linear is not None and b > 0:
        proba = (1.0 - b) * proba + b * linear
    if prior is not None and a > 0:
        proba = (1.0 - a) * proba + a * prior[None, :]
    return proba


def node_mass(proba: np.ndarray, hierarchy: Hierarchy) -> dict[str, np.ndarray]:
    """Head id -> (n,) probability of reaching that head's node under the joint ``proba``
    (columns in ``hierarchy.classes`` order): what weights a member's head when members are
    pooled."""
    p = np.asarray(proba, dtype=np.float64)
    below = classes_below(hierarchy)
    return {h: p[:, below.get(h, [])].sum(axis=1) for h in hierarchy.internal_nodes}


def smoothed_prior(counts: np.ndarray) -> np.ndarray:
    """Training class frequencies from per-class ``counts``, with half a count added to each
    class (a class never seen keeps some mass in the tail instead of none)."""
    counts = np.asarray(counts, dtype=np.float64)
    return (counts + 0.5) / (counts.sum() + 0.5 * len(counts))


def tail(proba: np.ndarray, prior: np.ndarray, keep: int, t: float) -> np.ndarray:
    """Rows of ``proba`` with every class ranked below the top ``keep`` given a share
    ``p^(1 - t) prior^t`` of the mass those classes held (none above the ``keep``-th class),
    renormalised. ``t`` = 0 or ``keep`` >= the number of classes leaves ``proba`` as it is."""
    proba = np.asarray(proba, dtype=np.float64)
    n, c = proba.shape
    if t <= 0 or keep >= c or keep < 1 or n == 0:
        return proba
    order = ranking(proba)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(c)[None, :].repeat(n, 0), axis=1)
    in_tail = rank >= keep
    mass = np.where(in_tail, proba, 0.0).sum(axis=1, keepdims=True)
    q = np.where(in_tail, proba ** (1.0 - t) * prior[None, :] ** t, 0.0)
    total = q.sum(axis=1, keepdims=True)
    q = np.divide(q * mass, total, out=np.zeros_like(q), where=total > 0)
    # the keep-th class stays above every tail class (ties would let a tail class climb), and
    # the tail keeps its own order under that cap: walked from its most probable class down,
    # each is held a hair below the one before (a common cap would tie them, and a tie is
    # broken by the class index, not by the frequencies the tail was re-ranked towards)
    floor = np.take_along_axis(proba, order[:, keep - 1:keep], axis=1)
    by_q = ranking(np.where(in_tail, q, -1.0))
    caps = floor * (1.0 - 1e-9) ** np.arange(1, c + 1)[None, :]
    capped = np.minimum(np.take_along_axis(q, by_q, axis=1), caps)
    np.put_along_axis(q, by_q, capped, axis=1)
    out = np.where(in_tail, q, proba)
    return out / out.sum(axis=1, keepdims=True)


def fit_tail(proba: np.ndarray, y: np.ndarray, prior: np.ndarray, keep: int) -> float:
    """The :data:`TAIL_GRID` exponent minimising the NLL of :func:`tail` on (y); ties keep the
    smaller."""
    rows = np.arange(len(y))
    best_t, best = 0.0, np.inf
    for t in TAIL_GRID:
        p = tail(proba, prior, keep, t)[rows, y]
        nll = float(-np.log(np.clip(p, 1e-12, None)).mean())
        if nll < best - 1e-9:
            best_t, best = t, nll
    return best_t


class EnsembleEngine:
    """K fitted engines (same class) + optionally K linear experts + the prior mixture + a
    re-ranked tail; predicts like one engine."""

    def __init__(self, members: Sequence[Any], prior: np.ndarray | None = None,
                 mix: float = 0.0, linear: Sequence[Any] = (), linear_mix: float = 0.0,
                 tail_keep: int = 0, tail_power: float = 0.0,
                 tail_prior: np.ndarray | None = None):
        self.members = list(members)
        self.prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        self.mix = float(mix)
        self.linear = list(linear)
        self.linear_mix = float(linear_mix)
        self.tail_keep = int(tail_keep)
        self.tail_power = float(tail_power)
        self.tail_prior = None if tail_prior is None else np.asarray(tail_prior, np.float64)
        if self.tail_power > 0 and (self.tail_prior is None or self.tail_keep < 1):
            raise ValueError("a re-ranked tail needs tail_keep >= 1 and its prior")

    @property
    def has_tail(self) -> bool:
        """Whether predictions go through a re-ranked tail."""
        return self.tail_power > 0 and self.tail_prior is not None

    def finish(self, proba: np.ndarray) -> np.ndarray:
        """The members' mean probabilities (rows of ``proba``) after the re-ranked tail."""
        if not self.has_tail:
            return proba
        return tail(proba, self.tail_prior, self.tail_keep, self.tail_power)

    def linear_proba(self, X: np.ndarray, n_classes: int) -> np.ndarray | None:
        """The linear experts' mean probabilities (None without them)."""
        if not self.linear or self.linear_mix <= 0:
            return None
        return np.mean([m.predict_proba(X)[:, :n_classes] for m in self.linear], axis=0)

    @property
    def params(self) -> dict[str, Any]:
        return dict(getattr(self.members[0], "params", {}))

    @property
    def history_(self) -> Any:
        return getattr(self.members[0], "history_", None)

    @property
    def threshold(self) -> float:
        return float(getattr(self.members[0], "threshold", 0.5))

    def predict(self, X: np.ndarray) -> Prediction:
        preds = [m.predict(X) for m in self.members]
        proba = np.mean([p.proba for p in preds], axis=0)
        # E over all weight samples of H[p_s]: per member H[mean_k] - MI_k
        expected_h = np.mean([p.entropy - p.mutual_information for p in preds], axis=0)
        mi = np.clip(entropy(proba) - expected_h, 0.0, None)
        proba = mix(proba, self.prior, self.mix, self.linear_proba(X, proba.shape[1]),
                    self.linear_mix)
        proba = self.finish(proba / proba.sum(axis=1, keepdims=True))
        # heads implied by the final joint (so they agree with it, as the explanations and the
        # runtime read them); their MI from the members, each weighted by how likely it
        # reaches the head's node (as a Bayesian member weights its own draws): the pooled
        # head is then the members' mean joint's conditional, not a mean of conditionals
        hierarchy = self.members[0].hierarchy
        heads = joint_head_proba(proba, hierarchy)
        head_h = {h: entropy(p) for h, p in heads.items()}
        reach = [node_mass(p.proba, hierarchy) for p in preds]
        head_mi = {}
        for h in heads:
            m = np.stack([r[h] for r in reach])  # (K, n)
            tot = m.sum(axis=0)
            w = np.where(tot > 0, m / np.where(tot > 0, tot, 1.0), 1.0 / len(preds))
            eh = (w * np.stack([p.head_entropy[h] - p.head_mutual_information[h]
                                for p in preds])).sum(axis=0)
            mean_h = entropy((w[..., None] * np.stack([p.head_proba[h] for p in preds]))
                             .sum(axis=0))
            head_mi[h] = np.clip(mean_h - eh, 0.0, None)
        # the members' disagreement is measured before the prior mixture and the tail, the
        # entropy after them; the mixture pulls every member towards one distribution, so the
        # epistemic part can be larger than what is left in total (members at [1, 0] and
        # [0, 1] mixed 0.3 with a prior [0.9, 0.1]: MI 0.693, entropy 0.664). It is capped
        # there: the epistemic part of an uncertainty is never more than the whole of it
        total = entropy(proba)
        return Prediction(proba=proba, entropy=total, mutual_information=np.minimum(mi, total),
                          head_proba=heads, head_entropy=head_h,
                          head_mutual_information={h: np.minimum(v, head_h[h])
                                                   for h, v in head_mi.items()})

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """The members' mean ``predict_proba`` (p(speak) for gates; no prior mixture)."""
        return np.mean([m.predict_proba(X) for m in self.members], axis=0)

    def save(self, directory: str | Path) -> None:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for k, m in enumerate(self.members):
            m.save(d / f"member{k}")
        for k, m in enumerate(self.linear):
            m.save(d / f"linear{k}")
        doc: dict[str, Any] = {
            "format": "hibridge-ensemble/1", "members": len(self.members),
            "prior": None if self.prior is None else [float(v) for v in self.prior],
            "mix": self.mix}
        if self.linear:  # version 2: a reader that ignored the experts would predict wrongly
            doc.update(format="hibridge-ensemble/2", linear=len(self.linear),
                       linear_mix=self.linear_mix)
        if self.has_tail:  # version 3: ditto the tail
            doc.update(format="hibridge-ensemble/3", tail_keep=self.tail_keep,
                       tail_power=self.tail_power,
                       tail_prior=[float(v) for v in self.tail_prior])
        atomic_write_text(d / ENSEMBLE_FILE, json.dumps(doc, indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, directory: str | Path, load_member: Callable[[Path], Any]) -> EnsembleEngine:
        d = Path(directory)
        try:
            doc = json.loads((d / ENSEMBLE_FILE).read_text("utf-8"))
            n = int(doc["members"])
            if doc.get("format") not in ENSEMBLE_FORMATS or not 1 <= n <= 64:
                raise ValueError(f"format {doc.get('format')!r}, {n} members")
            prior = doc.get("prior")
            mix = float(doc.get("mix", 0.0))
            n_linear = int(doc.get("linear", 0)) if doc["format"] != ENSEMBLE_FORMATS[0] else 0
            linear_mix = float(doc.get("linear_mix", 0.0))
            if not 0.0 <= mix <= 1.0 or not 0.0 <= linear_mix <= 1.0:
                raise ValueError(f"mixture weights {mix}, {linear_mix}")
            if not 0 <= n_linear <= 64:
                raise ValueError(f"{n_linear} linear experts")
            tail_keep = int(doc.get("tail_keep", 0))
            tail_power = float(doc.get("tail_power", 0.0))
            tail_prior = doc.get("tail_prior")
            if doc["format"] != ENSEMBLE_FORMATS[2]:
                tail_keep, tail_power, tail_prior = 0, 0.0, None
            elif not (tail_keep >= 1 and 0.0 < tail_power <= 1.0 and tail_prior is not None
                      and all(float(v) > 0 for v in tail_prior)
                      and (prior is None or len(tail_prior) == len(prior))):
                raise ValueError(f"tail keep {tail_keep}, power {tail_power}")
        except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
            raise BundleError(f"{d / ENSEMBLE_FILE} is damaged: {e}") from e
        from hibridge.baselines.classic import SparseLogRegBaseline

        members = [load_member(d / f"member{k}") for k in range(n)]
        linear = [SparseLogRegBaseline.load(d / f"linear{k}") for k in range(n_linear)]
        return cls(members, None if prior is None else np.asarray(prior), mix, linear,
                   linear_mix, tail_keep, tail_power,
                   None if tail_prior is None else np.asarray(tail_prior, dtype=np.float64))
