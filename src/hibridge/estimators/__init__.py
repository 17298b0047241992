"""hibridge.estimators: every model as a scikit-learn estimator on raw decision points.

    >>> from hibridge.estimators import behaviour_frame, make_estimator
    >>> X, y, groups = behaviour_frame("spring.csv")
    >>> model = make_estimator("addressee-first-bayesian", max_epochs=50).fit(X, y)
    >>> model.predict_proba(X[:3])           # columns in model.classes_ order

``make_estimator(name, **hyperparameters)`` knows every name ``hibridge evaluate`` knows (the
six models, ``gate`` and the baselines) plus whatever :func:`register_estimator` adds, in
this process or, for every process, through the ``hibridge.estimators`` entry points;
:func:`load_estimator` reads any saved estimator back. :func:`fit_and_score` is the one way
``hibridge train``, the protocol and the tuner fit and score a model.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.errors import BundleError, ConfigError, HibridgeError
from hibridge.estimators.base import (
    ENGINE_DIR,
    ESTIMATOR_FILE,
    HibridgeEstimator,
    NotFittedError,
    ParameterError,
    Tags,
    adopt_engine_hierarchy,
    bounded_threads,
    read_estimator_config,
    restore,
)
from hibridge.estimators.baselines import (
    BoostingClassifier,
    GilletClassifier,
    LLMClassifier,
    LogRegClassifier,
    MajorityClassifier,
    MLPEnsembleClassifier,
    PriorClassifier,
    SparseLogRegClassifier,
)
from hibridge.estimators.frames import (
    DecisionBatch,
    as_batch,
    behaviour_frame,
    decision_batch,
    encode_labels,
    gate_frame,
)
from hibridge.estimators.networks import BehaviourNet, SpeakGateNet
from hibridge.evaluation.names import OFFLINE_BASELINES
from hibridge.features import Standardizer
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import GATE, INFERENCES, STRUCTURES, Hierarchy, model_name

#: Constructor of a registered estimator: ``factory(**hyperparameters)``.
EstimatorFactory = Callable[..., HibridgeEstimator]


def _net(structure: str, inference: str) -> EstimatorFactory:
    def make(**hyper: Any) -> HibridgeEstimator:
        return BehaviourNet(structure=structure, bayesian=inference == "bayesian", **hyper)
    return make


#: The six proposed models, in the report's order of structures within each inference.
PROPOSED: tuple[str, ...] = tuple(model_name(s, i) for i in INFERENCES for s in STRUCTURES)

#: name -> factory: the one registry of model names.
REGISTRY: dict[str, EstimatorFactory] = {
    GATE: SpeakGateNet,
    **{model_name(s, i): _net(s, i) for i in INFERENCES for s in STRUCTURES},
    "majority": MajorityClassifier,
    "prior": PriorClassifier,
    "logreg": LogRegClassifier,
    "sparse-logreg": SparseLogRegClassifier,
    "boosting": BoostingClassifier,
    "mlp-ensemble": MLPEnsembleClassifier,
    "gillet": GilletClassifier,
    "llm": LLMClassifier,
}
_CLASSES: dict[str, type[HibridgeEstimator]] = {c.__name__: c for c in (
    SpeakGateNet, BehaviourNet, MajorityClassifier, PriorClassifier, LogRegClassifier,
    SparseLogRegClassifier, BoostingClassifier, MLPEnsembleClassifier, GilletClassifier,
    LLMClassifier)}


#: The names and classes hibridge itself defines: an extension replaces one only on purpose.
BUILTIN_NAMES: frozenset[str] = frozenset(REGISTRY)
_BUILTIN_CLASSES: frozenset[str] = frozenset(_CLASSES)


def estimator_names() -> tuple[str, ...]:
    """Every registered name (gate, the six, the baselines, then extensions and the installed
    plugins' names, read from their entry points without importing them)."""
    return (*REGISTRY, *(n for n in _plugin_points() if n not in REGISTRY))


def baseline_names() -> tuple[str, ...]:
    """Registered names that are neither the gate nor a proposed model (the installed
    plugins' included, listed without importing them)."""
    return tuple(n for n in estimator_names() if n != GATE and n not in PROPOSED)


#: Words ``--baselines`` reads as keywords, so no estimator can be named by them.
_KEYWORDS = frozenset({"all", "none", "offline"})


def register_estimator(name: str, factory: EstimatorFactory, *, replace: bool = False) -> None:
    """Add an estimator under ``name`` (or replace an extension's), for this process:
    ``make_estimator``, ``load_estimator`` and ``run_protocol`` then accept it (the
    ``hibridge`` commands and their worker processes import hibridge afresh: an installed
    package declares it as a ``hibridge.estimators`` entry point for them). It must
    return a fitted-on-demand estimator following the contract (a :class:`HibridgeEstimator`
    subclass is simplest). Refused with a ConfigError, before anything is registered: a blank
    name (or one with a comma or a space, or a keyword of ``--baselines``: all, none,
    offline; ``--baselines`` could not name it), a factory
    that is not callable, and a built-in name or class name unless ``replace=True``."""
    if not isinstance(name, str) or not name.strip() or "," in name or \
            any(c.isspace() for c in name) or name.lower() in _KEYWORDS:
        raise ConfigError(f"register_estimator: the name must be a non-blank string without "
                          f"commas or spaces and not all, none or offline (what --baselines "
                          f"lists), got {name!r}")
    if not callable(factory):
        raise ConfigError(f"register_estimator({name!r}): the factory must be callable "
                          f"(factory(**hyperparameters) -> an estimator), got "
                          f"{type(factory).__name__} {factory!r}")
    if name in BUILTIN_NAMES and not replace:
        raise ConfigError(f"register_estimator({name!r}): {name!r} is a built-in estimator; "
                          "choose another name, or pass replace=True to replace it")
    cls_name = factory.__name__ if isinstance(factory, type) else None
    if cls_name in _BUILTIN_CLASSES and _CLASSES[cls_name] is not factory and not replace:
        raise ConfigError(f"register_estimator({name!r}): the class name {cls_name} is a "
                          "built-in estimator's, and load_estimator finds a saved estimator's "
                          "class by its name; rename the class, or pass replace=True")
    REGISTRY[name] = factory
    if cls_name is not None:
        _CLASSES[cls_name] = factory  # type: ignore[assignment]


#: The entry-point group an installed package registers its estimators in, so that every
#: process finds them (a ``register_estimator`` call lives only in the process that made it,
#: and ``hibridge evaluate`` and its worker processes import hibridge afresh).
ENTRY_POINT_GROUP = "hibridge.estimators"
_plugins_loaded = False


@functools.cache
def _plugin_points() -> dict[str, Any]:
    """The ``hibridge.estimators`` entry points by name, a built-in's name left out (a plugin
    may not replace one; :func:`load_plugins` says so). Read once per process: scanning the
    installed packages' metadata takes milliseconds, and every model construction that
    resolves its parameters lists the baseline names (a package installed later is found by
    the next process, as a worker or a new command is)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)
            if ep.name not in BUILTIN_NAMES}


def _load_plugin(ep: Any) -> None:
    """Import one entry point and register its factory (a ConfigError naming the entry point
    and what to do when it fails to import or is no factory)."""
    dist = getattr(getattr(ep, "dist", None), "name", None) or "an installed package"
    where = f"entry point {ep.name} = {ep.value} (group {ENTRY_POINT_GROUP}, from {dist})"
    if ep.name in BUILTIN_NAMES:
        raise ConfigError(f"{where} names the built-in estimator {ep.name!r}, which a "
                          "plugin may not replace; rename it in that package's "
                          "pyproject.toml, or uninstall it")
    try:
        factory = ep.load()
    except Exception as e:  # any error of a foreign module's import
        raise ConfigError(f"{where} failed to import ({type(e).__name__}: {e}); install "
                          f"what it needs, fix it, or uninstall {dist}") from e
    try:
        register_estimator(ep.name, factory)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from e


def _plugin_class(cls_name: str) -> type[HibridgeEstimator] | None:
    """The class ``cls_name`` of a saved estimator from the installed plugins: the entry
    points whose object has that name first (so another plugin that is broken does not stop
    it), then the others; None when no plugin defines it. A failing import is a ConfigError
    only when it is the entry point naming that class."""
    points = list(_plugin_points().values())
    named = [ep for ep in points if ep.value.rsplit(":", 1)[-1].rsplit(".", 1)[-1] == cls_name]
    for ep in named:
        if ep.name not in REGISTRY:
            _load_plugin(ep)
        if cls_name in _CLASSES:
            return _CLASSES[cls_name]
    for ep in points:
        if ep.name in REGISTRY or ep in named:
            continue
        try:
            _load_plugin(ep)
        except ConfigError:  # not the one asked for: it fails where it is used
            continue
        if cls_name in _CLASSES:
            return _CLASSES[cls_name]
    return None


def load_plugins() -> None:
    """Import and register every estimator of the ``hibridge.estimators`` entry points, once
    per process: a check that every installed plugin loads (``make_estimator`` and
    ``load_estimator`` import only the one they need, so a broken plugin fails only where it
    is used). A plugin that fails to import, is not callable or names a built-in estimator is
    a ConfigError naming the entry point and what to do; a name registered in this process
    already is left as it is."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in REGISTRY or ep.name in BUILTIN_NAMES:
            _load_plugin(ep)
    _plugins_loaded = True


def make_estimator(name: str, **hyperparameters: Any) -> HibridgeEstimator:
    """A fresh, unfitted estimator by registry name, e.g.
    ``make_estimator("flat-bayesian", max_epochs=20)``. An unknown hyperparameter is a
    :class:`ParameterError` (a ValueError, as ``set_params`` raises)."""
    if name not in REGISTRY and name in (points := _plugin_points()):
        _load_plugin(points[name])
    try:
        factory = REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown model {name!r}; choose one of {', '.join(REGISTRY)} (or "
                          f"register it: register_estimator, or the {ENTRY_POINT_GROUP} entry "
                          "point)") from None
    try:
        return factory(**hyperparameters)
    except TypeError as e:  # ours (a ParameterError) or a factory's "unexpected keyword"
        raise ParameterError(f"{name}: {e}") from None


def hyperparameters_for(name: str, sections: Mapping[str, Mapping[str, Any]] | None
                        ) -> dict[str, Any]:
    """The hyperparameters of estimator ``name`` from the sections of a params file: the gate
    gets ``gate``; a proposed model ``behaviour`` then its own section (more specific wins); a
    baseline its own section."""
    sections = sections or {}
    if name == GATE:
        return dict(sections.get(GATE, {}))
    if name in PROPOSED or name.endswith(("-deterministic", "-bayesian")):
        return {**sections.get("behaviour", {}), **sections.get(name, {})}
    return dict(sections.get(name, {}))


def _params_from_json(params: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in params.items():
        out[k] = Hierarchy.from_dict(v["hierarchy"]) if isinstance(v, dict) and \
            set(v) == {"hierarchy"} else v
    return out


def load_estimator(directory: str | Path) -> HibridgeEstimator:
    """Read an estimator written by ``save``; a damaged or foreign directory is a BundleError."""
    from hibridge.baselines import load_baseline
    from hibridge.models import load_model

    d = Path(directory)
    cfg = read_estimator_config(d)
    cls = _CLASSES.get(str(cfg.get("class"))) or _plugin_class(str(cfg.get("class")))
    if cls is None:
        raise BundleError(f"{d}: unknown estimator class {cfg.get('class')!r} (written by "
                          "another hibridge version, or an extension that is not registered)")
    where = d / ESTIMATOR_FILE
    params, validation = cfg.get("params", {}), cfg.get("validation")
    if not isinstance(params, Mapping) or not (validation is None
                                               or isinstance(validation, Mapping)):
        raise BundleError(f"{where}: damaged estimator config (params or validation is not "
                          "a mapping); retrain it")
    # the columns of predict_proba are the class's classes: a file recording other ones was
    # written for another class order, and its probabilities would land in the wrong columns
    if cfg.get("classes") != list(cls.classes):
        raise BundleError(f"{where}: the recorded classes {cfg.get('classes')!r} are not "
                          f"{cls.__name__}'s ({', '.join(cls.classes)}); retrain it")
    try:
        est = cls(**_params_from_json(params))
        std = Standardizer.from_dict(cfg["standardizer"])
    except (TypeError, KeyError, ValueError, HibridgeError) as e:
        raise BundleError(f"{where}: damaged estimator config ({e}); retrain it") from e
    kind = str(cfg.get("engine_kind"))
    load_one = load_baseline if kind.endswith("baseline") else load_model
    if kind.startswith("ensemble:"):
        from hibridge.estimators.ensemble import EnsembleEngine

        engine: Any = EnsembleEngine.load(d / ENGINE_DIR, load_one)
    else:
        engine = load_one(d / ENGINE_DIR)
    adopt_engine_hierarchy(est, engine, where)
    if hasattr(est, "resolved_params"):
        est.params_ = dict(getattr(engine, "params", {}) or est.resolved_params())
    return restore(est, engine, std, validation)


# -- fitting and scoring: the one training path ------------------------------------------------


@dataclass
class FitResult:
    """A fitted estimator, its test metrics (empty without test data), test-row arrays
    (``proba``/``p_speak``, ``entropy``, ``mutual_information``) and the fit time."""

    estimator: HibridgeEstimator
    metrics: dict[str, float] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = 0.0
    threshold: float | None = None


def score(estimator: HibridgeEstimator, X: Any, y: Any) -> tuple[dict[str, float],
                                                               dict[str, np.ndarray]]:
    """Metrics and per-row arrays of a fitted estimator on labelled rows: gate metrics for a
    gate, Hit@k + calibration (+ per-head accuracy with heads) for a behaviour model."""
    from hibridge.evaluation import metrics as M

    tags = estimator.hibridge_tags()
    pred = estimator.predict_uncertainty(X)
    yi = encode_labels(y, estimator.classes)
    if tags.task == "gate":
        p = pred.proba[:, 1]
        return (M.gate_metrics(p, yi, estimator.threshold_),  # type: ignore[attr-defined]
                {"p_speak": p})
    metrics = M.behaviour_metrics(pred.proba, yi)
    arrays = {"proba": pred.proba, "entropy": pred.entropy}
    if tags.bayesian:
        arrays["mutual_information"] = pred.mutual_information
    if tags.has_heads:
        hierarchy = estimator.hierarchy  # type: ignore[attr-defined]
        for head, acc in M.head_accuracy(pred.head_proba, yi, hierarchy).items():
            metrics[f"head_acc:{head}"] = acc
    return metrics, arrays


def fit_and_score(estimator: HibridgeEstimator, X_train: Any, y_train: Any,
                  X_test: Any = None, y_test: Any = None, *,
                  progress: ProgressCallback | None = None) -> FitResult:
    """Fit on the training rows (the estimator makes its grouped early-stopping split) and,
    when test rows are given, score on them. Used by ``hibridge train``, the protocol and the
    tuner, so all three train a model the same way."""
    t0 = time.perf_counter()
    estimator.fit(X_train, y_train, progress=progress)
    result = FitResult(estimator)
    if X_test is not None and y_test is not None and len(y_test):
        result.metrics, result.arrays = score(estimator, X_test, y_test)
    if estimator.hibridge_tags().task == "gate":
        result.threshold = float(estimator.threshold_)  # type: ignore[attr-defined]
    result.seconds = time.perf_counter() - t0
    return result


__all__ = [
    "ENTRY_POINT_GROUP", "OFFLINE_BASELINES", "PROPOSED", "REGISTRY", "BehaviourNet",
    "BoostingClassifier", "DecisionBatch", "FitResult", "GilletClassifier", "HibridgeEstimator",
    "LLMClassifier", "LogRegClassifier", "MLPEnsembleClassifier", "MajorityClassifier",
    "NotFittedError", "ParameterError", "PriorClassifier", "SpeakGateNet", "Tags", "as_batch",
    "baseline_names", "behaviour_frame", "bounded_threads", "decision_batch", "estimator_names",
    "fit_and_score", "gate_frame", "hyperparameters_for", "load_estimator", "load_plugins",
    "make_estimator", "register_estimator", "score",
]
