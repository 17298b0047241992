"""The baselines' engines (paper Sec. 5.2, DESIGN.md "Baselines").

Each is a flat :class:`hibridge.models.base.BehaviourModel` over the 10 joint classes working on
standardised rows and class indices. Users and the protocol do not build these directly: the
estimators of :mod:`hibridge.estimators` (``make_estimator("gillet")``) own the standardiser, the
validation split and the labels, and wrap them. ``make_baseline`` builds an engine by name for
tests and benchmarks; ``load_baseline`` reads a saved one. The LLM prompt baseline lives in
:mod:`hibridge.baselines.llm_baseline` (it needs the conversations and an endpoint).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hibridge.baselines._base import FlatBaseline, read_saved
from hibridge.baselines.classic import (
    BoostingBaseline,
    LogRegBaseline,
    MajorityBaseline,
    MLPEnsembleBaseline,
    PriorBaseline,
    SparseLogRegBaseline,
)
from hibridge.baselines.gillet import GilletGNN, addressee_slots
from hibridge.errors import BundleError, ConfigError
from hibridge.evaluation.names import OFFLINE_BASELINES as BASELINES
from hibridge.features import Standardizer

#: engine name -> class (what ``load_baseline`` dispatches on).
ENGINES: dict[str, type[FlatBaseline]] = {
    c.name: c for c in (MajorityBaseline, PriorBaseline, LogRegBaseline, SparseLogRegBaseline,
                        BoostingBaseline, MLPEnsembleBaseline, GilletGNN)
}


def make_baseline(name: str, *, seed: int = 0, standardizer: Standardizer | None = None,
                  params: dict[str, Any] | None = None) -> FlatBaseline:
    """A fresh offline baseline engine (standardised input; Gillet reads raw seconds through
    ``standardizer``)."""
    cls = ENGINES.get(name)
    if cls is None:
        raise ConfigError(f"unknown baseline {name!r}; choose one of {', '.join(ENGINES)}")
    if cls is GilletGNN:
        return GilletGNN(seed=seed, params=params, standardizer=standardizer)
    return cls(seed=seed, params=params)


def load_baseline(directory: str | Path) -> FlatBaseline:
    """Load any saved offline baseline engine, whatever its kind."""
    config, _ = read_saved(directory)
    cls = ENGINES.get(str(config.get("baseline")))
    if cls is None:
        raise BundleError(f"{directory}: unknown baseline kind {config.get('baseline')!r}")
    return cls.load(directory)


def __getattr__(name: str) -> Any:
    """Lazy re-exports of the LLM baseline (keeps ``import hibridge.baselines`` light)."""
    if name in ("make_llm_baseline_for", "make_llm_baseline", "LLMBaseline"):
        from hibridge.baselines import llm_baseline

        return getattr(llm_baseline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BASELINES", "ENGINES", "BoostingBaseline", "FlatBaseline", "GilletGNN", "LogRegBaseline",
    "MLPEnsembleBaseline", "MajorityBaseline", "PriorBaseline", "SparseLogRegBaseline",
    "addressee_slots",
    "load_baseline", "make_baseline",
]
