"""Tuning benchmark: wall time per Optuna trial (k-fold objective) on SPRING, per model family,
single process and with 2 local workers sharing a journal study.

    .venv/bin/python benchmarks/tuning.py [--trials 3] [--folds 10] [--preset ours]
        [--max-epochs N] [--models gate,flat-deterministic,...] [--workers 2]

Every trial trains under ``--preset`` as ``hibridge tune`` does: ``ours`` (the default) gives
the proposed models its fixed budget of 100 epochs and 5 members (no early stopping) and the
gate the paper's early-stopped budget; ``paper`` gives every model the paper's budget (up to
1000 epochs with early stopping). ``--max-epochs`` caps every model's epochs, e.g.
``--trials 2 --folds 5 --max-epochs 50`` for a quicker run. A full paper-size search costs
about 75 x the printed seconds per trial per model. Without the SPRING data it uses 25
simulated mall conversations.
"""

from __future__ import annotations

import tempfile
import time

import _common

from hibridge.features import decision_points
from hibridge.models.params import PRESETS
from hibridge.simulation import simulate
from hibridge.tuning import TuneSettings, run_study
from hibridge.tuning.spaces import TUNABLE_MODELS

SPRING = _common.SPRING
DEFAULT_MODELS = ("gate", "flat-deterministic", "addressee-first-deterministic",
                  "flat-bayesian", "addressee-first-bayesian", "gillet")


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--trials", type=_common.int_at_least(1), default=3, metavar="N",
                    help="trials per model (default: %(default)s)")
    ap.add_argument("--folds", type=_common.int_at_least(2), default=10, metavar="K",
                    help="folds of each trial's objective, grouped by conversation "
                         "(default: %(default)s)")
    ap.add_argument("--preset", choices=PRESETS, default="ours",
                    help="hyperparameter defaults the searched values go on (default: "
                         "%(default)s)")
    ap.add_argument("--max-epochs", type=_common.int_at_least(1), default=None, metavar="N",
                    help="cap every model's epochs (default: the preset's budget)")
    ap.add_argument("--models", type=_common.csv_of(TUNABLE_MODELS, what="model"),
                    default=list(DEFAULT_MODELS), metavar="A,B,...",
                    help=f"comma-separated models among {', '.join(TUNABLE_MODELS)} "
                         f"(default: {','.join(DEFAULT_MODELS)})")
    ap.add_argument("--workers", type=_common.int_at_least(0), default=2, metavar="N",
                    help="also time N journal workers on the second model given (the first "
                         "when only one; 0 or 1 = skip; default: %(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    if SPRING.is_dir():
        ds = _common.spring_dataset()
        name = f"SPRING ({len(ds)} dialogues)"
    else:
        progress.say(f"(SPRING not found at {SPRING}: using 25 simulated mall conversations)")
        ds, _ = simulate("mall", 25, 0)
        name = "simulated mall (25)"
    dp = decision_points(ds)
    cap = args.max_epochs or "the preset's"
    print(f"{name}: {len(dp)} decision points, {(dp.behaviour >= 0).sum()} behaviour labels; "
          f"{args.trials} trials x {args.folds} folds, preset {args.preset}, max_epochs={cap}")
    print(f"{'model':34s} {'s/trial':>8s} {'best':>7s}")
    for model in args.models:
        settings = TuneSettings(model, n_folds=args.folds, max_epochs=args.max_epochs,
                                preset=args.preset)
        r = run_study(dp, settings, args.trials, progress=progress)
        print(f"{model:34s} {r.seconds_per_trial:8.2f} {r.best_value:7.3f}", flush=True)
    if args.workers > 1:
        model = args.models[1 if len(args.models) > 1 else 0]
        with tempfile.TemporaryDirectory() as tmp:
            settings = TuneSettings(model, n_folds=args.folds, max_epochs=args.max_epochs,
                                    preset=args.preset)
            n = args.workers * args.trials
            t0 = time.perf_counter()
            r = run_study(dp, settings, n, storage=f"journal:{tmp}/study.log",
                          workers=args.workers, progress=progress)
            wall = time.perf_counter() - t0
        print(f"{model} with {args.workers} journal workers: {n} trials in {wall:.1f} s "
              f"({wall / n:.2f} s per trial wall, including process start-up)")


if __name__ == "__main__":
    _common.run(main)
