"""Baselines the proposed models are compared with (paper Sec. 5.2, DESIGN.md "Baselines").

Every baseline is a flat :class:`hibridge.models.base.BehaviourModel` over the 10 joint classes,
so the evaluation code treats it like any model::

    model = make_baseline("gillet", seed=3, standardizer=fold_standardizer)
    model.fit(X_train, y_train)             # standardised X, joint-class indices
    model.predict_proba(X_test)             # (n, 10)

``BASELINES`` lists the offline ones (no external service); :func:`available_baselines` adds
``llm``, the prompt baseline of :mod:`hibridge.baselines.llm_baseline`, which needs the dataset
(the conversation turns) and an endpoint, so it is built with ``make_llm_baseline_for(dataset,
seed=..., params=...)`` (re-exported here) rather than :func:`make_baseline`. Further baselines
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


#: Baselines built outside the registry (they need more than features), see the module docstring.
LLM_BASELINE = "llm"


def available_baselines() -> tuple[str, ...]:
    """Every baseline name the evaluation accepts: the offline ones, ``llm``, then any
    registered extension."""
    extra = tuple(n for n in REGISTRY if n not in BASELINES)
    return (*BASELINES, LLM_BASELINE, *extra)


def register_baseline(name: str, factory: BaselineFactory) -> None:
    """Add (or replace) a baseline constructor under ``name``."""
    REGISTRY[name] = factory


def make_baseline(name: str, *, seed: int = 0, standardizer: Standardizer | None = None,
                  params: dict[str, Any] | None = None) -> BehaviourModel:
    """A fresh, unfitted baseline. ``standardizer`` is the fold's fitted Standardizer (Gillet
    uses it to recover raw seconds and decide who is present); ``params`` overrides defaults."""
    if name == LLM_BASELINE and name not in REGISTRY:
        raise ConfigError("the llm baseline needs the conversations: build it with "
                          "hibridge.baselines.make_llm_baseline_for(dataset, seed=..., params=...)")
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


def __getattr__(name: str) -> Any:
    """Lazy re-exports of the LLM baseline (keeps ``import hibridge.baselines`` light)."""
    if name in ("make_llm_baseline_for", "make_llm_baseline", "LLMBaseline"):
        from hibridge.baselines import llm_baseline

        return getattr(llm_baseline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BASELINES", "LLM_BASELINE", "REGISTRY", "BoostingBaseline", "FlatBaseline", "GilletGNN",
    "LogRegBaseline", "MajorityBaseline", "PriorBaseline", "addressee_slots",
    "available_baselines", "load_baseline", "make_baseline", "register_baseline",
]
