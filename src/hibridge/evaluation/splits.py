"""Cross-validation splits for the offline protocol (paper Sec. 5.3, DESIGN.md "Evaluation").

Folds are built over **all** decision points, not only the ones with a behaviour label: the
speak gate is trained and tested on silent points too, and the gate and the behaviour models
of one fold must see the same held-out conversations. Stratification therefore uses one label
per decision point: its joint behaviour class (0..9) when the robot spoke with a known act and
addressee, and one extra stratum ``NO_BEHAVIOUR`` for everything else (silent points and robot
turns whose act or addressee is unknown). So the 10 behaviour classes keep their proportions
across folds (the paper's stratification) and the silent share is balanced as well.

Two split units:

* ``"conversation"`` (default, leak-free): grouped by conversation with scikit-learn's
  ``StratifiedGroupKFold``: no conversation appears in two folds.
* ``"turn"``: plain ``StratifiedKFold`` over decision points, as the paper did.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Literal

import numpy as np
from sklearn.model_selection import KFold, StratifiedGroupKFold, StratifiedKFold

from hibridge._seeds import check_seed, sklearn_seed
from hibridge.errors import ConfigError, DataError
from hibridge.taxonomy import JOINT_CLASSES

SplitUnit = Literal["conversation", "turn"]
SPLIT_UNITS: tuple[str, ...] = ("conversation", "turn")

#: Stratum of decision points without a behaviour label (silent, or unknown act/addressee).
NO_BEHAVIOUR: int = len(JOINT_CLASSES)

Fold = tuple[np.ndarray, np.ndarray]


def strata(labels: Sequence[int] | np.ndarray) -> np.ndarray:
    """Stratification label per decision point: the behaviour index, or ``NO_BEHAVIOUR``
    for points without one (label ``-1``)."""
    y = np.asarray(labels)
    if y.ndim != 1:
        raise DataError(f"labels must be one-dimensional, got shape {y.shape}")
    if y.size and not np.issubdtype(y.dtype, np.integer):
        raise DataError(f"labels must be integer class indices (or -1), got dtype {y.dtype}")
    y = y.astype(np.int64)
    bad = (y < -1) | (y >= NO_BEHAVIOUR)
    if bad.any():
        raise DataError(
            f"labels must be -1 (no behaviour) or 0..{NO_BEHAVIOUR - 1}; "
            f"found {sorted(set(y[bad].tolist()))[:5]}")
    return np.where(y < 0, NO_BEHAVIOUR, y)


def _check_unit(unit: str) -> None:
    if unit not in SPLIT_UNITS:
        raise ConfigError(f"unknown split unit {unit!r}; choose 'conversation' or 'turn'")


def _group_codes(groups: Sequence[object] | np.ndarray | None, n: int) -> np.ndarray:
    if groups is None:
        raise ConfigError("unit='conversation' needs the conversation id of every decision point")
    g = np.asarray(groups)
    if g.shape != (n,):
        raise DataError(f"groups has shape {g.shape}, expected ({n},) like labels")
    _, codes = np.unique(g.astype(str), return_inverse=True)
    return codes.astype(np.int64)


def stratified_folds(
    labels: Sequence[int] | np.ndarray,
    groups: Sequence[object] | np.ndarray | None = None,
    n_folds: int = 10,
    seed: int = 0,
    unit: SplitUnit = "conversation",
) -> list[Fold]:
    """``n_folds`` (train_idx, test_idx) pairs over all decision points.

    ``labels`` is the behaviour index per decision point (``-1`` when there is none); see the
    module docstring for how silent points are stratified. Indices are sorted ``int64`` arrays
    into ``labels``; every point is in exactly one test fold. Raises ``DataError`` when the data
    cannot fill ``n_folds`` folds (too few conversations or behaviour labels), naming the counts.
    """
    _check_unit(unit)
    check_seed(seed)
    if n_folds < 2:
        raise ConfigError(f"n_folds must be at least 2, got {n_folds}")
    s = strata(labels)
    n = s.size
    n_labelled = int((s != NO_BEHAVIOUR).sum())
    idx = np.arange(n)
    with warnings.catch_warnings():
        # sklearn warns when a class has fewer members than folds; rare classes are expected
        # in small HRI corpora and simply cannot appear in every fold.
        warnings.simplefilter("ignore", UserWarning)
        if unit == "turn":
            if n_labelled < n_folds:
                raise DataError(
                    f"{n_labelled} decision points have a behaviour label, fewer than the "
                    f"{n_folds} folds asked for: use fewer folds (--folds) or more data")
            splitter = StratifiedKFold(n_splits=n_folds, shuffle=True,
                                       random_state=sklearn_seed(seed))
            raw = list(splitter.split(idx, s))
        else:
            codes = _group_codes(groups, n)
            n_groups = int(codes.max()) + 1 if n else 0
            labelled_groups = np.unique(codes[s != NO_BEHAVIOUR]).size
            if n_groups < n_folds or labelled_groups < n_folds:
                fit = min(n_groups, labelled_groups)
                remedy = (f"use fewer folds (--folds {fit}) or --split turn" if fit >= 2 else
                          "conversation-grouped folds need at least 2 conversations with a "
                          "robot behaviour: give more data, or --split turn")
                raise DataError(
                    f"{n_groups} conversation{'' if n_groups == 1 else 's'} "
                    f"({labelled_groups} with a robot behaviour label) cannot fill {n_folds} "
                    f"conversation-grouped folds: {remedy}")
            splitter = StratifiedGroupKFold(n_splits=n_folds, shuffle=True,
                                            random_state=sklearn_seed(seed))
            raw = list(splitter.split(idx, s, codes))
    folds = [(np.sort(tr).astype(np.int64), np.sort(te).astype(np.int64)) for tr, te in raw]
    for k, (_, te) in enumerate(folds):
        if not (s[te] != NO_BEHAVIOUR).any():
            raise DataError(
                f"fold {k} would have no behaviour label in its test part ({n_labelled} "
                f"labelled decision points for {n_folds} folds): use fewer folds")
    return folds


def split_unit(groups: Sequence[object] | np.ndarray | None,
               splits: Sequence[tuple[np.ndarray, np.ndarray]]) -> SplitUnit:
    """The unit the validation ``splits`` really have, for reports: ``"conversation"`` when
    no group has rows on both sides of any split (read from the splits made, so a fallback to
    turns, e.g. one conversation, shows without restating the splitters' rules)."""
    if groups is None:
        return "turn"
    g = np.asarray([str(v) for v in np.asarray(groups)], dtype=object)
    for tr, va in splits:
        if len(va) and set(g[tr]) & set(g[va]):
            return "turn"
    return "conversation"


def train_validation_split(
    labels: Sequence[int] | np.ndarray,
    groups: Sequence[object] | np.ndarray | None = None,
    fraction: float = 0.2,
    seed: int = 0,
    unit: SplitUnit = "conversation",
) -> Fold:
    """Stratified (train_idx, validation_idx) inside one fold's training part (paper: 80/20).

    Positions index ``labels`` (the fold's training rows), stratified like
    :func:`stratified_folds`. With ``unit="conversation"`` whole conversations go to
    validation (``StratifiedGroupKFold`` with ``round(1/fraction)`` splits, first split).
    Graceful fallbacks, in order, when the data are too small:
    fewer conversations than splits -> the ``ceil(fraction * n_conversations)`` conversations
    chosen at random (stratification dropped); a single conversation -> the turn split;
    ``unit="turn"`` with no stratum large enough -> an unstratified shuffled split.
    """
    _check_unit(unit)
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"validation fraction must be in (0, 1), got {fraction}")
    s = strata(labels)
    n = s.size
    if n < 2:
        raise DataError(f"{n} decision points cannot be split into training and validation")
    n_splits = max(2, int(round(1.0 / fraction)))
    idx = np.arange(n)
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        if unit == "conversation":
            codes = _group_codes(groups, n)
            n_groups = int(codes.max()) + 1
            if n_groups >= n_splits:
                sgk = StratifiedGroupKFold(n_splits=n_splits, shuffle=True,
                                           random_state=sklearn_seed(seed))
                tr, va = next(iter(sgk.split(idx, s, codes)))
                return np.sort(tr).astype(np.int64), np.sort(va).astype(np.int64)
            if n_groups >= 2:
                n_val = max(1, int(np.ceil(fraction * n_groups)))
                val_groups = rng.choice(n_groups, size=n_val, replace=False)
                in_val = np.isin(codes, val_groups)
                return idx[~in_val], idx[in_val]
        n_splits = min(n_splits, n)
        if np.bincount(s).max() >= n_splits:
            skf = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=sklearn_seed(seed))
            tr, va = next(iter(skf.split(idx, s)))
        else:
            kf = KFold(n_splits=n_splits, shuffle=True, random_state=sklearn_seed(seed))
            tr, va = next(iter(kf.split(idx)))
    return np.sort(tr).astype(np.int64), np.sort(va).astype(np.int64)


def fold_summary(
    folds: Sequence[Fold],
    labels: Sequence[int] | np.ndarray,
    groups: Sequence[object] | np.ndarray | None = None,
) -> list[dict[str, int]]:
    """Per-fold counts (test points, behaviour labels, silent points, conversations) for the
    results file, so a reader can see how balanced the folds are."""
    s = strata(labels)
    g = None if groups is None else np.asarray(groups).astype(str)
    out = []
    for tr, te in folds:
        row = {
            "train": int(tr.size),
            "test": int(te.size),
            "test_behaviour": int((s[te] != NO_BEHAVIOUR).sum()),
            "test_no_behaviour": int((s[te] == NO_BEHAVIOUR).sum()),
        }
        if g is not None:
            row["test_conversations"] = int(np.unique(g[te]).size)
        out.append(row)
    return out
