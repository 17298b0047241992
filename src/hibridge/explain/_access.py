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
    """Head id -> (n, children) conditional probabilities of the behaviour model."""
    heads = behaviour_prediction(bundle, X_raw).head_proba
    return {k: np.asarray(v, dtype=np.float64) for k, v in heads.items()}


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
