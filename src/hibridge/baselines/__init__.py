"""Baselines the proposed models are compared with (paper Sec. 5.2, DESIGN.md "Baselines").

Every baseline is a flat :class:`hibridge.models.base.BehaviourModel` over the 10 joint classes,
so the evaluation code treats it like any model::

    model = make_baseline("gillet", seed=3, standardizer=fold_standardizer)
    model.fit(X_train, y_train)             # standardised X, joint-class indices
    model.predict_proba(X_test)             # (n, 10)

``BASELINES`` lists the offline ones (no external service). Others (the LLM prompt baseline)
plug in through :func:`register_baseline`: a name and a constructor taking
``(seed=..., standardizer=..., params=...)``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from hibridge.baselines._base import FlatBaseline, read_saved
from hibridge.baselines.classic import (
    BoostingBaseline,
    LogRegBaseline,
    MajorityBaseline,
    PriorBaseline,
)
from hibridge.baselines.gillet import GilletGNN, addressee_slots
from hibridge.errors import BundleError, ConfigError
from hibridge.features import Standardizer
from hibridge.models.base import BehaviourModel

#: Constructor signature of a registered baseline.
BaselineFactory = Callable[..., BehaviourModel]


def _classic(cls: type[FlatBaseline]) -> BaselineFactory:
    def make(*, seed: int = 0, standardizer: Standardizer | None = None,
             params: dict[str, Any] | None = None) -> BehaviourModel:
        return cls(seed=seed, params=params)  # classic baselines need no raw seconds
    return make


def _gillet(*, seed: int = 0, standardizer: Standardizer | None = None,
            params: dict[str, Any] | None = None) -> BehaviourModel:
    return GilletGNN(seed=seed, params=params, standardizer=standardizer)


#: name -> constructor. The extension point: ``register_baseline("llm", make_llm_baseline)``.
REGISTRY: dict[str, BaselineFactory] = {
    "majority": _classic(MajorityBaseline),
    "prior": _classic(PriorBaseline),
    "logreg": _classic(LogRegBaseline),
    "boosting": _classic(BoostingBaseline),
    "gillet": _gillet,
}
#: The baselines that need no external service, in report order.
BASELINES: tuple[str, ...] = ("majority", "prior", "logreg", "boosting", "gillet")

#: name -> class, for loading saved baselines.
_CLASSES: dict[str, type[FlatBaseline]] = {
    c.name: c for c in (MajorityBaseline, PriorBaseline, LogRegBaseline, BoostingBaseline,
                        GilletGNN)
}


def register_baseline(name: str, factory: BaselineFactory) -> None:
    """Add (or replace) a baseline constructor under ``name``."""
    REGISTRY[name] = factory


def make_baseline(name: str, *, seed: int = 0, standardizer: Standardizer | None = None,
                  params: dict[str, Any] | None = None) -> BehaviourModel:
    """A fresh, unfitted baseline. ``standardizer`` is the fold's fitted Standardizer (Gillet
    uses it to recover raw seconds and decide who is present); ``params`` overrides defaults."""
    try:
        factory = REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown baseline {name!r}; choose one of {', '.join(REGISTRY)}") from None
    return factory(seed=seed, standardizer=standardizer, params=params)


def load_baseline(directory: str | Path) -> BehaviourModel:
    """Load any saved offline baseline, whatever its kind."""
    config, _ = read_saved(directory)
    cls = _CLASSES.get(str(config.get("baseline")))
    if cls is None:
        raise BundleError(f"{directory}: unknown baseline kind {config.get('baseline')!r}")
    return cls.load(directory)


__all__ = [
    "BASELINES", "REGISTRY", "BoostingBaseline", "FlatBaseline", "GilletGNN", "LogRegBaseline",
    "MajorityBaseline", "PriorBaseline", "addressee_slots", "load_baseline", "make_baseline",
    "register_baseline",
]
