"""Wall time of the full 10-fold protocol (gate + six models) on the SPRING dev data.

    .venv/bin/python benchmarks/protocol.py [--workers 2] [--folds 10] [--baselines]

Imports ``../shared/datasets/spring-hospital`` afresh, runs the protocol into a temporary
directory (no resume) and prints the total wall time and the training time per model.
Goal (issue 4): under 5 minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from hibridge.data.importers.spring import import_spring
from hibridge.evaluation.names import OFFLINE_BASELINES
from hibridge.evaluation.protocol import ProtocolSettings, run_protocol

ROOT = Path(__file__).resolve().parents[1]
SPRING = ROOT.parent / "shared" / "datasets" / "spring-hospital"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--folds", type=int, default=10)
    ap.add_argument("--baselines", action="store_true", help="also run the offline baselines")
    args = ap.parse_args()
    if not SPRING.exists():
        raise SystemExit(f"SPRING data not found at {SPRING}")
    dataset = import_spring(SPRING / "dialogues", SPRING / "dialogue_acts.csv")
    settings = ProtocolSettings(n_folds=args.folds, workers=args.workers,
                                baselines=OFFLINE_BASELINES if args.baselines else ())
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        results = run_protocol(dataset, settings, tmp)
        wall = time.perf_counter() - t0
    print(f"machine: {os.cpu_count()} cores; workers {args.workers}; {args.folds} folds")
    print(f"data: SPRING dev, {len(dataset)} conversations, {dataset.n_turns} turns")
    print(f"full protocol wall time: {wall:.1f} s ({wall / 60:.2f} min; goal < 5 min)")
    print("training + scoring time summed over folds (CPU seconds in the workers):")
    for model, secs in sorted(results.timings["train_seconds_per_model"].items()):
        print(f"  {model:32s} {secs:8.1f} s")
    summary = results.summary()
    print("mean Hit@1 / Hit@3 / Hit@5:")
    for model in settings.proposed + settings.baselines:
        s = summary.get(model, {})
        hits = [s.get(f"hit@{k}", {}).get("mean", float("nan")) for k in (1, 3, 5)]
        print(f"  {model:32s} " + "  ".join(f"{h:.3f}" for h in hits))


if __name__ == "__main__":
    main()
