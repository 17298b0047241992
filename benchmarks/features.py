"""Featurisation speed: decision points per second, batch and incremental, on one core.

Run: .venv/bin/python benchmarks/features.py [--turns 100000] [--scenario mall]
Goal (issue 2): >= 50,000 decision points per second for both paths.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one core, as the goal says

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hibridge.data.schema import Dataset  # noqa: E402
from hibridge.features import N_FEATURES, ConversationState, decision_points  # noqa: E402
from hibridge.simulation import simulate  # noqa: E402


def _dataset(turns: int, scenario: str) -> Dataset:
    """Simulated conversations trimmed to exactly ``turns`` turns."""
    ds, _ = simulate(scenario, max(1, turns // 30), seed=0)
    convs, total = [], 0
    for c in ds.conversations:
        if total + len(c) > turns:
            c.turns = c.turns[: turns - total]
        convs.append(c)
        total += len(c)
        if total >= turns:
            break
    if total < turns:
        raise SystemExit(f"simulated only {total} turns; raise the conversation count")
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
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--turns", type=int, default=100_000)
    ap.add_argument("--scenario", default="mall")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()} (benchmark pinned to 1 BLAS thread)")
    t0 = time.perf_counter()
    ds = _dataset(args.turns, args.scenario)
    sim = time.perf_counter() - t0
    print(f"dataset: {len(ds)} {args.scenario} conversations, {ds.n_turns} turns "
          f"(simulated in {sim:.1f} s, {ds.n_turns / sim:,.0f} turns/s)")
    best_b = best_i = float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        dp = decision_points(ds)
        best_b = min(best_b, time.perf_counter() - t0)
        t0 = time.perf_counter()
        X = _incremental(ds)
        best_i = min(best_i, time.perf_counter() - t0)
    assert np.array_equal(X, dp.X), "incremental and batch features differ"
    n = len(dp)
    print(f"batch (decision_points):        {n / best_b:12,.0f} decision points/s "
          f"({best_b:.2f} s)")
    print(f"incremental (ConversationState): {n / best_i:12,.0f} decision points/s "
          f"({best_i:.2f} s)")
    print("incremental == batch: yes")


if __name__ == "__main__":
    main()
