"""Training wall time of the speak gate and the three deterministic behaviour models.

Run: ``.venv/bin/python benchmarks/train_deterministic.py [--sim-points 20000] [--no-sim]``.
Data: the SPRING hospital corpus from ``../shared/datasets/spring-hospital`` (imported with the
project's importer) and a simulated mall set of about ``--sim-points`` decision points. Every
fit uses the paper's default hyperparameters (early stopping, at most 1000 epochs) on all
decision points (gate) or all labelled ones (behaviour), like ``hibridge train``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hibridge.data.importers.spring import import_spring
from hibridge.data.simulate import simulate
from hibridge.features import Standardizer, decision_points
from hibridge.models import SpeakGate, make_model

SPRING = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "spring-hospital"
STRUCTURES = ("flat", "addressee-first", "dialogue-act-first")


def bench(name: str, ds) -> None:  # noqa: ANN001
    dp = decision_points(ds)
    X = Standardizer().fit(dp.X).transform(dp.X)
    m = dp.behaviour_mask
    print(f"\n{name}: {len(ds)} conversations, {len(dp)} decision points, "
          f"{int(m.sum())} labelled robot turns")
    print(f"{'model':32s} {'wall s':>8s} {'epochs':>7s} {'s/epoch':>8s}")
    t = time.perf_counter()
    g = SpeakGate(seed=0).fit(X, dp.speak)
    dt = time.perf_counter() - t
    print(f"{'speak gate':32s} {dt:8.2f} {g.history_.epochs_run:7d} "
          f"{dt / g.history_.epochs_run:8.3f}")
    y = dp.behaviour[m]
    for s in STRUCTURES:
        t = time.perf_counter()
        model = make_model(s, "deterministic", seed=0).fit(X[m], y)
        dt = time.perf_counter() - t
        ep = model.history_.epochs_run
        print(f"{model.name:32s} {dt:8.2f} {ep:7d} {dt / ep:8.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sim-points", type=int, default=20000)
    ap.add_argument("--no-sim", action="store_true")
    args = ap.parse_args()
    if SPRING.is_dir():
        bench("SPRING", import_spring(SPRING / "dialogues", SPRING / "dialogue_acts.csv"))
    else:
        print(f"SPRING not found at {SPRING}; skipped")
    if not args.no_sim:
        probe, _ = simulate("mall", 20, seed=0)
        per_conv = len(decision_points(probe)) / 20
        n = max(1, int(np.ceil(args.sim_points / per_conv)))
        ds, _ = simulate("mall", n, seed=0)
        bench(f"simulated mall (~{args.sim_points} points)", ds)


if __name__ == "__main__":
    main()
