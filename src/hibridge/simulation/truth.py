"""Truth files (the exact policy at every decision point) and the Bayes-optimal Hit@k."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hibridge._atomic import atomic_open
from hibridge.data.schema import Dataset
from hibridge.errors import DataError, Problem
from hibridge.features import decision_points
from hibridge.taxonomy import JOINT_CLASSES, ranking


@dataclass(frozen=True)
class TruthRow:
    """Exact robot policy at one decision point, plus what was sampled there."""

    conversation_id: str
    after_turn: int
    p_speak: float
    p_behaviour: tuple[float, ...]   # over JOINT_CLASSES, in order; sums to 1
    speak: int                        # sampled: 1 = the robot spoke turn ``after_turn``
    behaviour: int                    # sampled joint class index, -1 if silent

    def to_json(self) -> dict[str, Any]:
        return {"conversation_id": self.conversation_id, "after_turn": self.after_turn,
                "p_speak": self.p_speak,
                "p_behaviour": dict(zip(JOINT_CLASSES, self.p_behaviour, strict=True)),
                "speak": self.speak, "behaviour": self.behaviour}


def write_truth(rows: Iterable[TruthRow], path: str | os.PathLike[str]) -> None:
    """Write truth rows as JSONL (one decision point per line), atomically."""
    with atomic_open(path, "w", newline="\n") as fh:
        for r in rows:
            fh.write(json.dumps(r.to_json(), ensure_ascii=False) + "\n")


def read_truth(path: str | os.PathLike[str]) -> list[TruthRow]:
    """Read a truth JSONL; ``p_behaviour`` may be a dict by class name or a list in
    JOINT_CLASSES order; ``speak``/``behaviour`` are optional (-1 when absent)."""
    file = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise DataError(Problem(file, None, "truth file not found")) from None
    except UnicodeDecodeError as e:
        raise DataError(Problem(file, None, f"not UTF-8 text ({e.reason})")) from None
    rows: list[TruthRow] = []
    problems: list[Problem] = []
    for ln, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            pb = d["p_behaviour"]
            if isinstance(pb, Mapping):
                missing = [c for c in JOINT_CLASSES if c not in pb]
                if missing or len(pb) != len(JOINT_CLASSES):
                    raise ValueError(f"p_behaviour must have the 10 classes {list(JOINT_CLASSES)}")
                probs = tuple(float(pb[c]) for c in JOINT_CLASSES)
            else:
                probs = tuple(float(v) for v in pb)
                if len(probs) != len(JOINT_CLASSES):
                    raise ValueError("p_behaviour must list 10 probabilities")
            p_speak = float(d["p_speak"])
            if not 0.0 <= p_speak <= 1.0 or min(probs) < 0 or abs(sum(probs) - 1.0) > 1e-6:
                raise ValueError("probabilities must lie in [0, 1] and p_behaviour sum to 1")
            rows.append(TruthRow(str(d["conversation_id"]), int(d["after_turn"]), p_speak,
                                 probs, int(d.get("speak", -1)), int(d.get("behaviour", -1))))
        except (ValueError, KeyError, TypeError) as e:
            msg = f"missing field {e}" if isinstance(e, KeyError) else str(e)
            problems.append(Problem(file, ln, f"bad truth row: {msg}"))
    if problems:
        raise DataError(problems)
    if not rows:
        raise DataError(Problem(file, None, "truth file is empty"))
    return rows


def bayes_optimal_hits(truth: str | os.PathLike[str] | Sequence[TruthRow],
                       dataset: Dataset | None = None,
                       ks: Sequence[int] = (1, 3, 5)) -> dict[str, float]:
    """Expected Hit@k of the Bayes-optimal predictor (rank classes by the true policy) over
    the decision points where the robot speaks: the mean of the sum of the k largest true
    probabilities. With ``dataset``, the speak/behaviour labels come from it (every decision
    point must have a truth row) and the empirical Hit@k of the true ranking against the
    sampled labels is added as ``empirical_hit@k``."""
    rows = read_truth(truth) if isinstance(truth, (str, os.PathLike)) else list(truth)
    if not rows:
        raise DataError("no truth rows")
    P = np.array([r.p_behaviour for r in rows], dtype=np.float64)
    if dataset is not None:
        index = {(r.conversation_id, r.after_turn): i for i, r in enumerate(rows)}
        dp = decision_points(dataset)
        try:
            pick = np.array([index[(str(c), int(a))]
                             for c, a in zip(dp.conversation_id, dp.after_turn, strict=True)],
                            dtype=np.int64)
        except KeyError as e:
            raise DataError(f"the truth has no row for decision point {e.args[0]}; "
                            "was it written for this dataset?") from None
        P, speak, behaviour = P[pick], dp.speak, dp.behaviour
        _check_labels(rows, pick, dp)
    else:
        speak = np.array([r.speak for r in rows])
        behaviour = np.array([r.behaviour for r in rows])
        if np.any(speak < 0):
            raise DataError("the truth rows carry no sampled labels; pass the dataset too")
    mask = (speak == 1) & (behaviour >= 0) if dataset is not None else speak == 1
    if not mask.any():
        raise DataError("the robot never speaks in these decision points")
    Ps = P[mask]
    order = ranking(Ps)
    sorted_p = np.take_along_axis(Ps, order, axis=1)
    out: dict[str, float] = {}
    for k in ks:
        out[f"hit@{k}"] = float(sorted_p[:, :k].sum(axis=1).mean())
    if dataset is not None:
        from hibridge.evaluation.metrics import hit_at_k  # the models' tie rule (credit shared)

        labels = behaviour[mask]
        for k in ks:
            out[f"empirical_hit@{k}"] = hit_at_k(Ps, labels, k)
    return out


def _check_labels(rows: Sequence[TruthRow], pick: np.ndarray, dp: Any) -> None:
    """Truth rows that carry the labels sampled with them must agree with the dataset's: a
    truth file of another simulation (another seed) has the same conversation ids and turn
    numbers, and would otherwise be scored against the wrong policy."""
    have = np.array([rows[i].speak >= 0 for i in pick], dtype=bool)
    if not have.any():
        return
    speak = np.array([rows[i].speak for i in pick])
    behaviour = np.array([rows[i].behaviour for i in pick])
    wrong = have & ((speak != dp.speak) | ((speak == 1) & (behaviour != dp.behaviour)))
    if wrong.any():
        first = int(np.flatnonzero(wrong)[0])
        raise DataError(f"the truth disagrees with the dataset at {int(wrong.sum())} of "
                        f"{int(have.sum())} decision points (first: conversation "
                        f"{dp.conversation_id[first]!r} after turn {int(dp.after_turn[first])}:"
                        " what the robot did there differs); was it written for this dataset "
                        "(the same --seed and --conversations of hibridge simulate)?")
