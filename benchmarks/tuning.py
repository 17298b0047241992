"""Tuning benchmark: wall time per Optuna trial (k-fold objective) on SPRING, per model family,
single process and with 2 local workers sharing a journal study.

Run: ``.venv/bin/python benchmarks/tuning.py`` (3 trials x 10 folds per model, the paper's epoch
budget with early stopping), or e.g. ``--trials 2 --folds 5 --max-epochs 50`` for a quicker run.
A full paper-size search costs about 75 x the printed seconds per trial per model.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from hibridge.data.importers.spring import import_spring  # noqa: E402
from hibridge.features import decision_points  # noqa: E402
from hibridge.simulation import simulate  # noqa: E402
from hibridge.tuning import TuneSettings, run_study  # noqa: E402

SPRING = ROOT.parent / "shared" / "datasets" / "spring-hospital"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--folds", type=int, default=10)
    ap.add_argument("--max-epochs", type=int, default=None)
    ap.add_argument("--models", default="gate,flat-deterministic,addressee-first-deterministic,"
                    "flat-bayesian,addressee-first-bayesian,gillet")
    ap.add_argument("--workers", type=int, default=2, help="also time N journal workers "
                    "(0 = skip)")
    args = ap.parse_args()
    if SPRING.is_dir():
        ds = import_spring(SPRING / "dialogues", SPRING / "dialogue_acts.csv")
        name = "SPRING (25 dialogues)"
    else:
        print(f"(SPRING not found at {SPRING}: using 25 simulated mall conversations)")
        ds, _ = simulate("mall", 25, 0)
        name = "simulated mall (25)"
    dp = decision_points(ds)
    print(f"{name}: {len(dp)} decision points, {(dp.behaviour >= 0).sum()} behaviour labels; "
          f"{args.trials} trials x {args.folds} folds, max_epochs={args.max_epochs or 'paper'}")
    print(f"{'model':34s} {'s/trial':>8s} {'best':>7s}")
    for model in args.models.split(","):
        settings = TuneSettings(model, n_folds=args.folds, max_epochs=args.max_epochs)
        r = run_study(dp, settings, args.trials)
        print(f"{model:34s} {r.seconds_per_trial:8.2f} {r.best_value:7.3f}", flush=True)
    if args.workers > 1:
        model = args.models.split(",")[1 if "," in args.models else 0]
        with tempfile.TemporaryDirectory() as tmp:
            settings = TuneSettings(model, n_folds=args.folds, max_epochs=args.max_epochs)
            n = args.workers * args.trials
            t0 = time.perf_counter()
            r = run_study(dp, settings, n, storage=f"journal:{tmp}/study.log",
                          workers=args.workers)
            wall = time.perf_counter() - t0
        print(f"{model} with {args.workers} journal workers: {n} trials in {wall:.1f} s "
              f"({wall / n:.2f} s per trial wall, including process start-up)")


if __name__ == "__main__":
    main()
