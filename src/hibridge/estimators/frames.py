"""What every estimator takes: raw decision points, as a DataFrame or a ``DecisionBatch``.

A model never sees standardised features from outside: it receives the 158 raw columns (seconds,
one-hots) and the conversation key of each row, and owns its standardisation. The key is what
lets ``fit`` make its early-stopping split *grouped by conversation*, and what the text-reading
baseline needs to find the turns.

Accepted inputs (``as_batch``):

* a pandas ``DataFrame`` with the 158 named feature columns (any extra columns are ignored) whose
  index holds the conversation id (a ``conversation_id`` level, or a column of that name),
  as :func:`behaviour_frame` and :func:`gate_frame` return it;
* a :class:`DecisionBatch` (raw matrix + keys, optionally the dataset for the text);
* a plain ``(n, 158)`` array (no conversation key: the validation split falls back to turns).

A ``scipy.sparse`` matrix is refused with how to make it dense (``X.toarray()``).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import Dataset
from hibridge.errors import DataError
from hibridge.features import FEATURE_NAMES, N_FEATURES, DecisionPoints, decision_points
from hibridge.taxonomy import GATE_CLASSES, JOINT_CLASSES

#: Index levels of the frames (conversation key).
KEY_LEVELS: tuple[str, str] = ("conversation_id", "after_turn")


@dataclass
class DecisionBatch:
    """Raw decision points and their keys; indexable like an array (so scikit-learn's
    cross-validation can slice it) and carrying the dataset when a model reads the text."""

    X: np.ndarray                      #: (n, 158) float64 raw features
    conversation_id: np.ndarray | None = None   #: (n,) str, or None (no grouping)
    after_turn: np.ndarray | None = None        #: (n,) int
    dataset: Dataset | None = None

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, dtype=np.float64)
        if self.X.ndim != 2 or self.X.shape[1] != N_FEATURES:
            raise DataError(f"a decision batch needs a (n, {N_FEATURES}) feature matrix, got "
                            f"shape {self.X.shape}")
        for name in ("conversation_id", "after_turn"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=object if name == "conversation_id" else np.int64)
                if v.shape != (len(self.X),):
                    raise DataError(f"{name} has shape {v.shape}, expected ({len(self.X)},)")
                setattr(self, name, v)

    @property
    def shape(self) -> tuple[int, int]:
        return self.X.shape  # type: ignore[return-value]

    def __len__(self) -> int:
        return len(self.X)

    def __getitem__(self, idx: Any) -> DecisionBatch:
        if isinstance(idx, tuple):  # numpy-style (rows, columns) is not a batch operation
            raise TypeError("index a DecisionBatch by rows only")
        idx = idx if isinstance(idx, slice) else np.asarray(idx)
        return DecisionBatch(self.X[idx],
                             None if self.conversation_id is None else self.conversation_id[idx],
                             None if self.after_turn is None else self.after_turn[idx],
                             self.dataset)

    @property
    def groups(self) -> np.ndarray | None:
        """Conversation id per row, or None when unknown."""
        return self.conversation_id

    def to_frame(self) -> Any:
        """The same rows as a DataFrame (158 named columns, key in the index)."""
        import pandas as pd

        index = None
        if self.conversation_id is not None:
            after = self.after_turn if self.after_turn is not None else np.arange(len(self))
            index = pd.MultiIndex.from_arrays([self.conversation_id, after], names=KEY_LEVELS)
        return pd.DataFrame(self.X, columns=list(FEATURE_NAMES), index=index)


def _from_frame(df: Any) -> DecisionBatch:
    missing = [c for c in FEATURE_NAMES if c not in df.columns]
    if missing:
        raise DataError(f"the feature frame lacks {len(missing)} of the {N_FEATURES} feature "
                        f"columns (first: {missing[0]!r}); build it with "
                        "hibridge.behaviour_frame(table) or hibridge.gate_frame(table)")
    features = df.loc[:, list(FEATURE_NAMES)]
    try:
        X = features.to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        import pandas as pd

        for name in FEATURE_NAMES:  # name the column and the row, not "could not convert"
            numeric = pd.to_numeric(features[name], errors="coerce")
            bad = numeric.isna() & features[name].notna()
            if bad.any():
                row = features.index[int(np.argmax(bad.to_numpy()))]
                row = ", ".join(map(str, row)) if isinstance(row, tuple) else str(row)
                raise DataError(f"feature column {name!r} holds {features[name][bad].iloc[0]!r}"
                                f" (row {row}), not a number") from None
        raise
    cid = after = None
    names = list(df.index.names or [])
    if "conversation_id" in df.columns:
        cid = df["conversation_id"].astype(str).to_numpy(dtype=object)
    elif "conversation_id" in names:
        cid = df.index.get_level_values("conversation_id").astype(str).to_numpy(dtype=object)
    if "after_turn" in df.columns:
        after = df["after_turn"].to_numpy(dtype=np.int64)
    elif "after_turn" in names:
        after = df.index.get_level_values("after_turn").to_numpy(dtype=np.int64)
    return DecisionBatch(X, cid, after)


def as_batch(X: Any) -> DecisionBatch:
    """Any accepted input (module docstring) as a DecisionBatch; a clear DataError otherwise."""
    if isinstance(X, DecisionBatch):
        return X
    if hasattr(X, "columns") and hasattr(X, "index"):
        return _from_frame(X)
    if isinstance(X, DecisionPoints):
        return DecisionBatch(X.X, X.conversation_id, X.after_turn)
    from scipy import sparse

    if sparse.issparse(X):  # np.asarray fails on it with "setting an array element ..."
        raise DataError(f"the estimators need a dense feature frame or array, got a "
                        f"scipy.sparse {type(X).__name__}: pass X.toarray() (158 columns in "
                        f"hibridge.features.FEATURE_NAMES order), or the frame of "
                        f"hibridge.behaviour_frame(table) or hibridge.gate_frame(table)")
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"cannot read the features: {e}") from None
    if arr.ndim == 1 and arr.shape[0] == N_FEATURES:
        arr = arr[None, :]
    return DecisionBatch(arr)


def _points(table: Any, robot: str | None) -> tuple[Dataset | None, DecisionPoints]:
    if isinstance(table, DecisionPoints):
        return None, table
    if isinstance(table, str | Path):
        from hibridge.data.io import read_dataset
        from hibridge.data.schema import DEFAULT_ROBOT

        table = read_dataset(table, robot=robot or DEFAULT_ROBOT)
    if not isinstance(table, Dataset):
        raise DataError("expected a conversation table: a Dataset, a path to a canonical "
                        "CSV/JSONL file, or DecisionPoints")
    return table, decision_points(table)


def decision_batch(table: Any, *, robot: str | None = None) -> DecisionBatch:
    """Every decision point of ``table`` as a DecisionBatch carrying the dataset."""
    ds, dp = _points(table, robot)
    return DecisionBatch(dp.X, dp.conversation_id, dp.after_turn, ds)


def behaviour_frame(table: Any, *, robot: str | None = None
                    ) -> tuple[Any, np.ndarray, np.ndarray]:
    """``(X, y, groups)`` of the robot's behaviour points: X the raw 158-column DataFrame
    (index: conversation_id, after_turn), y the joint labels as strings (``"Answer|ALL"``),
    groups the conversation ids (for ``GroupKFold``)."""
    _, dp = _points(table, robot)
    mask = dp.behaviour_mask
    batch = DecisionBatch(dp.X[mask], dp.conversation_id[mask], dp.after_turn[mask])
    y = np.asarray([JOINT_CLASSES[b] for b in dp.behaviour[mask]], dtype=object)
    return batch.to_frame(), y, np.asarray(dp.conversation_id[mask], dtype=object)


def gate_frame(table: Any, *, robot: str | None = None) -> tuple[Any, np.ndarray, np.ndarray]:
    """``(X, y, groups)`` of every decision point, y = ``"SPEAK"`` when the robot's turn
    came next, else ``"SILENT"``."""
    _, dp = _points(table, robot)
    batch = DecisionBatch(dp.X, dp.conversation_id, dp.after_turn)
    y = np.asarray([GATE_CLASSES[int(s)] for s in dp.speak], dtype=object)
    return batch.to_frame(), y, np.asarray(dp.conversation_id, dtype=object)


def encode_labels(y: Any, classes: Sequence[str], what: str = "y") -> np.ndarray:
    """String labels -> indices into ``classes``; an unknown label is a DataError naming it.
    Integer labels are refused, saying what works instead: they are what scikit-learn's
    meta-estimators pass after a LabelEncoder (``cross_val_predict(method="predict_proba")``,
    ``VotingClassifier``, ``BaggingClassifier``), and the class names cannot be recovered
    from them."""
    arr = np.asarray(y, dtype=object).reshape(-1)
    index = {c: i for i, c in enumerate(classes)}
    out = np.empty(len(arr), dtype=np.int64)
    for i, v in enumerate(arr):
        j = index.get(v if isinstance(v, str) else str(v))
        if j is None and isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_):
            raise DataError(f"{what}[{i}] = {v!r} is an integer, but the estimators need the "
                            f"class names ({classes[0]}, ...), which scikit-learn's integer "
                            "labels cannot give back: cross_val_predict(..., "
                            "method=\"predict\") works; for out-of-fold probabilities loop "
                            "over cv.split(X, y, groups) and call predict_proba (columns in "
                            "est.classes_ order)")
        if j is None:
            raise DataError(f"{what}[{i}] = {v!r} is not one of the classes "
                            f"{', '.join(classes)}")
        out[i] = j
    return out
