"""Graph view of the 158 features for Gillet et al.'s baseline: 4 nodes (robot = slot 0,
``part_1..3``), 12 directed edges, global features; who is present; whom a turn addressed.

See :mod:`hibridge.baselines.gillet` for the rules and why they were chosen.
"""

from __future__ import annotations

import numpy as np

from hibridge.data.schema import Dataset
from hibridge.errors import DataError
from hibridge.features import (
    ADDRESSEE_VALUES,
    FEATURE_INDEX,
    FEATURE_NAMES,
    N_SLOTS,
    NUMERIC_FEATURES,
    SPEAKER_VALUES,
    WINDOW,
    DecisionPoints,
    Standardizer,
)
from hibridge.taxonomy import ALL

#: (4, 2) feature columns of each node: [time spoken, time addressed].
NODE_COLUMNS: np.ndarray = np.array(
    [[FEATURE_INDEX[f"global_out_degree_{i}"], FEATURE_INDEX[f"global_in_degree_{i}"]]
     for i in range(N_SLOTS)], dtype=np.int64)
#: (12, 2) directed edges (src, dst), i != j, in feature order.
EDGES: np.ndarray = np.array(
    [(i, j) for i in range(N_SLOTS) for j in range(N_SLOTS) if i != j], dtype=np.int64)
#: (12,) column of each edge's feature: the time src addressed dst.
EDGE_COLUMNS: np.ndarray = np.array(
    [FEATURE_INDEX[f"global_time_edge_{i}_{j}"] for i, j in EDGES], dtype=np.int64)
#: Global feature columns: the window features and the robot's speaking/addressed times.
GLOBAL_COLUMNS: np.ndarray = np.array(
    [k for k, n in enumerate(FEATURE_NAMES) if n.startswith("seq_chunk_")]
    + [FEATURE_INDEX["global_out_degree_0"], FEATURE_INDEX["global_in_degree_0"]],
    dtype=np.int64)
N_NODE_FEATURES, N_EDGE_FEATURES, N_GLOBAL_FEATURES = 2, 1, len(GLOBAL_COLUMNS)

#: Columns of the numeric (seconds) features, in NUMERIC_FEATURES order.
NUMERIC_COLUMNS: np.ndarray = np.array([FEATURE_INDEX[n] for n in NUMERIC_FEATURES],
                                       dtype=np.int64)
#: Window presence column of each numeric column (-1 for graph columns).
NUMERIC_PRESENT: np.ndarray = np.array(
    [FEATURE_INDEX[f"seq_chunk_present_{n.rsplit('_', 1)[1]}"] if n.startswith("seq_chunk_")
     else -1 for n in NUMERIC_FEATURES], dtype=np.int64)
#: Raw seconds above which a participant counts as having spoken / been addressed.
PRESENCE_EPS = 1e-3


def raw_seconds(X: np.ndarray, standardizer: Standardizer | None) -> np.ndarray:
    """The 32 numeric columns of (standardised) X back in seconds, in NUMERIC_FEATURES order."""
    Z = np.asarray(X, dtype=np.float64)[:, NUMERIC_COLUMNS]
    if standardizer is None:
        return Z
    stats = standardizer.to_dict()
    return Z * np.asarray(stats["std"]) + np.asarray(stats["mean"])


def present_humans(X: np.ndarray, standardizer: Standardizer | None) -> np.ndarray:
    """(n, 4) bool: which slots take part at each decision point (slot 0, the robot, always).

    Rule (see the module docstring): in the window as speaker/addressee, or raw time > 1 ms;
    then padded with the next unobserved slots up to two humans."""
    X = np.asarray(X, dtype=np.float64)
    raw = raw_seconds(X, standardizer)
    num_pos = {n: k for k, n in enumerate(NUMERIC_FEATURES)}
    pres = np.zeros((len(X), N_SLOTS), dtype=bool)
    pres[:, 0] = True
    for s in range(1, N_SLOTS):
        name = SPEAKER_VALUES[s]
        cols = [FEATURE_INDEX[f"seq_chunk_speaker_{k}_{name}"] for k in range(WINDOW)]
        cols += [FEATURE_INDEX[f"seq_chunk_addressee_{k}_{ADDRESSEE_VALUES[s]}"]
                 for k in range(WINDOW)]
        in_window = (X[:, cols] > 0.5).any(axis=1)
        timed = (raw[:, num_pos[f"global_out_degree_{s}"]] > PRESENCE_EPS) | \
                (raw[:, num_pos[f"global_in_degree_{s}"]] > PRESENCE_EPS)
        pres[:, s] = in_window | timed
    for s in range(1, N_SLOTS):  # at least two humans: fill the first missing slots
        short = pres[:, 1:].sum(axis=1) < 2
        pres[short & ~pres[:, s], s] = True
    return pres


def last_human(X: np.ndarray) -> np.ndarray:
    """(n,) slot 1..3 of the most recent human speaker in the window, else the most recent
    human addressee, else 1: the fallback target of an INDIVIDUAL turn."""
    X = np.asarray(X)
    found = {}
    for kind, values in (("speaker", SPEAKER_VALUES), ("addressee", ADDRESSEE_VALUES)):
        slot = np.zeros(len(X), dtype=np.int64)
        for k in range(WINDOW):  # later (more recent) positions overwrite earlier ones
            for s in range(1, N_SLOTS):
                col = FEATURE_INDEX[f"seq_chunk_{kind}_{k}_{values[s]}"]
                slot = np.where(X[:, col] > 0.5, s, slot)
        found[kind] = slot
    out = np.where(found["speaker"] > 0, found["speaker"], found["addressee"])
    return np.where(out > 0, out, 1)


def addressee_slots(dataset: Dataset, points: DecisionPoints) -> np.ndarray:
    """(n,) slot 1..3 of the human the robot addressed at each decision point, -1 when the
    next turn is not the robot's, is addressed to ALL or to nobody known. This is the exact
    per-participant target of the Gillet addressee model (``fit(..., addressee=...)``)."""
    convs = {c.conversation_id: c for c in dataset}
    out = np.full(len(points), -1, dtype=np.int64)
    for r in range(len(points)):
        conv = convs.get(points.conversation_id[r])
        if conv is None:
            raise DataError(f"decision point {r}: conversation {points.conversation_id[r]!r} "
                            "is not in the dataset")
        t = int(points.after_turn[r])
        if t >= len(conv.turns):
            continue
        turn = conv.turns[t]
        if turn.speaker == conv.robot and turn.addressee not in (None, ALL, conv.robot):
            out[r] = conv.slot_of(turn.addressee)
    return out


def graph_arrays(X: np.ndarray, identity: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node (n, 4, 2), edge (n, 4, 4, 1; [src, dst], diagonal 0) and global (n, 140) arrays of
    the (standardised) feature matrix. ``identity`` appends each node's slot one-hot (n, 4, 6)."""
    X = np.asarray(X, dtype=np.float32)
    nodes = X[:, NODE_COLUMNS]
    if identity:
        eye = np.broadcast_to(np.eye(N_SLOTS, dtype=np.float32), (len(X), N_SLOTS, N_SLOTS))
        nodes = np.concatenate([nodes, eye], axis=-1)
    edges = np.zeros((len(X), N_SLOTS, N_SLOTS, 1), dtype=np.float32)
    edges[:, EDGES[:, 0], EDGES[:, 1], 0] = X[:, EDGE_COLUMNS]
    return nodes, edges, X[:, GLOBAL_COLUMNS]

