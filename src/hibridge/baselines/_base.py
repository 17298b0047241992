"""What every baseline shares: the flat hierarchy, the BehaviourModel prediction methods, the
validation split and plain-tensor persistence (JSON config + safetensors, never pickle).

A baseline only has to implement ``fit`` and ``_proba`` (and the tensors it saves); everything the
evaluation code calls (``predict_proba``, ``head_proba``, ``predict``, ``top_k``, ``save``/``load``)
comes from :class:`FlatBaseline`, so baselines and the proposed models are interchangeable.
"""

from __future__ import annotations

import abc
import json
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from hibridge._atomic import atomic_write_bytes, atomic_write_text
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.features import N_FEATURES
from hibridge.models.base import BehaviourModel
from hibridge.taxonomy import JOINT_CLASSES, Hierarchy, builtin_hierarchy

#: Marks a baseline directory; loading anything else is a clear error.
FORMAT = "hibridge-baseline"
FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
TENSORS_FILE = "tensors.safetensors"
#: validation share of the internal early-stopping split when fit gets no X_val (paper: 80/20)
VAL_FRACTION = 0.2


def check_X(X: Any, name: str = "X", width: int | None = N_FEATURES) -> np.ndarray:
    """Validate a feature matrix at the boundary: 2-D, ``width`` columns (158; None = any),
    finite."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or (width is not None and X.shape[1] != width):
        raise DataError(f"{name} must have shape (n, {width if width is not None else 'd'}); "
                        f"got {X.shape}")
    if not np.isfinite(X).all():
        raise DataError(f"{name} contains NaN or infinite values; standardise the features first")
    return X


def check_y(y: Any, n: int, name: str = "y") -> np.ndarray:
    """Validate labels: (n,) integer indices into the 10 joint classes."""
    y = np.asarray(y)
    if y.shape != (n,):
        raise DataError(f"{name} must have shape ({n},); got {y.shape}")
    if y.size and (not np.issubdtype(y.dtype, np.integer) or y.min() < 0
                   or y.max() >= len(JOINT_CLASSES)):
        raise DataError(
            f"{name} must hold class indices 0..{len(JOINT_CLASSES) - 1} (rows without a "
            "behaviour label, -1, must be removed before fitting)")
    return y.astype(np.int64)


def expand_columns(proba: np.ndarray, present: np.ndarray, n_classes: int) -> np.ndarray:
    """Place probabilities over the ``present`` training classes into all ``n_classes`` columns
    (missing classes get 0) and renormalise, so every model scores the same 10 classes."""
    out = np.zeros((proba.shape[0], n_classes), dtype=np.float64)
    out[:, present] = proba
    s = out.sum(axis=1, keepdims=True)
    return out / np.where(s > 0, s, 1.0)


class FlatBaseline(BehaviourModel):
    """Base of every baseline: a flat model over the 10 joint classes with the BehaviourModel
    interface. Subclasses set ``name``, implement ``fit`` and ``_proba`` and the two
    persistence hooks ``_state``/``_set_state``."""

    name: ClassVar[str] = ""

    def _input_width(self) -> int | None:
        """Columns ``predict_proba`` accepts: the 158 features (a baseline fitted on more
        inputs says how many it was fitted on)."""
        return N_FEATURES

    def __init__(self, *, seed: int = 0, params: dict[str, Any] | None = None):
        self.seed = int(seed)
        self.params: dict[str, Any] = self._resolve_params(params)
        self.hierarchy: Hierarchy = builtin_hierarchy("flat")

    # -- params -------------------------------------------------------------------------

    #: Default hyperparameters; ``params`` may override any of them and nothing else.
    defaults: ClassVar[dict[str, Any]] = {}

    @classmethod
    def _resolve_params(cls, params: dict[str, Any] | None) -> dict[str, Any]:
        out = dict(cls.defaults)
        for k, v in (params or {}).items():
            if k not in out:
                raise ConfigError(
                    f"unknown parameter {k!r} for baseline {cls.name!r}; "
                    f"known: {', '.join(sorted(out)) or '(none)'}")
            out[k] = v
        return out

    # -- to implement -------------------------------------------------------------------

    @abc.abstractmethod
    def _proba(self, X: np.ndarray) -> np.ndarray:
        """(n, 10) unnormalised-safe probabilities of validated rows."""

    @abc.abstractmethod
    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-safe learned state, named arrays) to save."""

    @abc.abstractmethod
    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Restore what ``_state`` returned."""

    # -- shared prediction API ----------------------------------------------------------

    def _check_fitted(self) -> None:
        if not getattr(self, "fitted_", False):
            raise ConfigError(f"baseline {self.name!r} is not fitted; call fit(X, y) first")

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, 10) probabilities over the joint classes; rows sum to 1."""
        self._check_fitted()
        X = check_X(X, width=self._input_width())
        p = np.asarray(self._proba(X), dtype=np.float64)
        p = np.clip(p, 0.0, None)
        return p / p.sum(axis=1, keepdims=True)

    # -- persistence --------------------------------------------------------------------

    def save(self, directory: str | Path) -> None:
        """Write ``config.json`` + ``tensors.safetensors`` (atomically) into ``directory``."""
        self._check_fitted()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta, arrays = self._state()
        config = {"format": FORMAT, "format_version": FORMAT_VERSION, "baseline": self.name,
                  "seed": self.seed, "params": self.params, "state": meta,
                  "hierarchy": self.hierarchy.to_dict()}
        blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
        atomic_write_bytes(d / TENSORS_FILE, blob)
        atomic_write_text(d / CONFIG_FILE, json.dumps(config, indent=2, sort_keys=True))

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Rebuild a saved baseline; a foreign, truncated or mismatched directory is a
        ``BundleError``."""
        config, arrays = read_saved(directory)
        if cls.name and config["baseline"] != cls.name:
            raise BundleError(
                f"{directory}: holds baseline {config['baseline']!r}, not {cls.name!r}")
        obj = cls._from_config(config)
        obj._set_state(config.get("state", {}), arrays)
        obj.fitted_ = True
        return obj

    @classmethod
    def _from_config(cls, config: dict[str, Any]) -> Self:
        return cls(seed=config.get("seed", 0), params=config.get("params"))


def read_saved(directory: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and check a baseline directory's config and tensors."""
    d = Path(directory)
    cfg_path, t_path = d / CONFIG_FILE, d / TENSORS_FILE
    if not cfg_path.is_file() or not t_path.is_file():
        raise BundleError(f"{d}: not a saved baseline (needs {CONFIG_FILE} and {TENSORS_FILE})")
    try:
        config = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BundleError(f"{cfg_path}: unreadable baseline config ({e})") from e
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise BundleError(f"{cfg_path}: not a hibridge baseline config")
    if config.get("format_version") != FORMAT_VERSION:
        raise BundleError(
            f"{cfg_path}: format version {config.get('format_version')!r} is not supported "
            f"(expected {FORMAT_VERSION}); retrain the baseline")
    try:
        arrays = dict(st_load(t_path.read_bytes()))
    except Exception as e:  # safetensors raises its own error types
        raise BundleError(f"{t_path}: corrupt tensors file ({e})") from e
    return config, arrays
