"""Deterministic (PyTorch) behaviour models over any ``Hierarchy`` (paper Sec. 4.3).

The loss is ``ce_weight * CE + lambda_h * E_p[d_H(pred, target)]`` plus L2 (Adam weight decay),
where CE is computed on the *path* log-probability of the true class (so with a hierarchy, each
head receives gradient only through the decisions on the true path, exactly the sum of the
per-head cross-entropies along it). The flat model is the one-head hierarchy; a user-defined
hierarchy trains with no new code.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hibridge.errors import BundleError, DataError
from hibridge.models.base import BehaviourModel
from hibridge.models.nets import (
    FunctionalNet,
    NetSpec,
    PathIndex,
    expected_tree_distance,
    init_params,
)
from hibridge.models.params import resolve_params
from hibridge.models.persistence import (
    check_tensors,
    load_model_dir,
    save_model_dir,
    to_float32,
)
from hibridge.models.training import (
    PreparedData,
    TrainingHistory,
    class_weights,
    clip_gradients,
    make_optimizer,
    make_scheduler,
    minibatches,
    prepare_data,
    run_epochs,
    seed_everything,
)
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import Hierarchy, builtin_hierarchy

KIND = "deterministic"
#: Rows per forward pass at prediction time (bounds memory, not results).
PREDICT_CHUNK = 65536


def check_features(X: np.ndarray, n_features: int | None, what: str = "X") -> np.ndarray:
    """float32 (n, d) matrix or a DataError saying what is wrong."""
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != 2:
        raise DataError(f"{what} must be a 2-D feature matrix, got shape {X.shape}")
    if n_features is not None and X.shape[1] != n_features:
        raise DataError(f"{what} has {X.shape[1]} features, the model expects {n_features}")
    if not np.isfinite(X).all():
        raise DataError(f"{what} contains NaN or infinite values")
    return X


def check_labels(y: np.ndarray, n_classes: int, n_rows: int, what: str = "y") -> np.ndarray:
    y = np.asarray(y)
    if y.shape != (n_rows,):
        raise DataError(f"{what} must have shape ({n_rows},), got {y.shape}")
    if y.size and (not np.issubdtype(y.dtype, np.integer) or y.min() < 0 or y.max() >= n_classes):
        raise DataError(f"{what} must hold class indices in 0..{n_classes - 1}")
    return y.astype(np.int64)


def train_functional(spec: NetSpec, data: PreparedData,
                     loss_fn: Callable[[dict[str, Tensor], Tensor], Tensor],
                     params: Mapping[str, Any], seed: int,
                     progress: ProgressCallback | None, task: str
                     ) -> tuple[dict[str, Tensor], FunctionalNet, TrainingHistory]:
    """Adam + L2 + gradient clipping + per-epoch LR decay + early stopping on the validation
    objective (``loss_fn`` in eval mode), restoring the best epoch. Seeded from ``seed``
    without touching the caller's global RNG. Returns detached weights, the net in eval mode
    and the history. Shared by the behaviour models and the speak gate."""
    with torch.random.fork_rng(devices=[]):
        generator = seed_everything(seed)
        weights, net, hist = _train(spec, data, loss_fn, params, generator, progress, task)
    return {k: v.detach().clone() for k, v in weights.items()}, net.eval(), hist


def forward_chunks(net: FunctionalNet, weights: Mapping[str, Tensor],
                   X: Tensor) -> dict[str, Tensor]:
    """Eval-mode logits per head, in row chunks of ``PREDICT_CHUNK`` (bounded memory)."""
    with torch.no_grad():
        parts = [net(weights, X[i:i + PREDICT_CHUNK], train=False)
                 for i in range(0, max(len(X), 1), PREDICT_CHUNK)]
    return {h: torch.cat([p[h] for p in parts]) for h in parts[0]}


def weight_decay_of(params: Mapping[str, Any], n_rows: int) -> float:
    """The L2 strength a net trains with: ``weight_decay_rows / n_rows`` when that is set (the
    penalty of a mean loss then weakens with more data, as a prior's does), else
    ``weight_decay``."""
    per_row = float(params.get("weight_decay_rows", 0.0))
    if per_row > 0:
        return per_row / max(int(n_rows), 1)
    return float(params.get("weight_decay", 0.0))


def _train(spec: NetSpec, data: PreparedData,
           loss_fn: Callable[[dict[str, Tensor], Tensor], Tensor],
           params: Mapping[str, Any], generator: torch.Generator,
           progress: ProgressCallback | None, task: str
           ) -> tuple[dict[str, nn.Parameter], FunctionalNet, TrainingHistory]:
    net = FunctionalNet(spec)
    weights = {k: nn.Parameter(v) for k, v in init_params(spec, generator).items()}
    opt = make_optimizer(list(weights.values()), float(params["lr"]),
                         weight_decay_of(params, data.n_train_original))
    sched = make_scheduler(opt, float(params["lr_decay"]))
    clip = float(params["grad_clip"])
    bs = int(params["batch_size"])
    n = len(data.X_train)

    def train_epoch(epoch: int) -> float:
        total, count = 0.0, 0
        rows = data.epoch_rows(generator)
        for idx in minibatches(n, bs, generator):
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(net(weights, rows[idx], train=True), data.y_train[idx])
            loss.backward()
            clip_gradients(list(weights.values()), clip)
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        sched.step()
        return total / max(count, 1)

    def val_loss() -> float:
        with torch.no_grad():
            return float(loss_fn(net(weights, data.X_val, train=False), data.y_val))

    def get_state() -> dict[str, Tensor]:
        state = {f"param.{k}": v for k, v in weights.items()}
        state.update({f"buffer.{k}": v for k, v in net.state_dict().items()})
        return state

    def set_state(state: Mapping[str, Tensor]) -> None:
        with torch.no_grad():
            for k, v in weights.items():
                v.copy_(state[f"param.{k}"])
        net.load_state_dict({k[len("buffer."):]: v for k, v in state.items()
                             if k.startswith("buffer.")})

    # (threads: the estimator's n_threads bounds the whole fit, as for the Bayesian nets)
    hist = run_epochs(train_epoch, val_loss, get_state, set_state,
                      max_epochs=int(params["max_epochs"]),
                      patience=int(params["patience"]), progress=progress, task=task,
                      stop_early=bool(params.get("stop_early", True)))
    return weights, net, hist


def net_tensors(weights: Mapping[str, Tensor], net: FunctionalNet) -> dict[str, Tensor]:
    """Parameters and batch-norm buffers under ``param.`` / ``buffer.`` prefixes."""
    out = {f"param.{k}": v.detach() for k, v in weights.items()}
    out.update({f"buffer.{k}": v for k, v in net.state_dict().items()})
    return out


def restore_net(spec: NetSpec, tensors: Mapping[str, Tensor], where: str
                ) -> tuple[dict[str, Tensor], FunctionalNet]:
    """Rebuild parameters and net from saved tensors, checking names and shapes."""
    net = FunctionalNet(spec)
    expected = {f"param.{k}": s for k, s in spec.param_shapes().items()}
    expected.update({f"buffer.{k}": tuple(v.shape) for k, v in net.state_dict().items()})
    check_tensors(tensors, expected, where)
    t = to_float32(tensors)
    net.load_state_dict({k[len("buffer."):]: v for k, v in t.items() if k.startswith("buffer.")})
    weights = {k[len("param."):]: v for k, v in t.items() if k.startswith("param.")}
    return weights, net


class DeterministicModel(BehaviourModel):
    """A flat or hierarchical deterministic network over ``hierarchy.classes``.

    Hyperparameters (``params``) default to the paper's best for the hierarchy's structure
    (``hibridge.models.params``); learned state lives in attributes ending in ``_``."""

    def __init__(self, hierarchy: Hierarchy | str, params: Mapping[str, Any] | None = None,
                 seed: int = 0):
        if isinstance(hierarchy, str):
            hierarchy = builtin_hierarchy(hierarchy)
        self.hierarchy = hierarchy
        self.params = resolve_params("behaviour", hierarchy.name, KIND, params)
        self.seed = int(seed)
        self.name = f"{hierarchy.name}-{KIND}"
        self.spec_: NetSpec | None = None
        self.weights_: dict[str, Tensor] | None = None
        self.net_: FunctionalNet | None = None
        self.history_: TrainingHistory | None = None
        self._path = PathIndex(hierarchy)

    # -- training -----------------------------------------------------------------------

    def _loss_fn(self, y_train: np.ndarray) -> Callable[[dict[str, Tensor], Tensor], Tensor]:
        p = self.params
        n_classes = len(self.classes)
        weight = None
        if p["class_weighted"]:
            weight = torch.tensor(class_weights(y_train, n_classes, p["max_class_weight"]),
                                  dtype=torch.float32)
        ce_w, lam = float(p["ce_weight"]), float(p["lambda_h"])
        dist = torch.tensor(self.hierarchy.distance_matrix, dtype=torch.float32)
        path = self._path

        def loss(logits: dict[str, Tensor], y: Tensor) -> Tensor:
            logp = path.log_proba(logits)
            out = ce_w * F.nll_loss(logp, y, weight=weight)
            if lam > 0:
                out = out + lam * expected_tree_distance(logp.exp(), y, dist).mean()
            return out

        return loss

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None,
            views: np.ndarray | None = None) -> DeterministicModel:
        """Train with early stopping on (X_val, y_val) or an internal stratified split;
        ``views`` (V, n, d): alternative encodings of X's rows, one drawn per row and epoch."""
        X = check_features(X, None)
        y = check_labels(y, len(self.classes), len(X))
        if X_val is not None:
            X_val = check_features(X_val, X.shape[1], "X_val")
            y_val = check_labels(y_val, len(self.classes), len(X_val), "y_val")
        data = prepare_data(X, y, X_val, y_val, self.params, self.seed, views=views)
        p = self.params
        spec = NetSpec.from_hierarchy(self.hierarchy, X.shape[1], int(p["hidden_layers"]),
                                      int(p["hidden_units"]), float(p["dropout"]),
                                      int(p["turn_units"]), bool(p["batch_norm"]))
        self.weights_, self.net_, self.history_ = train_functional(
            spec, data, self._loss_fn(data.y_train.numpy()), p, self.seed, progress,
            f"train {self.name}")
        self.spec_ = spec
        return self

    # -- prediction ---------------------------------------------------------------------

    def _fitted(self) -> tuple[NetSpec, dict[str, Tensor], FunctionalNet]:
        if self.spec_ is None or self.weights_ is None or self.net_ is None:
            raise DataError(f"{self.name} is not trained; call fit() or load() first")
        return self.spec_, self.weights_, self.net_

    def _logits(self, X: np.ndarray) -> dict[str, Tensor]:
        spec, weights, net = self._fitted()
        return forward_chunks(net, weights, torch.from_numpy(check_features(X, spec.n_inputs)))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, C) path probabilities (float64, rows sum to 1)."""
        lp = self._path.log_proba(self._logits(X)).double()
        p = torch.softmax(lp, dim=-1)  # renormalises float32 rounding; exp(lp) up to 1e-7
        return p.numpy()

    def head_proba(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Softmax of every head over its children."""
        return {h: torch.softmax(v.double(), dim=-1).numpy() for h, v in self._logits(X).items()}

    # -- persistence --------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        spec, _, _ = self._fitted()
        return {"name": self.name, "hierarchy": self.hierarchy.to_dict(),
                "params": dict(self.params), "seed": self.seed, "spec": spec.to_dict(),
                "history": self.history_.to_dict() if self.history_ else None}

    def save(self, directory: str | Path) -> None:
        spec, weights, net = self._fitted()
        save_model_dir(directory, KIND, self.config(), net_tensors(weights, net))

    @classmethod
    def load(cls, directory: str | Path) -> DeterministicModel:
        _, cfg, tensors = load_model_dir(directory, KIND)
        try:
            hierarchy = Hierarchy.from_dict(cfg["hierarchy"])
            model = cls(hierarchy, cfg["params"], int(cfg["seed"]))
            spec = NetSpec.from_dict(cfg["spec"])
            hist = cfg.get("history")
        except (KeyError, TypeError, ValueError) as e:
            raise BundleError(f"{directory}: damaged model config ({e})") from e
        model.weights_, model.net_ = restore_net(spec, tensors, str(directory))
        model.net_.eval()
        model.spec_ = spec
        model.history_ = TrainingHistory.from_dict(hist) if hist else None
        return model
