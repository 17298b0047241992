"""Featurisation speed: decision points per second, batch and incremental, on one core.

    .venv/bin/python benchmarks/features.py [--turns 100000] [--scenario mall] [--repeats 3]

Simulates conversations, trims them to exactly ``--turns`` turns, and times both paths (the
best of ``--repeats`` runs each); checks that they give the same features. Goal (issue 2):
>= 50,000 decision points per second for both paths.
"""

from __future__ import annotations

import os
import time

import _common
import numpy as np

from hibridge.data.schema import Dataset
from hibridge.features import N_FEATURES, ConversationState, decision_points
from hibridge.simulation import SCENARIOS, simulate


def _dataset(turns: int, scenario: str, progress: _common.Progress) -> Dataset:
    """Simulated conversations trimmed to exactly ``turns`` turns."""
    ds, _ = simulate(scenario, max(1, turns // 30), seed=0, progress=progress)
    convs, total = [], 0
    for c in ds.conversations:
        if total + len(c) > turns:
            c.turns = c.turns[: turns - total]
        convs.append(c)
        total += len(c)
        if total >= turns:
            break
    if total < turns:
        _common.fail(f"simulated only {total} turns; raise the conversation count")
    return Dataset(convs, name=ds.name)


def _incremental(ds: Dataset) -> np.ndarray:
    out = np.empty((ds.n_turns, N_FEATURES))
    row = 0
    for conv in ds:
        state = ConversationState(conv.robot, conv.humans)
        for turn in conv.turns:
            out[row] = state.features()
            state.update(turn)
            row += 1
    return out


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--turns", type=_common.int_at_least(1), default=100_000, metavar="N",
                    help="turns to featurise, exactly (default: %(default)s)")
    ap.add_argument("--scenario", default="mall", choices=SCENARIOS,
                    help="simulator scenario of the conversations (default: %(default)s)")
    ap.add_argument("--repeats", type=_common.int_at_least(1), default=3, metavar="N",
                    help="runs of each path; the best is reported (default: %(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    print(f"cores: {os.cpu_count()} (benchmark pinned to 1 BLAS thread)")
    t0 = time.perf_counter()
    ds = _dataset(args.turns, args.scenario, progress)
    sim = time.perf_counter() - t0
    print(f"dataset: {len(ds)} {args.scenario} conversations, {ds.n_turns} turns "
          f"(simulated in {sim:.1f} s, {ds.n_turns / sim:,.0f} turns/s)")
    best_b = best_i = float("inf")
    for k in range(args.repeats):
        progress("featurising (repeats)", k, args.repeats)
        t0 = time.perf_counter()
        dp = decision_points(ds)
        best_b = min(best_b, time.perf_counter() - t0)
        t0 = time.perf_counter()
        X = _incremental(ds)
        best_i = min(best_i, time.perf_counter() - t0)
    progress("featurising (repeats)", args.repeats, args.repeats)
    if not np.array_equal(X, dp.X):
        _common.fail("incremental and batch features differ")
    n = len(dp)
    print(f"batch (decision_points):        {n / best_b:12,.0f} decision points/s "
          f"({best_b:.2f} s)")
    print(f"incremental (ConversationState): {n / best_i:12,.0f} decision points/s "
          f"({best_i:.2f} s)")
    print("incremental == batch: yes")


if __name__ == "__main__":
    _common.run(main)
