"""What the surrogate trees split on: the 158 raw features and inputs computed from them.

The trees see the raw features (seconds, 0/1 flags) plus the 14 participation summaries the
default behaviour networks also take (:data:`hibridge.features.PARTICIPATION_FEATURES`: each
slot's share of the seconds spoken and addressed, the humans' shares sorted, how many humans
have spoken, the spread between the most and the least active, the seconds spoken in all),
computed from the raw row by :func:`hibridge.features.participation_features`, in real units
(fractions, a count, seconds), and 15 grouped flags of the last three turns
(:data:`hibridge.features.GROUP_FEATURES`, each the sum of its one-hot columns), and 2 timing
summaries of the last turn (:data:`TIMING_FEATURES`: its share of all the seconds spoken so
far, and its length against the mean length of the window's turns; the networks weigh the last
turn's length against the conversation's seconds, a comparison one split on a raw column
cannot state). A decision
point is always handed around as its 158 raw features; :func:`tree_inputs` appends the derived
inputs wherever a tree, a condition or a path reads a value, so a derived value is never stored
apart from the raw values it comes from.

This module is the one place that knows each input's unit (:func:`unit_of`) and prints values
(:func:`format_value`); paths, narrators and contrasts go through it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from hibridge.errors import ConfigError, DataError
from hibridge.features import (  # noqa: F401  (GROUP_* re-exported: where trees look for them)
    FEATURE_INDEX,
    FEATURE_NAMES,
    GROUP_COLUMNS,
    GROUP_FEATURES,
    GROUP_LEAVES,
    GROUP_POSITIONS,
    N_FEATURES,
    NUMERIC_FEATURES,
    PARTICIPATION_FEATURES,
    WINDOW,
    grouped_flags,
    participation_features,
)

#: The last turn's length against the conversation (:func:`timing_features`).
TIMING_FEATURES: tuple[str, ...] = ("last_turn_share", "last_turn_vs_recent")
#: Every input a surrogate tree can split on, in column order.
TREE_FEATURES: tuple[str, ...] = (*FEATURE_NAMES, *PARTICIPATION_FEATURES, *GROUP_FEATURES,
                                  *TIMING_FEATURES)
N_TREE_FEATURES = len(TREE_FEATURES)
TREE_INDEX: dict[str, int] = {n: i for i, n in enumerate(TREE_FEATURES)}
#: The inputs computed from the raw features (every one after the 158th).
DERIVED: frozenset[str] = frozenset(TREE_FEATURES[N_FEATURES:])
_SECONDS = frozenset(NUMERIC_FEATURES) | {"seconds_spoken"}
_SHARES = frozenset(n for n in PARTICIPATION_FEATURES if n.startswith(("share_", "human_share_"))
                    ) | {"human_spread", "last_turn_share"}
_COUNTS = frozenset({"humans_spoken"})
_RATIOS = frozenset({"last_turn_vs_recent"})
_LAST = WINDOW - 1
_C_DURATION = np.array([FEATURE_INDEX[f"seq_chunk_duration_{k}"] for k in range(WINDOW)])
_C_PRESENT = np.array([FEATURE_INDEX[f"seq_chunk_present_{k}"] for k in range(WINDOW)])
_SPOKEN = PARTICIPATION_FEATURES.index("seconds_spoken")


def timing_features(X_raw: np.ndarray, seconds_spoken: np.ndarray | None = None) -> np.ndarray:
    """(n, 2) :data:`TIMING_FEATURES` of raw rows: the last turn's seconds over all the seconds
    spoken so far (0 before anyone spoke), and over the mean length of the window's turns (the
    last one included; 0 before anyone spoke). ``seconds_spoken``: that participation summary
    of the rows when the caller has it already."""
    X = np.atleast_2d(np.asarray(X_raw, dtype=np.float64))
    dur = np.clip(X[:, _C_DURATION], 0.0, None)  # perturbed points may dip below 0
    present = X[:, _C_PRESENT] > 0.5
    last = np.where(present[:, _LAST], dur[:, _LAST], 0.0)
    total = (participation_features(X)[:, _SPOKEN] if seconds_spoken is None
             else np.asarray(seconds_spoken, dtype=np.float64))
    n = present.sum(axis=1)
    mean = np.divide((dur * present).sum(axis=1), n, out=np.zeros(len(X)), where=n > 0)
    share = np.divide(last, total, out=np.zeros(len(X)), where=total > 0)
    ratio = np.divide(last, mean, out=np.zeros(len(X)), where=mean > 0)
    return np.stack([np.clip(share, 0.0, 1.0), ratio], axis=1)


def tree_inputs(X_raw: np.ndarray, names: Sequence[str] = TREE_FEATURES) -> np.ndarray:
    """The columns ``names`` (a prefix of :data:`TREE_FEATURES`: the 158 raw features, then
    optionally the participation summaries, the grouped flags and the timing summaries) of raw
    rows ``X_raw`` (n, 158) or (158,); rows that already have ``len(names)`` columns are
    returned as they are."""
    X = np.asarray(X_raw, dtype=np.float64)
    one = X.ndim == 1
    X = np.atleast_2d(X)
    width = len(names)
    if X.shape[1] == width:
        out = X
    elif X.shape[1] == N_FEATURES and tuple(names) == TREE_FEATURES[:width]:
        part = participation_features(X)
        cols = [X, part]
        if width > N_FEATURES + len(PARTICIPATION_FEATURES):
            cols.append(grouped_flags(X))
        if width > N_FEATURES + len(PARTICIPATION_FEATURES) + len(GROUP_FEATURES):
            cols.append(timing_features(X, part[:, _SPOKEN]))
        out = np.hstack(cols)[:, :width]
    else:
        raise DataError(f"expected {N_FEATURES} raw features (or {width}), got {X.shape[1]}")
    return out[0] if one else out


def value_of(x_raw: Sequence[float] | np.ndarray, name: str) -> float:
    """The value of input ``name`` (raw or derived) at one raw decision point (158,)."""
    x = np.asarray(x_raw, dtype=np.float64).reshape(-1)
    i = TREE_INDEX.get(name)
    if i is None:
        raise ConfigError(f"unknown feature {name!r}")
    if i < N_FEATURES:
        return float(x[i])
    return float(tree_inputs(x[:N_FEATURES])[i])


def unit_of(name: str) -> str:
    """``seconds``, ``share`` (a fraction, printed as a percentage), ``ratio`` (printed as
    ``1.8 times``), ``count`` or ``flag``."""
    if name in _SECONDS:
        return "seconds"
    if name in _SHARES:
        return "share"
    if name in _RATIOS:
        return "ratio"
    if name in _COUNTS:
        return "count"
    return "flag"


def is_numeric(name: str) -> bool:
    """Whether the input is a quantity (seconds, shares, counts), not a 0/1 flag."""
    return unit_of(name) != "flag"


def format_seconds(v: float, digits: int = 1) -> str:
    """Seconds with ``digits`` decimals, never ``-0.0``: ``2.4 s``."""
    v = round(float(v), digits) + 0.0
    return f"{v:.{digits}f} s"


def format_value(name: str, v: float, digits: int | None = None) -> str:
    """A value of input ``name`` in its real unit: ``2.4 s``, ``12.5%``, ``1.8 times``, ``3``,
    ``0``/``1``."""
    u = unit_of(name)
    if u == "seconds":
        return format_seconds(v, 1 if digits is None else digits)
    if u == "share":
        d = 1 if digits is None else digits
        return f"{round(100.0 * float(v), d) + 0.0:.{d}f}%"
    if u == "ratio":
        d = 1 if digits is None else digits
        return f"{round(float(v), d) + 0.0:.{d}f} times"
    if u == "count":
        return f"{float(v):.0f}" if float(v).is_integer() else f"{float(v):.1f}"
    return f"{v:.0f}" if v in (0.0, 1.0) else f"{v:.3f}"


def format_pair(name: str, value: float, threshold: float) -> tuple[str, str]:
    """(value, threshold) in real units, with one more decimal when the shorter form would make
    two different numbers look equal (``1.62 s`` vs ``1.64 s``, ``15.12%`` vs ``15.18%``), and
    a threshold under 0.1 of its unit to one significant digit (``0.04%``, not ``0.0%``)."""
    v, t = format_value(name, value), format_value(name, threshold)
    u = unit_of(name)
    shown = abs(float(threshold)) * (100.0 if u == "share" else 1.0)
    if u in ("seconds", "share", "ratio") and 0.0 < shown < 0.1:
        # "(more than 0.0%)" looks met by anything, and 0.06% is not "0.1%": one significant
        # digit, as many decimals as that takes
        t = format_value(name, threshold, min(5, -int(np.floor(np.log10(shown)))))
    if v == t and value != threshold and unit_of(name) in ("seconds", "share", "ratio"):
        return distinct_pair(lambda x, d: format_value(name, x, d), value, threshold, 2, 5)
    return v, t


def distinct_pair(fmt: Callable[[float, int], str], a: float, b: float, digits: int,
                  most: int) -> tuple[str, str]:
    """``fmt(a, d)``, ``fmt(b, d)`` at the fewest decimals ``d`` from ``digits`` (up to
    ``most``) at which two different values do not print the same."""
    d = digits
    while d < most and a != b and fmt(a, d) == fmt(b, d):
        d += 1
    return fmt(a, d), fmt(b, d)
