"""Training utilities shared by the speak gate, the deterministic and the Bayesian models.

One implementation of each piece (seeding, stratified validation split, noise augmentation,
class weights, minibatches, learning-rate decay, gradient clipping, early stopping and the
epoch loop) so that all models train under the same protocol (paper Sec. 5.3) and the same
seed gives the same model.
"""

from __future__ import annotations

import contextlib
import random
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from hibridge._seeds import sklearn_seed
from hibridge.errors import ConfigError, DataError
from hibridge.features import (
    FEATURE_INDEX,
    FEATURE_NAMES,
    N_FEATURES,
    NUMERIC_FEATURES,
)
from hibridge.progress import ProgressCallback

#: (158,) True for the numeric (standardised) columns.
NUMERIC_MASK: np.ndarray = np.array([n in set(NUMERIC_FEATURES) for n in FEATURE_NAMES])
#: For each column, the column of its window position's ``present`` flag, or -1.
_PRESENT_OF: np.ndarray = np.array(
    [FEATURE_INDEX[f"seq_chunk_present_{n.rsplit('_', 1)[1]}"]
     if n.startswith(("seq_chunk_duration_", "seq_chunk_silence_")) else -1
     for n in FEATURE_NAMES], dtype=np.int64)


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, NumPy and torch, and return a torch Generator for this fit's own draws
    (init, shuffling, dropout runs on the global torch RNG which is seeded here too)."""
    seed = int(seed)
    random.seed(seed)
    np.random.seed(sklearn_seed(seed))
    torch.manual_seed(seed)
    g = torch.Generator()
    g.manual_seed(seed)
    return g


@contextlib.contextmanager
def bounded_threads(n: int | None) -> Iterator[None]:
    """At most ``n`` torch and BLAS/OpenMP threads for the duration (None = no bound). The
    networks are tiny: extra threads only contend (measured up to 30x slower training on a busy
    2-core machine) and results are identical either way."""
    if n is None:
        yield
        return
    n = max(1, int(n))
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with _threadpools().limit(limits=n):
            yield
    finally:
        torch.set_num_threads(before)


_CONTROLLER: Any = None


def _threadpools() -> Any:
    """One ``threadpoolctl.ThreadpoolController`` per process: building one scans every loaded
    library (measured 2.5 ms, more than a whole prediction of a small network)."""
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def noise_mask(X: np.ndarray) -> np.ndarray:
    """(n, d) mask of the cells augmentation may perturb: numeric columns, and for window
    columns only where that position is present (padding must stay exactly 0). Columns after
    the 158 are the standardiser's appended blocks (participation summaries, last-turn flags:
    z-scored, so numeric); a matrix narrower than the 158-feature layout is all numeric."""
    X = np.asarray(X)
    if X.ndim != 2:
        raise DataError(f"expected a 2-D feature matrix, got shape {X.shape}")
    if X.shape[1] < N_FEATURES:
        return np.ones(X.shape, dtype=bool)
    mask = np.ones(X.shape, dtype=bool)
    mask[:, :N_FEATURES] = NUMERIC_MASK
    win = np.flatnonzero(_PRESENT_OF >= 0)
    mask[:, win] &= X[:, _PRESENT_OF[win]] > 0.5
    return mask


def augment(X: np.ndarray, y: np.ndarray, copies: int, noise: float,
            numeric_mask: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Original rows followed by ``copies`` noisy copies (paper Sec. 5.3): Gaussian noise of
    std ``noise`` on the cells of ``numeric_mask`` ((d,) or (n, d)), nothing elsewhere."""
    X = np.asarray(X)
    y = np.asarray(y)
    if copies <= 0 or noise <= 0:
        return X, y
    mask = np.broadcast_to(np.asarray(numeric_mask, dtype=bool), X.shape)
    parts = [X]
    for _ in range(int(copies)):
        eps = rng.normal(0.0, noise, size=X.shape).astype(X.dtype, copy=False)
        parts.append(X + eps * mask)
    return np.concatenate(parts), np.concatenate([y] * (int(copies) + 1))


def stratified_split(y: np.ndarray, fraction: float, seed: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(train_idx, val_idx), sorted, with ``round(fraction * n_c)`` rows of each class c in
    validation but at least one in training (a class with 1 example goes to train)."""
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"validation fraction must be in (0, 1), got {fraction}")
    y = np.asarray(y)
    rng = np.random.default_rng(seed)
    val: list[np.ndarray] = []
    for c in np.unique(y):
        idx = np.flatnonzero(y == c)
        rng.shuffle(idx)
        n_val = min(int(round(fraction * len(idx))), len(idx) - 1)
        val.append(idx[:n_val])
    val_idx = np.sort(np.concatenate(val)) if val else np.zeros(0, dtype=np.int64)
    if val_idx.size == 0 and len(y) >= 2:  # tiny data: keep one validation row
        val_idx = np.array([int(rng.integers(len(y)))], dtype=np.int64)
    train_mask = np.ones(len(y), dtype=bool)
    train_mask[val_idx] = False
    return np.flatnonzero(train_mask), val_idx.astype(np.int64)


def class_weights(y: np.ndarray, n_classes: int, max_weight: float) -> np.ndarray:
    """Inverse-frequency ("balanced") weights ``n / (K * n_c)`` over the K present classes,
    capped at ``max_weight``; absent classes get weight 1 (they never occur in the loss)."""
    counts = np.bincount(np.asarray(y, dtype=np.int64), minlength=n_classes).astype(np.float64)
    present = counts > 0
    w = np.ones(n_classes)
    w[present] = counts.sum() / (present.sum() * counts[present])
    return np.minimum(w, max_weight)


def minibatches(n: int, batch_size: int, generator: torch.Generator,
                shuffle: bool = True) -> Iterator[Tensor]:
    """Index tensors of a shuffled epoch. A last batch of a single row is merged into the
    previous one (batch norm needs >= 2 rows)."""
    order = torch.randperm(n, generator=generator) if shuffle else torch.arange(n)
    starts = list(range(0, n, batch_size))
    if len(starts) > 1 and n - starts[-1] < 2:
        starts.pop()
    for i, s in enumerate(starts):
        e = starts[i + 1] if i + 1 < len(starts) else n
        yield order[s:e]


def make_optimizer(parameters: Any, lr: float, weight_decay: float = 0.0
                   ) -> torch.optim.Adam:
    """Adam with coupled L2 (``weight_decay``), as the paper's "L2 regularisation"."""
    return torch.optim.Adam(parameters, lr=lr, weight_decay=weight_decay)


def make_scheduler(optimizer: torch.optim.Optimizer, lr_decay: float
                   ) -> torch.optim.lr_scheduler.ExponentialLR:
    """Per-epoch exponential learning-rate decay (``lr_decay`` = 1 keeps it constant)."""
    return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=lr_decay)


def per_step_decay(lr_decay: float, steps_per_epoch: int) -> float:
    """The per-step factor equal to ``lr_decay`` per epoch (for per-step optimisers such as
    Pyro's ``ClippedAdam(lrd=...)``)."""
    return float(lr_decay) ** (1.0 / max(1, steps_per_epoch))


def clip_gradients(parameters: Any, max_norm: float) -> None:
    """Clip the global gradient norm; ``max_norm`` <= 0 disables clipping."""
    if max_norm > 0:
        torch.nn.utils.clip_grad_norm_(parameters, max_norm)


def snapshot(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Detached copies of tensors (for best-state restore)."""
    return {k: v.detach().clone() for k, v in state.items()}


class EarlyStopping:
    """Stop when the validation loss has not improved for ``patience`` epochs; keeps a copy
    of the best state so training can restore it."""

    def __init__(self, patience: int, min_delta: float = 0.0):
        self.patience = int(patience)
        self.min_delta = float(min_delta)
        self.best_loss = float("inf")
        self.best_epoch = -1
        self.best_state: dict[str, Tensor] | None = None
        self._bad = 0

    def step(self, epoch: int, loss: float, state: Mapping[str, Tensor]) -> bool:
        """Record epoch ``epoch``'s validation loss; True when training should stop."""
        if loss < self.best_loss - self.min_delta:
            self.best_loss = float(loss)
            self.best_epoch = epoch
            self.best_state = snapshot(state)
            self._bad = 0
        else:
            self._bad += 1
        return self._bad >= self.patience


@dataclass
class TrainingHistory:
    """What happened during a fit (stored in model configs and shown by the CLI)."""

    epochs_run: int = 0
    best_epoch: int = -1
    best_val_loss: float = float("inf")
    stopped_early: bool = False
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"epochs_run": self.epochs_run, "best_epoch": self.best_epoch,
                "best_val_loss": self.best_val_loss, "stopped_early": self.stopped_early,
                "train_loss": [float(v) for v in self.train_loss],
                "val_loss": [float(v) for v in self.val_loss]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainingHistory:
        return cls(int(d.get("epochs_run", 0)), int(d.get("best_epoch", -1)),
                   float(d.get("best_val_loss", float("inf"))),
                   bool(d.get("stopped_early", False)),
                   [float(v) for v in d.get("train_loss", [])],
                   [float(v) for v in d.get("val_loss", [])])


def run_epochs(train_epoch: Callable[[int], float], val_loss: Callable[[], float],
               get_state: Callable[[], Mapping[str, Tensor]],
               set_state: Callable[[Mapping[str, Tensor]], None], *, max_epochs: int,
               patience: int, progress: ProgressCallback | None = None,
               task: str = "training", stop_early: bool = True) -> TrainingHistory:
    """The epoch loop with early stopping and best-state restore.

    ``train_epoch(epoch)`` runs one epoch and returns its mean training loss; ``val_loss()``
    evaluates the validation objective; ``get_state``/``set_state`` read and write the
    learned tensors (parameters and buffers). ``stop_early=False`` trains all ``max_epochs``
    and keeps the last state (a fixed budget; the validation loss is still recorded)."""
    stopper = EarlyStopping(patience)
    hist = TrainingHistory()
    detail = getattr(progress, "detail", None)  # e.g. the CLI's log lines show the metric
    for epoch in range(max_epochs):
        hist.train_loss.append(float(train_epoch(epoch)))
        v = float(val_loss())
        hist.val_loss.append(v)
        hist.epochs_run = epoch + 1
        stop = stopper.step(epoch, v, get_state())
        if progress is not None:
            if detail is not None:
                detail(task, f"epoch {epoch + 1}, validation {v:.4f} (best {stopper.best_loss:.4f}"
                             f" at epoch {stopper.best_epoch + 1})")
            progress(task, epoch + 1, max_epochs)
        if stop and stop_early:
            hist.stopped_early = True
            break
    if progress is not None and hist.epochs_run < max_epochs:
        if detail is not None:  # the count jumps to its end: say why ("1000/1000, epoch 30")
            detail(task, f"stopped early after epoch {hist.epochs_run} of at most {max_epochs},"
                         f" validation best {stopper.best_loss:.4f} at epoch "
                         f"{stopper.best_epoch + 1}")
        progress(task, max_epochs, max_epochs)
    if stopper.best_state is not None and stop_early:
        set_state(stopper.best_state)
    hist.best_epoch, hist.best_val_loss = stopper.best_epoch, stopper.best_loss
    return hist


@dataclass
class PreparedData:
    """Training rows (augmented) and validation rows as float32 / int64 tensors."""

    X_train: Tensor
    y_train: Tensor
    X_val: Tensor
    y_val: Tensor
    n_train_original: int
    #: (V, n, d) alternative encodings of the training rows (e.g. the human slots renumbered,
    #: ``aug_permute``), or None; ``epoch_rows`` draws one per row for each epoch.
    views: Tensor | None = None

    def epoch_rows(self, generator: torch.Generator) -> Tensor:
        """The training rows of one epoch: ``X_train``, or one random view per row."""
        if self.views is None:
            return self.X_train
        pick = torch.randint(len(self.views), (self.views.shape[1],), generator=generator)
        return self.views[pick, torch.arange(self.views.shape[1])]


def prepare_data(X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None,
                 y_val: np.ndarray | None, params: Mapping[str, Any], seed: int,
                 stratify: bool = True, views: np.ndarray | None = None) -> PreparedData:
    """Validation split (class-stratified, ``val_fraction``) when no validation set is given,
    then noise augmentation of the training part only (``aug_copies`` x ``aug_noise``).
    ``views`` (V, n, d): alternative encodings of the rows of X, drawn per epoch."""
    X = np.asarray(X, dtype=np.float32)
    y = np.asarray(y, dtype=np.int64)
    if X.ndim != 2 or len(X) != len(y):
        raise DataError(f"X {X.shape} and y {y.shape} do not match")
    if views is not None:
        views = np.asarray(views, dtype=np.float32)
        if views.ndim != 3 or views.shape[1:] != X.shape:
            raise DataError(f"views {views.shape} do not match X {X.shape}")
    if len(X) < 2:
        raise DataError(f"need at least 2 training rows, got {len(X)}")
    if (X_val is None) != (y_val is None):
        raise ConfigError("give both X_val and y_val, or neither")
    if X_val is None:
        tr, va = stratified_split(y if stratify else np.zeros(len(y)),
                                  float(params.get("val_fraction", 0.2)), seed)
        if len(va) == 0:
            raise DataError(f"too few rows ({len(X)}) for a validation split")
        X, X_val, y, y_val = X[tr], X[va], y[tr], y[va]
        views = views[:, tr] if views is not None else None
    X_val = np.asarray(X_val, dtype=np.float32)
    y_val = np.asarray(y_val, dtype=np.int64)
    n0 = len(X)
    copies, noise, mask = int(params.get("aug_copies", 0)), float(params.get("aug_noise", 0.0)), \
        noise_mask(X)
    Xa, ya = augment(X, y, copies, noise, mask, np.random.default_rng(seed + 1))
    if views is not None and copies > 0:  # the same noisy copies of every view
        views = np.stack([augment(v, y, copies, noise, mask, np.random.default_rng(seed + 1))[0]
                          for v in views])
    return PreparedData(torch.from_numpy(np.ascontiguousarray(Xa, dtype=np.float32)),
                        torch.from_numpy(np.ascontiguousarray(ya, dtype=np.int64)),
                        torch.from_numpy(np.ascontiguousarray(X_val)),
                        torch.from_numpy(np.ascontiguousarray(y_val)), n0,
                        None if views is None else torch.from_numpy(np.ascontiguousarray(views)))
