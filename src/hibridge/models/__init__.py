"""hibridge.models: the speak gate and the behaviour models behind one interface.

``make_model("addressee-first", "bayesian")`` builds any of the six HiBRIDGE models (or one
over a user-defined ``Hierarchy``); ``load_model(dir)`` reads any saved model back, dispatching
on the ``kind`` recorded in its directory.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hibridge.errors import ConfigError
from hibridge.models.base import BehaviourModel, Prediction
from hibridge.models.deterministic import DeterministicModel
from hibridge.models.gate import SpeakGate
from hibridge.taxonomy import (
    INFERENCES,
    STRUCTURES,
    Hierarchy,
    builtin_hierarchy,
    model_name,
    split_model_name,
)

#: The six proposed models, e.g. ``flat-deterministic``, ``addressee-first-bayesian``.
MODEL_NAMES: tuple[str, ...] = tuple(model_name(s, i) for s in STRUCTURES for i in INFERENCES)

__all__ = ["BehaviourModel", "DeterministicModel", "MODEL_NAMES", "Prediction", "SpeakGate",
           "load_model", "make_model", "parse_model_name"]


def parse_model_name(name: str) -> tuple[str, str]:
    """``"addressee-first-bayesian"`` -> ``("addressee-first", "bayesian")``."""
    parsed = split_model_name(name)
    if parsed is not None and parsed[0] in STRUCTURES:
        return parsed
    raise ConfigError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")


def make_model(structure: str | Hierarchy, inference: str = "deterministic",
               params: Mapping[str, Any] | None = None, seed: int = 0) -> BehaviourModel:
    """A fresh (untrained) behaviour model over a built-in structure or any Hierarchy."""
    hierarchy = structure if isinstance(structure, Hierarchy) else builtin_hierarchy(structure)
    if inference == "deterministic":
        return DeterministicModel(hierarchy, params, seed)
    if inference == "bayesian":
        from hibridge.models.bayesian import BayesianModel  # Pyro is imported only if needed
        return BayesianModel(hierarchy, params, seed)
    raise ConfigError(f"unknown inference {inference!r}; choose one of {', '.join(INFERENCES)}")


def load_model(directory: str | Path) -> BehaviourModel | SpeakGate:
    """Load a saved gate or behaviour model, whatever its kind."""
    from hibridge.models.persistence import CONFIG_FILE, check_format, read_json

    d = Path(directory)
    doc = read_json(d / CONFIG_FILE, "hibridge model")
    check_format(doc.get("format"), str(d / CONFIG_FILE))
    kind = doc.get("kind")
    if kind == "deterministic":
        return DeterministicModel.load(d)
    if kind == "gate":
        return SpeakGate.load(d)
    if kind == "bayesian":
        from hibridge.models.bayesian import BayesianModel
        return BayesianModel.load(d)
    from hibridge.errors import BundleError
    raise BundleError(f"{d}: unknown model kind {kind!r} (written by another hibridge version?)")
