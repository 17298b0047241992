"""The speak-or-silence gate (paper Sec. 4.2): p(robot speaks next | x) from a feed-forward
net with a sigmoid output, trained with BCE + L2, noise augmentation and early stopping.

The decision threshold is 0.5 by default; ``tune_threshold`` picks the one maximising
balanced accuracy (or F1) on held-out rows, which matters because silence dominates.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.evaluation.metrics import BINARY_METRICS, binary_score
from hibridge.models.deterministic import (
    check_features,
    check_labels,
    forward_chunks,
    net_tensors,
    restore_net,
    train_functional,
)
from hibridge.models.nets import GATE_HEAD, FunctionalNet, NetSpec
from hibridge.models.params import resolve_params
from hibridge.models.persistence import load_model_dir, save_model_dir
from hibridge.models.training import TrainingHistory, prepare_data
from hibridge.progress import ProgressCallback

KIND = "gate"
THRESHOLD_METRICS: tuple[str, ...] = BINARY_METRICS


class SpeakGate:
    """Binary speak/silence classifier; ``predict_proba(X) -> (n,)`` p(speak)."""

    def __init__(self, params: Mapping[str, Any] | None = None, seed: int = 0,
                 threshold: float = 0.5):
        self.params = resolve_params("gate", overrides=params)
        self.seed = int(seed)
        self.threshold = float(threshold)
        self.spec_: NetSpec | None = None
        self.weights_: dict[str, Tensor] | None = None
        self.net_: FunctionalNet | None = None
        self.history_: TrainingHistory | None = None

    def fit(self, X: np.ndarray, speak: np.ndarray, *, X_val: np.ndarray | None = None,
            s_val: np.ndarray | None = None,
            progress: ProgressCallback | None = None) -> SpeakGate:
        """Train on 0/1 ``speak`` labels; early stopping on a stratified validation split."""
        X = check_features(X, None)
        s = check_labels(speak, 2, len(X), "speak")
        if X_val is not None:
            X_val = check_features(X_val, X.shape[1], "X_val")
            s_val = check_labels(s_val, 2, len(X_val), "s_val")
        data = prepare_data(X, s, X_val, s_val, self.params, self.seed)
        p = self.params
        spec = NetSpec.gate(X.shape[1], int(p["hidden_layers"]), int(p["hidden_units"]),
                            float(p["dropout"]), bool(p["batch_norm"]))

        def loss(logits: dict[str, Tensor], y: Tensor) -> Tensor:
            return F.binary_cross_entropy_with_logits(logits[GATE_HEAD][..., 0], y.float())

        self.weights_, self.net_, self.history_ = train_functional(
            spec, data, loss, p, self.seed, progress, "train gate")
        self.spec_ = spec
        return self

    def _fitted(self) -> tuple[NetSpec, dict[str, Tensor], FunctionalNet]:
        if self.spec_ is None or self.weights_ is None or self.net_ is None:
            raise DataError("the speak gate is not trained; call fit() or load() first")
        return self.spec_, self.weights_, self.net_

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n,) float64 probability that the robot speaks next."""
        spec, weights, net = self._fitted()
        logits = forward_chunks(net, weights, torch.from_numpy(check_features(X, spec.n_inputs)))
        return torch.sigmoid(logits[GATE_HEAD][:, 0].double()).numpy()

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n,) 0/1 decisions at ``threshold``."""
        return (self.predict_proba(X) >= self.threshold).astype(np.int64)

    def tune_threshold(self, X_val: np.ndarray, s_val: np.ndarray,
                       metric: str = "balanced_accuracy") -> float:
        """Set and return the threshold maximising ``metric`` on held-out rows (ties: the
        one closest to 0.5)."""
        if metric not in THRESHOLD_METRICS:
            raise ConfigError(f"unknown threshold metric {metric!r}; choose one of "
                              f"{', '.join(THRESHOLD_METRICS)}")
        p = self.predict_proba(X_val)
        s = check_labels(s_val, 2, len(p), "s_val")
        cands = np.unique(np.concatenate([p, [0.5]]))
        best_t, best = 0.5, -1.0
        for t in cands:
            sc = binary_score(metric, s, (p >= t).astype(np.int64))
            if sc > best + 1e-12 or (abs(sc - best) <= 1e-12 and abs(t - 0.5) < abs(best_t - 0.5)):
                best_t, best = float(t), sc
        self.threshold = best_t
        return best_t

    def config(self) -> dict[str, Any]:
        spec, _, _ = self._fitted()
        return {"params": dict(self.params), "seed": self.seed, "threshold": self.threshold,
                "spec": spec.to_dict(),
                "history": self.history_.to_dict() if self.history_ else None}

    def save(self, directory: str | Path) -> None:
        spec, weights, net = self._fitted()
        save_model_dir(directory, KIND, self.config(), net_tensors(weights, net))

    @classmethod
    def load(cls, directory: str | Path) -> SpeakGate:
        _, cfg, tensors = load_model_dir(directory, KIND)
        try:
            gate = cls(cfg["params"], int(cfg["seed"]), float(cfg["threshold"]))
            spec = NetSpec.from_dict(cfg["spec"])
            hist = cfg.get("history")
        except (KeyError, TypeError, ValueError) as e:
            raise BundleError(f"{directory}: damaged gate config ({e})") from e
        gate.weights_, gate.net_ = restore_net(spec, tensors, str(directory))
        gate.net_.eval()
        gate.spec_ = spec
        gate.history_ = TrainingHistory.from_dict(hist) if hist else None
        return gate
