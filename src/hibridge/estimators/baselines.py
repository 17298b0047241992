"""The baselines as estimators: majority, class prior, logistic regression (and its sparse twin
on the nets' own inputs), gradient boosting, a plain scikit-learn MLP ensemble, Gillet et al.'s
GNN and the LLM prompt baseline (paper Sec. 5.2).

Each wraps the engine of ``hibridge.baselines`` (which works on standardised rows and class
indices); its hyperparameters are the engine's ``defaults``, as constructor arguments.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, ClassVar

import numpy as np

from hibridge.baselines.classic import (
    BoostingBaseline,
    LogRegBaseline,
    MajorityBaseline,
    MLPEnsembleBaseline,
    PriorBaseline,
    SparseLogRegBaseline,
)
from hibridge.baselines.gillet import GilletGNN
from hibridge.errors import HyperparameterError
from hibridge.estimators.base import HibridgeEstimator, Tags, standardizer_for, with_parameters
from hibridge.estimators.frames import DecisionBatch
from hibridge.features import Standardizer
from hibridge.models.base import Prediction
from hibridge.models.params import coerce_value
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import JOINT_CLASSES

#: Above any integer setting a baseline's engine can take (an int64).
_LARGEST = 2**63


class BaselineEstimator(HibridgeEstimator):
    """Base of the baseline estimators: ``engine_class`` and its ``defaults``."""

    classes = JOINT_CLASSES
    engine_class: ClassVar[type] = MajorityBaseline
    baseline_name: ClassVar[str] = ""

    @property
    def name(self) -> str:
        return self.baseline_name

    def _engine_params(self) -> dict[str, Any]:
        """The engine's hyperparameters, each read as its default's kind (as params files are
        read: ``200.0`` for an int, ``"1e-3"`` for a float, since YAML 1.1 reads it as a
        string) and not negative (every default is >= 0), so ``C="big"`` or ``max_iter=-1``
        is a HyperparameterError naming the estimator, not a scikit-learn error from the engine."""
        out = {k: getattr(self, k) for k in self.engine_class.defaults}
        for k, default in self.engine_class.defaults.items():
            if k in self.COMMON_PARAMS:  # _check_common_params' (n_threads=None: no bound)
                continue
            if isinstance(default, bool):
                typ: type = bool
            elif isinstance(default, numbers.Integral):
                typ = int
            elif isinstance(default, numbers.Real):
                typ = float
            else:
                continue  # lists and strings: the engine checks them
            v = out[k]
            read = coerce_value(v, typ)
            bad = read is None or (typ is float and not (read >= 0 and math.isfinite(read))) \
                or (typ is int and not 0 <= read < _LARGEST)
            if bad:
                bound = " below 2**63" if typ is int else ""
                raise HyperparameterError(f"{self.name}: {k} must be a non-negative "
                                          f"{type(default).__name__}{bound} like its default "
                                          f"{default!r}, got {v!r}")
            out[k] = read
        return out

    def check_params(self) -> None:
        """The common checks and the engine's own: its values are read as
        :meth:`_engine_params` reads them, and the engine is built (Gillet's checks its
        widths, dropouts and rates)."""
        super().check_params()
        self._make_engine(0)

    def _make_engine(self, seed: int) -> Any:
        return self.engine_class(seed=int(seed), params=self._engine_params())

    def _engine_fit(self, engine: Any, Xs: np.ndarray, y: np.ndarray, Xv: np.ndarray | None,
                    yv: np.ndarray | None, batch: DecisionBatch,
                    progress: ProgressCallback | None) -> None:
        from sklearn.utils._param_validation import InvalidParameterError

        try:
            super()._engine_fit(engine, Xs, y, Xv, yv, batch, progress)
        except InvalidParameterError as e:  # a range scikit-learn knows (C > 0, ...)
            raise HyperparameterError(f"{self.name}: invalid hyperparameter: {e}") from e


def _baseline(engine_class: type, tags: Tags = Tags(), **extra: Any) -> Any:
    """A BaselineEstimator subclass whose hyperparameters are the engine's defaults."""
    params = {"seed": 0, "n_threads": 1, "val_unit": "conversation",
              **dict(engine_class.defaults), **extra}

    def decorate(cls: type) -> type:
        cls.engine_class = engine_class
        cls.baseline_name = engine_class.name
        cls.tags = tags
        return with_parameters(params)(cls)

    return decorate


@_baseline(MajorityBaseline)
class MajorityClassifier(BaselineEstimator):
    """Always the training majority class."""


@_baseline(PriorBaseline)
class PriorClassifier(BaselineEstimator):
    """The training class frequencies for every row."""


@_baseline(LogRegBaseline)
class LogRegClassifier(BaselineEstimator):
    """Multinomial logistic regression on the standardised features."""


@_baseline(SparseLogRegBaseline)
class SparseLogRegClassifier(BaselineEstimator):
    """L1 logistic regression on the inputs of the ``ours`` behaviour nets: the same
    standardiser (recency prior, participation summaries, last-turn flags, log seconds), so
    the only difference from the nets is the model (the ablation "no network")."""

    def _standardizer(self) -> Standardizer:
        from hibridge.models.params import preset_params

        return standardizer_for(preset_params("ours", "behaviour", "flat", "deterministic"))


@_baseline(BoostingBaseline)
class BoostingClassifier(BaselineEstimator):
    """Histogram gradient boosting with early stopping on the grouped validation split."""


@_baseline(MLPEnsembleBaseline)
class MLPEnsembleClassifier(BaselineEstimator):
    """The average of five scikit-learn MLPs (one hidden layer of 50) on the standardised
    features: a plain network ensemble without the proposed models' inputs or structure."""


@_baseline(GilletGNN)
class GilletClassifier(BaselineEstimator):
    """Gillet et al.'s graph network over the participant graph."""

    def _make_engine(self, seed: int) -> Any:
        return GilletGNN(seed=int(seed), params=self._engine_params())

    def _bind_engine(self, engine: Any) -> None:
        engine.standardizer = self.standardizer_   # raw seconds decide who is present


def _llm_defaults() -> dict[str, Any]:
    from hibridge.baselines.llm_baseline import LLMBaseline

    return dict(LLMBaseline.defaults)


class LLMClassifier(BaselineEstimator):
    """The paper's LLM prompt baseline; reads the conversations (``needs_text``) and an
    OpenAI-compatible endpoint from the environment. Its scores are ranks."""

    baseline_name = "llm"
    tags = Tags(needs_text=True, calibrated=False)

    def _make_engine(self, seed: int) -> Any:
        return _PendingLLM()

    def _engine_fit(self, engine: Any, Xs: np.ndarray, y: np.ndarray, Xv: np.ndarray | None,
                    yv: np.ndarray | None, batch: DecisionBatch,
                    progress: ProgressCallback | None) -> None:
        from hibridge.baselines.llm_baseline import make_llm_baseline_for

        params = {k: getattr(self, k) for k in _llm_defaults()}
        real = make_llm_baseline_for(batch.dataset, seed=int(self.seed), params=params)
        real.fit(None, y, keys=(batch.conversation_id, batch.after_turn))
        engine.real = real

    def _engine_predict(self, engine: Any, Xs: np.ndarray, batch: DecisionBatch) -> Prediction:
        return engine.real.predict(None, keys=(batch.conversation_id, batch.after_turn))

    def _validation_split(self, y: np.ndarray, batch: DecisionBatch, fraction: float,
                          seed: int) -> tuple[np.ndarray, np.ndarray]:
        return np.arange(len(y)), np.zeros(0, dtype=np.int64)   # no early stopping

    def _engine_kind(self) -> str:
        return "baseline"  # the LLM baseline built at fit time, held by _PendingLLM


class _PendingLLM:
    """Holds the LLM baseline built at fit time (it needs the fit's dataset)."""

    def __init__(self) -> None:
        self.real: Any = None

    def save(self, directory: Any) -> None:
        self.real.save(directory)


LLMClassifier = with_parameters({"seed": 0, "n_threads": 1, "val_unit": "conversation",
                                 **_llm_defaults()})(LLMClassifier)
