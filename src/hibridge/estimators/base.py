"""The one estimator contract every hibridge model follows (gate, the six, every baseline).

Like scikit-learn's classifiers: hyperparameters are constructor arguments (``get_params`` /
``set_params``, so ``sklearn.base.clone`` works), ``fit(X, y)`` takes raw decision points and
string labels, ``classes_`` fixes the column order of ``predict_proba``, ``predict`` returns
labels, learned state ends in ``_``. One extra method, ``predict_uncertainty``, returns the
probabilities with entropy, mutual information and per-head probabilities. Capability tags
(:class:`Tags`) tell the protocol, the tuner and the explainer what a model can do, so none of
them looks at a model's name.

Inside, an estimator owns a :class:`~hibridge.features.Standardizer` fitted on its training
rows, makes its early-stopping split itself (grouped by conversation when the input carries the
conversation key, with the one splitter :func:`hibridge.evaluation.splits.train_validation_split`)
and drives an *engine*: the tensor-level model that works on standardised rows and label indices
(``hibridge.models`` and ``hibridge.baselines``).
"""

from __future__ import annotations

import inspect
import json
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.exceptions import NotFittedError as _SkNotFitted

from hibridge import __version__
from hibridge._atomic import atomic_write_text
from hibridge._json import plain
from hibridge._seeds import seed_problem
from hibridge.errors import (
    BundleDamagedError,
    BundleError,
    ConfigError,
    DataError,
    HyperparameterError,
)
from hibridge.estimators.frames import DecisionBatch, as_batch, encode_labels
from hibridge.evaluation.splits import split_unit, train_validation_split
from hibridge.features import FEATURE_NAMES, N_FEATURES, Standardizer
from hibridge.models.base import Prediction, entropy
from hibridge.models.training import bounded_threads
from hibridge.progress import ProgressCallback

ESTIMATOR_FILE = "estimator.json"
ENGINE_DIR = "engine"
FORMAT_NAME = "hibridge-estimator"
FORMAT_VERSION = 1
VAL_UNITS: tuple[str, ...] = ("conversation", "turn")
#: Rows an ensemble always fits on: each member then keeps at least 2 of them to train on
#: (its held-out fold is at most half of them; with fewer it may work, as the labels fall).
MIN_ENSEMBLE_ROWS = 4


class NotFittedError(_SkNotFitted, ConfigError):
    """Predicting with an estimator that has not been fitted (scikit-learn's error, and a
    hibridge error so the CLI renders it as a message)."""


class ParameterError(ConfigError, TypeError, ValueError):
    """An estimator was given a hyperparameter it does not have (a TypeError, as Python
    raises for unknown keyword arguments, a ValueError, as scikit-learn's ``set_params``
    raises, and a ConfigError the CLI renders)."""


@dataclass(frozen=True)
class Tags:
    """What an estimator can do; read instead of its name.

    ``task``: ``"behaviour"`` (the 10 joint classes) or ``"gate"`` (SILENT/SPEAK);
    ``bayesian``: its mutual information is epistemic uncertainty;
    ``has_heads``: a hierarchy with more than one head (per-head accuracy is meaningful);
    ``needs_text``: it reads the conversations, so ``fit``/``predict`` need a DecisionBatch
    carrying the dataset; ``calibrated``: its probabilities are probabilities (not ranks)."""

    task: str = "behaviour"
    bayesian: bool = False
    has_heads: bool = False
    needs_text: bool = False
    calibrated: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "bayesian": self.bayesian, "has_heads": self.has_heads,
                "needs_text": self.needs_text, "calibrated": self.calibrated}


def with_parameters(params: Mapping[str, Any]) -> Any:
    """Class decorator: an ``__init__`` taking exactly ``params`` (keyword, with defaults) and
    storing each unchanged, with a real signature (scikit-learn reads it; so do ``help`` and
    IDEs). Generated because the networks have ~30 hyperparameters defined once in
    ``hibridge.models.params``."""
    names = tuple(params)

    def decorate(cls: type) -> type:
        def __init__(self: Any, **kwargs: Any) -> None:
            unknown = [k for k in kwargs if k not in params]
            if unknown:
                raise ParameterError(f"{cls.__name__}() got unexpected hyperparameter(s) "
                                f"{', '.join(unknown)}; allowed: {', '.join(names)}")
            for k, default in params.items():
                setattr(self, k, kwargs.get(k, default))

        sig = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        sig += [inspect.Parameter(k, inspect.Parameter.KEYWORD_ONLY, default=v)
                for k, v in params.items()]
        __init__.__signature__ = inspect.Signature(sig)  # type: ignore[attr-defined]
        __init__.__doc__ = f"Hyperparameters: {', '.join(names)}."
        __init__.__qualname__ = f"{cls.__name__}.__init__"
        cls.__init__ = __init__  # type: ignore[misc]
        cls._parameter_defaults = dict(params)  # type: ignore[attr-defined]
        return cls

    return decorate


def standardizer_for(params: Mapping[str, Any]) -> Standardizer:
    """An unfitted standardiser for the input keys of ``params``: ``recency`` (1 = every
    window turn weighted alike), ``participation`` (append the participation summaries),
    ``log_seconds`` (seconds z-scored after a log1p) and ``last_turn`` (append the last turn's
    grouped flags); a missing key is the paper's plain input."""
    return Standardizer(float(params.get("recency", 1.0)),
                        participation=bool(params.get("participation", False)),
                        log_seconds=bool(params.get("log_seconds", False)),
                        last_turn=bool(params.get("last_turn", False)))


class MemberProgress:
    """The progress of one ensemble member under its own task name (``<task> member 2/5``):
    with one shared name, progress would read "done" after the first member and then stay
    silent while the others train."""

    def __init__(self, progress: ProgressCallback, member: int, n_members: int):
        self.progress = progress
        self.suffix = f" member {member}/{n_members}"

    def __call__(self, task: str, done: int, total: int) -> None:
        self.progress(task + self.suffix, done, total)

    def detail(self, task: str, text: str) -> None:
        detail = getattr(self.progress, "detail", None)
        if detail is not None:
            detail(task + self.suffix, text)


class HibridgeEstimator(ClassifierMixin, BaseEstimator):
    """Base of every estimator (module docstring). Subclasses set ``classes`` / ``tags`` and
    implement ``_make_engine`` (and, for an unusual engine, the ``_engine_*`` hooks)."""

    #: class labels in ``predict_proba`` column order
    classes: ClassVar[tuple[str, ...]] = ()
    tags: ClassVar[Tags] = Tags()
    #: filled by ``with_parameters``
    _parameter_defaults: ClassVar[dict[str, Any]] = {}

    # -- scikit-learn plumbing -----------------------------------------------------------

    def set_params(self, **params: Any) -> HibridgeEstimator:
        """scikit-learn's ``set_params``; an unknown name is a :class:`ParameterError` listing
        the allowed ones (scikit-learn's own is a bare ValueError the CLI cannot render)."""
        valid = self.get_params(deep=True)
        unknown = [k for k in params if k.split("__", 1)[0] not in valid]
        if unknown:
            raise ParameterError(f"{type(self).__name__}.set_params() got unexpected "
                                 f"hyperparameter(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(self.get_params(deep=False))}")
        return super().set_params(**params)

    def __sklearn_tags__(self) -> Any:
        t = super().__sklearn_tags__()
        t.input_tags.allow_nan = False
        return t

    @property
    def name(self) -> str:
        """Registry name of this estimator (e.g. ``addressee-first-bayesian``)."""
        return type(self).__name__

    def hibridge_tags(self) -> Tags:
        return self.tags

    def _check_fitted(self) -> None:
        if not hasattr(self, "engine_"):
            raise NotFittedError(f"this {self.name} estimator is not fitted; call fit(X, y) "
                                 "or load it first")

    @property
    def n_threads_(self) -> int | None:
        return getattr(self, "n_threads", 1)

    # -- engine hooks --------------------------------------------------------------------

    def _make_engine(self, seed: int) -> Any:  # pragma: no cover - every subclass overrides
        raise TypeError(f"{type(self).__name__} does not define its engine")

    def _engine_fit(self, engine: Any, Xs: np.ndarray, y: np.ndarray, Xv: np.ndarray | None,
                    yv: np.ndarray | None, batch: DecisionBatch,
                    progress: ProgressCallback | None) -> None:
        engine.fit(Xs, y, X_val=Xv, y_val=yv, progress=progress)

    def _engine_predict(self, engine: Any, Xs: np.ndarray, batch: DecisionBatch) -> Prediction:
        return engine.predict(Xs)

    # -- fitting -------------------------------------------------------------------------

    def _check_input(self, X: Any) -> DecisionBatch:
        batch = as_batch(X)
        if not np.isfinite(batch.X).all():
            bad = int((~np.isfinite(batch.X)).any(axis=1).sum())
            raise DataError(f"{self.name}: {bad} row(s) of the features contain NaN or infinite "
                            "values")
        if self.tags.needs_text and batch.dataset is None:
            raise DataError(f"{self.name} reads the conversations: pass a DecisionBatch with the "
                            "dataset (hibridge.estimators.decision_batch(table)), not a bare "
                            "feature frame")
        return batch

    def _validation_split(self, y: np.ndarray, batch: DecisionBatch, fraction: float,
                          seed: int) -> tuple[np.ndarray, np.ndarray]:
        groups = batch.groups
        if self._val_unit() == "turn" or groups is None:
            return train_validation_split(y, None, fraction, seed, "turn")
        return train_validation_split(y, groups, fraction, seed, "conversation")

    def _fraction(self) -> float:
        return 0.2

    #: The hyperparameters every estimator shares, checked by :meth:`_check_common_params`
    #: only (an engine's own value checks leave them alone).
    COMMON_PARAMS: ClassVar[tuple[str, ...]] = ("seed", "n_threads", "val_unit")

    def _val_unit(self) -> str:
        """What the validation rows are drawn by (checked by :meth:`_check_common_params`):
        ``conversation`` (grouped, when the input carries the key) or ``turn``."""
        return str(getattr(self, "val_unit", "conversation"))

    def check_params(self) -> None:
        """Refuse bad hyperparameter values now, as ``fit`` would before any work (the tuner
        checks a study's fixed values so, instead of failing every trial)."""
        self._check_common_params()

    def _check_common_params(self) -> None:
        """The hyperparameters every estimator shares, checked before anything is fitted: a
        ``seed`` of ``"x"`` or -1 would otherwise fail deep in the first split as a ValueError,
        and ``n_threads=0`` would be silently read as one thread."""
        problem = seed_problem(getattr(self, "seed", 0), maximum=None)
        if problem is not None:
            raise HyperparameterError(f"{self.name}: seed {problem}")
        threads = getattr(self, "n_threads", 1)
        if threads is not None and (isinstance(threads, bool)
                                    or not isinstance(threads, numbers.Integral)
                                    or threads < 1):
            raise HyperparameterError(f"{self.name}: n_threads must be an integer >= 1 or "
                                      f"None (no bound), got {threads!r}")
        # checked here, not where the single-engine split reads it: an ensemble's member
        # splits read it too, and took a misspelt unit for turn-level validation
        unit = getattr(self, "val_unit", "conversation")
        if unit not in VAL_UNITS:
            raise HyperparameterError(f"{self.name}: val_unit must be one of "
                                      f"{', '.join(VAL_UNITS)}, got {unit!r}")

    def _forget_fit(self) -> None:
        """Drop every learned attribute (``*_``) of an earlier fit, so a refit that fails
        leaves an unfitted estimator (NotFittedError), never the old engine behind the new
        standardiser."""
        for k in [k for k in vars(self) if k.endswith("_") and not k.startswith("_")]:
            delattr(self, k)

    def fit(self, X: Any, y: Any, progress: ProgressCallback | None = None
            ) -> HibridgeEstimator:
        """Fit on raw decision points ``X`` and string labels ``y`` (see ``classes``)."""
        self._forget_fit()
        try:
            return self._fit(X, y, progress)
        except BaseException:
            self._forget_fit()  # nor the partial state of this one (``params_``, ...)
            raise

    def _fit(self, X: Any, y: Any, progress: ProgressCallback | None) -> HibridgeEstimator:
        self._check_common_params()
        batch = self._check_input(X)
        yi = encode_labels(y, self.classes)
        if len(yi) != len(batch):
            raise DataError(f"{self.name}: X has {len(batch)} rows but y has {len(yi)}")
        if len(yi) < 2:
            raise DataError(f"{self.name}: needs at least 2 training rows, got {len(yi)}")
        if self.hibridge_tags().task == "gate" and len(np.unique(yi)) < 2:
            only = self.classes[int(yi[0])]
            raise DataError(
                f"{self.name}: every one of the {len(yi)} training decision points is "
                f"{only!r}, so the gate cannot learn when the robot "
                f"{'stays silent' if only == 'SPEAK' else 'speaks'}; train on conversations "
                f"where the robot both speaks and lets a human turn pass")
        with bounded_threads(self.n_threads_):
            std = self._standardizer().fit(batch.X)
            Xs = std.transform(batch.X)
            self.standardizer_ = std
            engine, val, oof, unit = self._fit_engines(Xs, yi, batch, progress)
            restore(self, engine, std)  # the fitted attributes, as a load sets them
            members = self._n_members()
            self.validation_ = {"rows": int(len(val)), "members": members,
                                "train_rows": int(len(yi) - len(val) if members <= 1
                                                  else len(yi)),
                                "unit": unit,  # the one the splits really have
                                **self._validation_metric(oof, yi[val])}
        return self

    def _n_members(self) -> int:
        return 1

    def _standardizer(self) -> Standardizer:
        """An unfitted standardiser with the inputs of this estimator's parameters
        (:func:`standardizer_for`)."""
        resolved = getattr(self, "resolved_params", None)
        return standardizer_for(resolved() if resolved else {})

    def _prior_mix(self) -> bool:
        return False

    def _linear_mix(self) -> bool:
        return False

    def _tail_keep(self) -> int:
        return 0

    def _fit_engines(self, Xs: np.ndarray, yi: np.ndarray, batch: DecisionBatch,
                     progress: ProgressCallback | None
                     ) -> tuple[Any, np.ndarray, np.ndarray | None, str]:
        """(engine, validation positions, their out-of-sample probabilities, the validation
        unit the splits have). One engine on one grouped split, or an ensemble of
        ``_n_members()`` engines each validated on its own fold
        (``hibridge.estimators.ensemble``)."""
        from hibridge.estimators.ensemble import (
            EnsembleEngine,
            fit_mixture,
            fit_tail,
            member_splits,
            mix,
            smoothed_prior,
            tail,
        )

        seed = int(getattr(self, "seed", 0))
        k = self._n_members()
        if k <= 1:
            tr, va = self._validation_split(yi, batch, self._fraction(), seed)
            if len(va) == 0 or len(tr) < 2:
                tr, va = np.arange(len(yi)), np.zeros(0, dtype=np.int64)
            splits, seeds = [(tr, va)], [seed]
        else:
            grouped = batch.groups is not None and self._val_unit() == "conversation"
            splits = member_splits(yi, batch.groups if grouped else None, k, seed)
            seeds = [seed + 7919 * m for m in range(k)]
            if min(len(tr) for tr, _ in splits) < 2:  # else the engine's "got 1" is of a part
                raise DataError(f"{self.name}: each of its {k} ensemble members holds out rows "
                                f"for validation, so it needs at least {MIN_ENSEMBLE_ROWS} "
                                f"training rows, got {len(yi)} (n_members=1 trains on all)")
        members, val_rows, oof = [], [], []
        for m, ((tr, va), s) in enumerate(zip(splits, seeds, strict=True)):
            engine = self._make_engine(s)
            self._bind_engine(engine)
            member_progress = (progress if progress is None or k <= 1
                               else MemberProgress(progress, m + 1, k))
            self._engine_fit(engine, Xs[tr], yi[tr], Xs[va] if len(va) else None,
                             yi[va] if len(va) else None, batch[tr], member_progress)
            members.append(engine)
            if len(va) and not self.tags.needs_text:
                val_rows.append(va)
                oof.append(self._engine_predict(engine, Xs[va], batch[va]).proba)
        val = np.concatenate(val_rows) if val_rows else np.zeros(0, dtype=np.int64)
        proba = np.concatenate(oof) if oof else None
        unit = split_unit(batch.groups, splits)
        keep = self._tail_keep()
        if k <= 1 and not self._prior_mix() and not self._linear_mix() and keep <= 0:
            return members[0], val, proba, unit
        linear, lin_oof = self._fit_linear(Xs, yi, splits, seeds, progress)
        counts = np.bincount(yi, minlength=len(self.classes)).astype(np.float64)
        prior = counts / counts.sum()
        b, a = fit_mixture(proba, yi[val], prior if self._prior_mix() else None, lin_oof) \
            if proba is not None else (0.0, 0.0)
        t, tail_prior = 0.0, smoothed_prior(counts)
        if proba is not None:
            proba = mix(proba, prior, a, lin_oof, b)
            if keep > 0:
                proba = proba / proba.sum(axis=1, keepdims=True)
                t = fit_tail(proba, yi[val], tail_prior, keep)
                proba = tail(proba, tail_prior, keep, t)
        ens = EnsembleEngine(members, prior, a, linear if b > 0 else (), b,
                             keep if t > 0 else 0, t, tail_prior if t > 0 else None)
        return ens, val, proba, unit

    def _fit_linear(self, Xs: np.ndarray, yi: np.ndarray,
                    splits: Sequence[tuple[np.ndarray, np.ndarray]], seeds: Sequence[int],
                    progress: ProgressCallback | None
                    ) -> tuple[list[Any], np.ndarray | None]:
        """``linear_mix``: an L1 logistic regression beside each member, fitted on the member's
        training part; (the fits, their predictions on the members' validation rows)."""
        if not self._linear_mix():
            return [], None
        from hibridge.baselines.classic import SparseLogRegBaseline

        n = len(self.classes)
        if n > 10:  # the linear engine scores at most the 10 joint classes
            raise ConfigError(f"{self.name}: linear_mix needs at most 10 classes, not {n}")
        fits, oof = [], []
        for i, ((tr, va), s) in enumerate(zip(splits, seeds, strict=True)):
            fit = SparseLogRegBaseline(seed=s).fit(Xs[tr], yi[tr])
            fits.append(fit)
            if len(va):
                oof.append(fit.predict_proba(Xs[va])[:, :n])
            if progress:
                progress(f"{self.name} linear expert", i + 1, len(splits))
        return fits, (np.concatenate(oof) if oof else None)

    def _validation_metric(self, proba: np.ndarray | None, yv: np.ndarray) -> dict[str, float]:
        """The early-stopping rows' score, for people (out-of-sample for every member):
        Hit@1 (behaviour) or balanced accuracy (gate); empty without validation rows."""
        if proba is None or len(yv) == 0:
            return {}
        from hibridge.evaluation import metrics as M

        if self.tags.task == "gate":
            t = float(getattr(self, "threshold", 0.5))
            return {"balanced_accuracy": M.balanced_accuracy(yv, M.speaks(proba[:, 1], t))}
        return {"hit@1": M.hit_at_k(proba, yv, 1)}

    def _bind_engine(self, engine: Any) -> None:
        """Hook for engines that need the fitted standardiser (Gillet reads raw seconds)."""

    # -- prediction ----------------------------------------------------------------------

    def _transform(self, X: Any) -> tuple[np.ndarray, DecisionBatch]:
        self._check_fitted()
        batch = self._check_input(X)
        return self.standardizer_.transform(batch.X), batch

    def predict_uncertainty(self, X: Any) -> Prediction:
        """Probabilities (columns in ``classes_`` order) with predictive entropy, mutual
        information (0 unless Bayesian) and per-head probabilities, entropies and MI."""
        Xs, batch = self._transform(X)
        with bounded_threads(self.n_threads_):
            return self._engine_predict(self.engine_, Xs, batch)

    def predict_proba(self, X: Any) -> np.ndarray:
        """(n, len(classes_)) probabilities; rows sum to 1."""
        return self.predict_uncertainty(X).proba

    def predict(self, X: Any) -> np.ndarray:
        """The most probable label per row (ties: the earlier class)."""
        proba = self.predict_proba(X)
        return self.classes_[np.argmax(proba, axis=1)]

    def head_proba(self, X: Any) -> dict[str, np.ndarray]:
        """Per-head conditional probabilities (a flat model: its root head)."""
        return self.predict_uncertainty(X).head_proba

    # -- persistence ---------------------------------------------------------------------

    def _json_params(self) -> dict[str, Any]:
        """The hyperparameters as JSON values: a Hierarchy as its description, NumPy scalars
        and arrays as plain Python values (what GridSearchCV hands back from its grids)."""
        from hibridge.taxonomy import Hierarchy

        out = {}
        for k, v in self.get_params(deep=False).items():
            out[k] = {"hierarchy": v.to_dict()} if isinstance(v, Hierarchy) else plain(v)
        return out

    def _engine_kind(self) -> str:
        """What ``load_estimator`` reads the engine back with, from the engine itself (an
        extension wrapping a baseline engine was saved as ``model`` and could not be loaded):
        ``baseline`` or ``model``, ``ensemble:`` before it for an ensemble. An engine neither
        can read is refused, before anything is written."""
        from hibridge.baselines import FlatBaseline
        from hibridge.estimators.ensemble import EnsembleEngine
        from hibridge.models.base import BehaviourModel
        from hibridge.models.gate import SpeakGate

        ens = isinstance(self.engine_, EnsembleEngine)
        one = self.engine_.members[0] if ens else self.engine_
        if isinstance(one, FlatBaseline):
            kind = "baseline"
        elif isinstance(one, BehaviourModel | SpeakGate):
            kind = "model"
        else:
            raise ConfigError(f"{self.name}: cannot save an engine of type "
                              f"{type(one).__name__}: load_estimator reads back hibridge "
                              "models and baselines only (hibridge.baselines.FlatBaseline)")
        return f"ensemble:{kind}" if ens else kind

    def save(self, directory: str | Path) -> None:
        """Write the estimator atomically: ``estimator.json`` (format, class, hyperparameters,
        classes, standardiser, checksums) + ``engine/`` (tensors, never a pickle)."""
        from hibridge.models.persistence import atomic_directory, sha256_file, sha256_json

        self._check_fitted()
        kind = self._engine_kind()
        d = Path(directory)
        with atomic_directory(d) as tmp:
            self.engine_.save(tmp / ENGINE_DIR)
            engine_files = {p.relative_to(tmp).as_posix(): sha256_file(p)
                            for p in sorted((tmp / ENGINE_DIR).rglob("*")) if p.is_file()}
            cfg = {"class": type(self).__name__, "hibridge_version": __version__,
                   "params": self._json_params(), "classes": list(self.classes),
                   "tags": self.tags.to_dict(), "engine_kind": kind,
                   "standardizer": self.standardizer_.to_dict(),
                   "validation": getattr(self, "validation_", None),
                   "engine_files": engine_files}
            doc = {"format": f"{FORMAT_NAME}/{FORMAT_VERSION}", "config": cfg,
                   "config_sha256": sha256_json(cfg)}
            # not sorted: a user hierarchy's children keep their order (that of its heads'
            # columns); the checksum is of the canonical (sorted) form either way
            atomic_write_text(tmp / ESTIMATOR_FILE, json.dumps(doc, indent=2,
                                                               allow_nan=True) + "\n")


def read_estimator_config(directory: Path) -> dict[str, Any]:
    """The verified config of a saved estimator (format, checksums of it and its engine)."""
    from hibridge.models.persistence import check_format, read_json, sha256_json, verify_files

    doc = read_json(directory / ESTIMATOR_FILE, "hibridge estimator")
    check_format(doc.get("format"), str(directory / ESTIMATOR_FILE), FORMAT_NAME, FORMAT_VERSION)
    cfg = doc.get("config")
    if not isinstance(cfg, dict) or sha256_json(cfg) != doc.get("config_sha256"):
        raise BundleDamagedError(f"{directory} was modified: checksum mismatch for "
                                 f"{ESTIMATOR_FILE}")
    verify_files(directory, cfg.get("engine_files"))
    return cfg


def restore(est: HibridgeEstimator, engine: Any, standardizer: Standardizer,
            validation: Mapping[str, Any] | None = None) -> HibridgeEstimator:
    """Attach a loaded engine and standardiser: the estimator is then fitted."""
    est.standardizer_ = standardizer
    est._bind_engine(engine)
    est.engine_ = engine
    est.classes_ = np.asarray(est.classes, dtype=object)
    est.n_features_in_ = N_FEATURES
    est.feature_names_in_ = np.asarray(FEATURE_NAMES, dtype=object)
    if validation is not None:
        est.validation_ = dict(validation)
    return est


def adopt_engine_hierarchy(est: HibridgeEstimator, engine: Any, where: str | Path) -> None:
    """Give a loaded estimator its engine's hierarchy, which is the one the engine was
    trained with (its heads' columns follow its children's order): the structure saved
    beside it may list the same tree's children in another order (files written before
    this version sorted them by name). A tree whose nodes differ is not the same model, and
    an engine whose classes are not in the estimator's column order was trained by an
    earlier version over other classes than its paths name (a tree listing its leaves in
    another order): both are refused."""
    member = engine.members[0] if hasattr(engine, "members") else engine
    trained = getattr(member, "hierarchy", None)
    if trained is None or not hasattr(est, "hierarchy"):
        return
    if tuple(trained.classes) != tuple(est.classes):
        raise BundleError(f"{where}: its engine's classes ({', '.join(trained.classes)}) are "
                          f"not in the order of {type(est).__name__}'s columns "
                          f"({', '.join(est.classes)}), so its paths were trained on other "
                          "classes than they name; retrain it")
    mine = est.hierarchy

    def tree(h: Any) -> dict[str, frozenset[str]]:
        return {n: frozenset(h.nodes[n].children) for n in h.internal_nodes}

    if tree(trained) != tree(mine):
        raise BundleError(f"{where}: its engine's hierarchy {trained.name!r} is another tree "
                          f"than the structure saved with it ({mine.name!r}); retrain it")
    if [(n, trained.nodes[n].children) for n in trained.internal_nodes] != \
            [(n, mine.nodes[n].children) for n in mine.internal_nodes]:
        est.structure = trained  # the same tree, in the order its heads' columns follow


def flat_prediction(proba: np.ndarray, head: str) -> Prediction:
    """A Prediction for a model without weight samples: entropy, zero MI, one head."""
    zeros = np.zeros(len(proba))
    return Prediction(proba=proba, entropy=entropy(proba), mutual_information=zeros,
                      head_proba={head: proba}, head_entropy={head: entropy(proba)},
                      head_mutual_information={head: zeros.copy()})
