"""The one interface every behaviour model implements (the six HiBRIDGE models and every
baseline), so evaluation, explanations and the runtime never special-case a model."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.progress import ProgressCallback
from hibridge.taxonomy import Hierarchy, top_k


def entropy(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """Shannon entropy in nats; 0 log 0 = 0."""
    p = np.asarray(p, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return -terms.sum(axis=axis)


@dataclass
class Prediction:
    """A behaviour prediction with its uncertainty.

    ``entropy`` is the predictive entropy of the (posterior-predictive) joint distribution;
    ``mutual_information`` its epistemic part, H[E p] - E H[p] over weight samples (over the
    members of a deterministic ensemble; 0 for a single deterministic net). Per-head values
    are keyed by head node id."""

    proba: np.ndarray
    entropy: np.ndarray
    mutual_information: np.ndarray
    head_proba: dict[str, np.ndarray] = field(default_factory=dict)
    head_entropy: dict[str, np.ndarray] = field(default_factory=dict)
    head_mutual_information: dict[str, np.ndarray] = field(default_factory=dict)


class BehaviourModel(abc.ABC):
    """p(joint behaviour class | x) over ``hierarchy.classes``.

    ``X`` is always the standardised feature matrix (n, 158) and ``y`` integer indices into
    ``classes``. Subclasses implement ``fit``, ``predict_proba``, ``head_proba``, ``save`` and
    ``load``; ``predict`` and ``top_k`` come for free (Bayesian models override ``predict`` to
    add mutual information)."""

    hierarchy: Hierarchy
    #: short name used in reports, e.g. "flat-bayesian" or "logreg"
    name: str = "model"

    @property
    def classes(self) -> tuple[str, ...]:
        return self.hierarchy.classes

    @abc.abstractmethod
    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None,
            progress: ProgressCallback | None = None) -> BehaviourModel:
        """Train; without a validation set, make a class-stratified 80/20 split."""

    @abc.abstractmethod
    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, C) probabilities, rows summing to 1."""

    def head_proba(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Conditional probabilities of each head over its children. A flat model has one
        head, the root, equal to ``predict_proba``."""
        return {self.hierarchy.root: self.predict_proba(X)}

    def predict(self, X: np.ndarray) -> Prediction:
        proba = self.predict_proba(X)
        heads = self.head_proba(X)
        zeros = np.zeros(len(proba))
        return Prediction(
            proba=proba,
            entropy=entropy(proba),
            mutual_information=zeros,
            head_proba=heads,
            head_entropy={h: entropy(p) for h, p in heads.items()},
            head_mutual_information={h: zeros.copy() for h in heads},
        )

    def top_k(self, X: np.ndarray, k: int = 3) -> list[list[tuple[str, float]]]:
        """The k most probable classes per row, most probable first (ties: class order)."""
        return top_k(self.predict_proba(X), self.classes, k)

    @abc.abstractmethod
    def save(self, directory: str | Path) -> None:
        """Write the model to ``directory`` (JSON config + tensors; never a pickle)."""

    @classmethod
    @abc.abstractmethod
    def load(cls, directory: str | Path) -> BehaviourModel:
        """Read a model written by ``save``; a foreign or damaged directory is a BundleError."""

    def get_params(self) -> dict[str, Any]:
        """Hyperparameters (JSON-safe)."""
        return dict(getattr(self, "params", {}))
