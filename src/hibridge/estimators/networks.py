"""The speak gate and the six behaviour networks as estimators.

``BehaviourNet(structure="addressee-first", bayesian=True, max_epochs=50)`` is one of the six
HiBRIDGE models (or any user-defined ``Hierarchy`` passed as ``structure``); ``SpeakGateNet`` is
the speak-or-silence gate. Every hyperparameter of ``hibridge.models.params`` is a constructor
argument; ``None`` means "the preset's value for this structure and inference" (``preset="ours"``
by default, ``"paper"`` for the paper's Appendix tables), resolved at ``fit`` time and kept in
``params_``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hibridge.errors import HyperparameterError
from hibridge.estimators.base import HibridgeEstimator, Tags, flat_prediction, with_parameters
from hibridge.estimators.frames import DecisionBatch
from hibridge.features import HUMAN_PERMUTATIONS
from hibridge.models.base import Prediction
from hibridge.models.params import (
    DEFAULT_PRESET,
    GATE_DEFAULTS,
    KEYS,
    check_consistent,
    preset_params,
    validate_params,
)
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import (
    GATE,
    GATE_CLASSES,
    JOINT_CLASSES,
    STRUCTURES,
    Hierarchy,
    builtin_hierarchy,
    in_joint_order,
    model_name,
)

_COMMON = {"preset": DEFAULT_PRESET, "seed": 0, "n_threads": 1, "val_unit": "conversation"}


def _overrides(est: Any, keys: Any) -> dict[str, Any]:
    return {k: getattr(est, k) for k in keys if getattr(est, k) is not None}


@with_parameters({"structure": "addressee-first", "bayesian": False, **_COMMON,
                  **{k: None for k in KEYS}})
class BehaviourNet(HibridgeEstimator):
    """A flat or hierarchical network (deterministic PyTorch or Bayesian Pyro) over the 10
    joint behaviour classes (see the module docstring)."""

    classes = JOINT_CLASSES

    def _structure_hierarchy(self) -> Hierarchy:
        """The ``structure`` argument as a Hierarchy, with its leaves in its own order."""
        s = self.structure
        if isinstance(s, Hierarchy):
            return s
        if isinstance(s, dict) and "hierarchy" in s:
            return Hierarchy.from_dict(s["hierarchy"])
        return builtin_hierarchy(str(s))

    @property
    def hierarchy(self) -> Hierarchy:
        """The hierarchy trained, its classes in ``classes`` order (the order of the label
        indices and of the ``predict_proba`` columns), whatever order the structure lists its
        leaves in; a ConfigError when its leaves are not the 10 joint classes."""
        return in_joint_order(self._structure_hierarchy())

    @property
    def inference(self) -> str:
        return "bayesian" if self.bayesian else "deterministic"

    @property
    def name(self) -> str:
        return model_name(self._structure_hierarchy().name, self.inference)

    @property
    def tags(self) -> Tags:  # type: ignore[override]
        return Tags(task="behaviour", bayesian=bool(self.bayesian),
                    has_heads=len(self._structure_hierarchy().internal_nodes) > 1)

    def _check_common_params(self) -> None:
        super()._check_common_params()
        if not isinstance(self.bayesian, bool | np.bool_):  # "no" would read as Bayesian
            raise HyperparameterError(f"{type(self).__name__}: bayesian must be True or False, "
                                      f"got "
                              f"{self.bayesian!r}")

    def resolved_params(self) -> dict[str, Any]:
        """The hyperparameters fit will use: the preset's defaults updated by every argument
        that is not None (checked: an out-of-range value is a HyperparameterError)."""
        h = self.hierarchy
        structure = h.name if h.name in STRUCTURES else None
        params = preset_params(self.preset, "behaviour", structure, self.inference)
        params.update(validate_params(_overrides(self, KEYS), params,
                                      f"hyperparameters of {self.name}"))
        check_consistent(params, f"hyperparameters of {self.name}")
        return params

    def _fraction(self) -> float:
        return float(self.resolved_params()["val_fraction"])

    def _make_engine(self, seed: int) -> Any:
        from hibridge.models import make_model

        self.params_ = self.resolved_params()
        return make_model(self.hierarchy, self.inference, self.params_, int(seed))

    def _n_members(self) -> int:
        return int(self.resolved_params()["n_members"])

    def _engine_fit(self, engine: Any, Xs: np.ndarray, y: np.ndarray, Xv: np.ndarray | None,
                    yv: np.ndarray | None, batch: DecisionBatch,
                    progress: ProgressCallback | None) -> None:
        views = None
        if self.params_.get("aug_permute"):  # the standardised rows with humans renumbered
            views = np.stack([self.standardizer_.transform(batch.X[:, perm])
                              for perm in HUMAN_PERMUTATIONS])
        extra = {} if views is None else {"views": views}
        engine.fit(Xs, y, X_val=Xv, y_val=yv, progress=progress, **extra)

    def _prior_mix(self) -> bool:
        return bool(self.resolved_params()["prior_mix"])

    def _linear_mix(self) -> bool:
        return bool(self.resolved_params().get("linear_mix", False))

    def _tail_keep(self) -> int:
        return int(self.resolved_params().get("tail_keep", 0))


def _checked_threshold(value: Any) -> float:
    """``threshold`` as a finite float, checked when it is used, because ``set_params`` may
    change it after fitting (``"x"`` or NaN made every row SILENT without a word). Outside
    [0, 1] it still means something: above 1 the robot never speaks (a listen-only robot, or a
    test that needs silence), below 0 it always does."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        t = float("nan")
    if isinstance(value, bool) or not np.isfinite(t):
        raise HyperparameterError(f"threshold must be a finite number (p(speak) at or above "
                                  f"it speaks), got {value!r}")
    return t


@with_parameters({"threshold": 0.5, **_COMMON, **{k: None for k in GATE_DEFAULTS}})
class SpeakGateNet(HibridgeEstimator):
    """p(the robot speaks next): a feed-forward net with a sigmoid output (paper Sec. 4.2).
    ``predict`` says SPEAK when p(speak) >= ``threshold``."""

    classes = GATE_CLASSES
    tags = Tags(task="gate")

    @property
    def name(self) -> str:
        return GATE

    def resolved_params(self) -> dict[str, Any]:
        params = preset_params(self.preset, "gate")
        params.update(validate_params(_overrides(self, GATE_DEFAULTS), params,
                                      "hyperparameters of the speak gate"))
        check_consistent(params, "hyperparameters of the speak gate")
        return params

    def _fraction(self) -> float:
        return float(self.resolved_params()["val_fraction"])

    def _n_members(self) -> int:
        return int(self.resolved_params()["n_members"])

    def _make_engine(self, seed: int) -> Any:
        from hibridge.models.gate import SpeakGate

        t = _checked_threshold(self.threshold)
        self.params_ = self.resolved_params()
        return SpeakGate(self.params_, int(seed), t)

    def _engine_fit(self, engine: Any, Xs: np.ndarray, y: np.ndarray, Xv: np.ndarray | None,
                    yv: np.ndarray | None, batch: DecisionBatch,
                    progress: ProgressCallback | None) -> None:
        engine.fit(Xs, y, X_val=Xv, s_val=yv, progress=progress)

    def _engine_predict(self, engine: Any, Xs: np.ndarray, batch: DecisionBatch) -> Prediction:
        p = engine.predict_proba(Xs)
        return flat_prediction(np.stack([1.0 - p, p], axis=1), GATE)

    @property
    def threshold_(self) -> float:
        """The decision threshold on p(speak) in use (the ``threshold`` hyperparameter, which
        may be changed after fitting with ``set_params``)."""
        self._check_fitted()
        return _checked_threshold(self.threshold)

    def p_speak(self, X: Any) -> np.ndarray:
        """(n,) p(the robot speaks next)."""
        return self.predict_proba(X)[:, 1]

    def predict(self, X: Any) -> np.ndarray:
        """SPEAK where p(speak) >= the threshold, else SILENT."""
        p = self.p_speak(X)
        return self.classes_[(p >= self.threshold_).astype(np.int64)]
