"""The only door from ``hibridge.explain`` into a bundle's networks.

Every explanation module works on RAW (unstandardised) 158-feature rows and reaches the gate
and the behaviour model only through these functions. The bundle's estimators take raw rows
and own their standardisation (``hibridge.estimators``), so nothing here standardises.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hibridge.taxonomy import Hierarchy


def _raw(X_raw: np.ndarray) -> np.ndarray:
    return np.atleast_2d(np.asarray(X_raw, dtype=np.float64))


def behaviour_prediction(bundle: Any, X_raw: np.ndarray) -> Any:
    """The behaviour model's full prediction (``proba``, ``entropy``,
    ``mutual_information``, ``head_proba``) for raw rows."""
    return bundle.model.predict_uncertainty(_raw(X_raw))


def head_probabilities(bundle: Any, X_raw: np.ndarray) -> dict[str, np.ndarray]:
    """Head id -> (n, children) conditional probabilities of the behaviour model, columns in
    the order of ``hierarchy(bundle)``'s children (see :func:`heads_from_joint`)."""
    return heads_from_joint(bundle, joint_probabilities(bundle, X_raw))


def heads_from_joint(bundle: Any, proba: np.ndarray) -> dict[str, np.ndarray]:
    """p(child | head) implied by the joint distribution ``proba`` (n, classes), columns in the
    order of ``hierarchy(bundle)``'s children.

    Why not the model's own ``head_proba``: its columns follow the children order of the
    hierarchy the network was built with, which can differ from the order of the hierarchy a
    loaded bundle reports (a bundle's JSON stores the tree with sorted keys: a flat model's
    root lists the classes alphabetically, ``ALL/RESPONSIVE`` lists Answer before
    Follow-up), so reading them by position mislabels children. The joint is in
    ``classes(bundle)`` order by contract, and for the ensembles (the default preset) the
    model's heads are computed from it in exactly this way."""
    from hibridge.evaluation.metrics import joint_head_proba

    return joint_head_proba(np.atleast_2d(np.asarray(proba, dtype=np.float64)),
                            hierarchy(bundle), classes(bundle))


def in_hierarchy_order(bundle: Any, proba: np.ndarray) -> np.ndarray:
    """Joint probabilities (columns in ``classes(bundle)`` order) with their columns in the
    order of ``hierarchy(bundle).classes`` (the same order in every built-in bundle)."""
    p = np.atleast_2d(np.asarray(proba, dtype=np.float64))
    h = hierarchy(bundle)
    cls = classes(bundle)
    if tuple(cls) != tuple(h.classes) and sorted(cls) == sorted(h.classes):
        p = p[:, [cls.index(c) for c in h.classes]]
    return p


def joint_probabilities(bundle: Any, X_raw: np.ndarray) -> np.ndarray:
    """(n, classes) joint probabilities, columns in ``classes(bundle)`` order."""
    return np.asarray(bundle.model.predict_proba(_raw(X_raw)), dtype=np.float64)


def gate_probabilities(bundle: Any, X_raw: np.ndarray) -> np.ndarray:
    """(n,) p(the robot speaks next) from the speak gate."""
    return np.asarray(bundle.gate.p_speak(_raw(X_raw)), dtype=np.float64).reshape(-1)


def has_gate(bundle: Any) -> bool:
    """Whether the bundle has a speak gate."""
    return getattr(bundle, "gate", None) is not None


def gate_threshold(bundle: Any) -> float:
    """The gate's decision threshold on p(speak)."""
    return float(getattr(bundle.gate, "threshold", 0.5))


def hierarchy(bundle: Any) -> Hierarchy:
    """The behaviour model's hierarchy of decisions."""
    return bundle.hierarchy


def classes(bundle: Any) -> tuple[str, ...]:
    """The joint classes in the column order of :func:`joint_probabilities`."""
    return tuple(bundle.classes)
