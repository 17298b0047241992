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
their frequencies instead of a network's noise (the tail that Hit@5 reads). ``tail_prior`` goes
one step further where the held-out rows say so: below the smallest set of classes holding
``TAIL_NUCLEUS`` of a row's probability, the network is trusted only for the total mass left,
which is spread over the remaining classes by their frequencies. It is switched on for a fit
only when it ranks the members' held-out rows strictly better at Hit@5 (so with plenty of data,
where a network's 4th and 5th choices are informative, it stays off).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_write_text
from hibridge.errors import BundleError
from hibridge.evaluation.metrics import joint_head_proba
from hibridge.models.base import Prediction, entropy

ENSEMBLE_FILE = "ensemble.json"
#: Mixture weights tried for the class prior.
MIX_GRID: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)
#: Probability mass of the classes a network ranks itself when ``tail_prior`` is on.
TAIL_NUCLEUS = 0.9


def member_splits(y: np.ndarray, groups: np.ndarray | None, n_members: int, seed: int
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, validation) positions of each member: fold k of a stratified (group) k-fold
    with ``max(n_members, 5)`` folds (so each validation part is at most a fifth)."""
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

    n_splits = max(int(n_members), 5)
    idx = np.arange(len(y))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        if groups is not None and len(np.unique(groups)) >= n_splits:
            codes = np.unique(np.asarray(groups).astype(str), return_inverse=True)[1]
            folds = list(StratifiedGroupKFold(n_splits, shuffle=True, random_state=seed)
                         .split(idx, y, codes))
        else:
            k = min(n_splits, max(2, int(np.bincount(y).max())))
            folds = list(StratifiedKFold(k, shuffle=True, random_state=seed).split(idx, y)) \
                if np.bincount(y).max() >= k else [
                    (np.setdiff1d(idx, v), v) for v in np.array_split(
                        np.random.default_rng(seed).permutation(idx), k)]
    out = [(np.sort(tr), np.sort(va)) for tr, va in folds]
    return [out[k % len(out)] for k in range(int(n_members))]


def fit_prior_mix(proba: np.ndarray, y: np.ndarray, prior: np.ndarray) -> float:
    """The grid weight minimising the NLL of ``(1 - a) proba + a prior`` on (y)."""
    best_a, best = 0.0, np.inf
    rows = np.arange(len(y))
    for a in MIX_GRID:
        p = (1 - a) * proba[rows, y] + a * prior[y]
        nll = float(-np.log(np.clip(p, 1e-12, None)).mean())
        if nll < best - 1e-9:
            best_a, best = a, nll
    return best_a


def prior_tail(proba: np.ndarray, prior: np.ndarray, nucleus: float = TAIL_NUCLEUS
               ) -> np.ndarray:
    """Each row's smallest set of top classes holding ``nucleus`` of its probability keeps its
    probabilities; the mass left is spread over the other classes by ``prior``. Rows sum to 1
    still; a row whose top class alone reaches ``nucleus`` keeps only that class's rank."""
    proba = np.asarray(proba, dtype=np.float64)
    order = np.argsort(-proba, axis=1, kind="stable")
    cum = np.cumsum(np.take_along_axis(proba, order, axis=1), axis=1)
    kept = 1 + (cum[:, :-1] < nucleus).sum(axis=1)  # prefix length reaching the nucleus
    in_tail = np.zeros(proba.shape, dtype=bool)
    np.put_along_axis(in_tail, order, np.arange(proba.shape[1])[None, :] >= kept[:, None],
                      axis=1)
    weight = np.where(in_tail, np.asarray(prior, dtype=np.float64)[None, :], 0.0)
    total = weight.sum(axis=1, keepdims=True)
    mass = np.where(in_tail, proba, 0.0).sum(axis=1, keepdims=True)
    spread = np.divide(weight * mass, total, out=np.zeros_like(weight), where=total > 0)
    return np.where(in_tail & (total > 0), spread, proba)


def fit_prior_tail(proba: np.ndarray, y: np.ndarray, prior: np.ndarray) -> bool:
    """True when ``prior_tail`` ranks the held-out rows (proba, y) strictly better at Hit@5."""
    from hibridge.evaluation.metrics import hit_at_k

    if len(y) == 0 or proba.shape[1] <= 5:
        return False
    return hit_at_k(prior_tail(proba, prior), y, 5) > hit_at_k(proba, y, 5) + 1e-12


class EnsembleEngine:
    """K fitted engines (same class) + the prior mixture and, if fitted on, the prior tail
    (``prior_tail``); predicts like one engine."""

    def __init__(self, members: Sequence[Any], prior: np.ndarray | None = None,
                 mix: float = 0.0, tail: bool = False):
        self.members = list(members)
        self.prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        self.mix = float(mix)
        self.tail = bool(tail)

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
        if self.prior is not None and self.mix > 0:
            proba = (1.0 - self.mix) * proba + self.mix * self.prior[None, :]
        if self.prior is not None and self.tail:
            proba = prior_tail(proba, self.prior)
        proba = proba / proba.sum(axis=1, keepdims=True)
        # heads implied by the final joint (so they agree with it); their MI from the members
        heads = joint_head_proba(proba, self.members[0].hierarchy)
        head_h = {h: entropy(p) for h, p in heads.items()}
        head_mi = {}
        for h in heads:
            eh = np.mean([p.head_entropy[h] - p.head_mutual_information[h] for p in preds],
                         axis=0)
            mean_h = entropy(np.mean([p.head_proba[h] for p in preds], axis=0))
            head_mi[h] = np.clip(mean_h - eh, 0.0, None)
        return Prediction(proba=proba, entropy=entropy(proba), mutual_information=mi,
                          head_proba=heads, head_entropy=head_h, head_mutual_information=head_mi)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """The members' mean ``predict_proba`` (p(speak) for gates; no prior mixture)."""
        return np.mean([m.predict_proba(X) for m in self.members], axis=0)

    def save(self, directory: str | Path) -> None:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for k, m in enumerate(self.members):
            m.save(d / f"member{k}")
        atomic_write_text(d / ENSEMBLE_FILE, json.dumps({
            "format": "hibridge-ensemble/1", "members": len(self.members),
            "prior": None if self.prior is None else [float(v) for v in self.prior],
            "mix": self.mix, "tail": self.tail}, indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, directory: str | Path, load_member: Callable[[Path], Any]) -> EnsembleEngine:
        d = Path(directory)
        try:
            doc = json.loads((d / ENSEMBLE_FILE).read_text("utf-8"))
            n = int(doc["members"])
            if doc.get("format") != "hibridge-ensemble/1" or not 1 <= n <= 64:
                raise ValueError(f"format {doc.get('format')!r}, {n} members")
            prior = doc.get("prior")
            mix = float(doc.get("mix", 0.0))
            if not 0.0 <= mix <= 1.0:
                raise ValueError(f"mixture weight {mix}")
            tail = doc.get("tail", False)  # absent in files written before the prior tail
            if not isinstance(tail, bool):
                raise ValueError(f"tail {tail!r} is not true/false")
        except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
            raise BundleError(f"{d / ENSEMBLE_FILE} is damaged: {e}") from e
        members = [load_member(d / f"member{k}") for k in range(n)]
        return cls(members, None if prior is None else np.asarray(prior), mix, tail)
