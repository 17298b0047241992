"""The speak gate's input settings for the ``ours`` preset, on top of the paper's settings
(round 2: recency 1 vs 0.35; round 3: the participation summaries off/on; round 4: seconds
after a log1p, the last turn's grouped flags; round 9: the paper's batch norm on/off).

    .venv/bin/python benchmarks/gate_defaults.py [--datasets spring,mall20,moderator20,clinic20,ami]
        [--recency 1.0,0.35] [--participation off,on] [--log-seconds off,on] [--last-turn off,on]
        [--batch-norm on,off]

SPRING and AMI: stratified 5-fold CV grouped by conversation (``benchmarks/defaults.py``'s
data and folds); ``<scenario><n>``: trained on n simulated conversations (seed 101),
tested on 60 others (seed 102). Every fit is ``fit_and_score``. Prints balanced accuracy, F1
and ROC-AUC per dataset and setting (README, "Choosing the defaults").
"""

from __future__ import annotations

import itertools
import warnings

import _common
import numpy as np

METRICS = ("balanced_accuracy", "f1", "roc_auc")


def main() -> None:
    from defaults import (  # benchmarks/defaults.py
        REAL,
        dataset_name,
        grouped_folds,
        real_dataset,
        simulated,
    )

    from hibridge.estimators import fit_and_score, gate_frame, make_estimator

    ap = _common.parser(__doc__)
    ap.add_argument("--datasets", type=_common.csv_of(item=dataset_name, what="dataset"),
                    default="spring,mall20,moderator20,clinic20,ami", metavar="A,B,...",
                    help="comma-separated datasets: spring, ami or <scenario><n> "
                         "(default: %(default)s)")
    ap.add_argument("--recency", type=_common.csv_of(item=float, what="recency"),
                    default="1.0,0.35", metavar="R,...",
                    help="recency priors to compare (default: %(default)s)")
    for flag, what in (("participation", "the participation summaries as inputs"),
                       ("log-seconds", "seconds after a log1p"),
                       ("last-turn", "the last turn's grouped flags as inputs")):
        ap.add_argument(f"--{flag}", type=_common.onoff, default="off", metavar="on|off|off,on",
                        help=f"{what}: on, off or both (default: %(default)s)")
    ap.add_argument("--batch-norm", type=_common.onoff, default="on", metavar="on|off|on,off",
                    help="the paper's batch norm: on, off or both (default: %(default)s)")
    a = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    _common.require_real(a.datasets)

    values = list(itertools.product(a.recency, a.participation, a.log_seconds, a.last_turn,
                                    a.batch_norm))
    warnings.filterwarnings("ignore", category=UserWarning)
    print(f"{'dataset':12s} {'recency':>7s} {'part.':>5s} {'log':>4s} {'last':>4s} {'bn':>4s} "
          + " ".join(f"{m:>17s}" for m in METRICS))
    done, total = 0, len(a.datasets) * len(values)
    with progress.step("gate settings", lambda: f"{done}/{total} done"):
        for name in a.datasets:
            for r, part, log, last, bn in values:
                over = {"recency": r, "participation": part, "log_seconds": log,
                        "last_turn": last, "batch_norm": bn}
                if name in REAL:
                    X, y, g = gate_frame(real_dataset(name))
                    folds = grouped_folds(y, g, final=False)
                    ms = [fit_and_score(make_estimator("gate", seed=k, **over),
                                        X.iloc[tr], y[tr], X.iloc[te], y[te]).metrics
                          for k, (tr, te) in enumerate(folds)]
                    row = {m: float(np.mean([x[m] for x in ms])) for m in METRICS}
                else:
                    train, test, _ = simulated(name, final=False)
                    (X, y, _), (Xt, yt, _) = gate_frame(train), gate_frame(test)
                    met = fit_and_score(make_estimator("gate", seed=0, **over),
                                        X, y, Xt, yt).metrics
                    row = {m: float(met[m]) for m in METRICS}
                print(f"{name:12s} {r:7.2f} " + " ".join(
                    f"{'on' if v else 'off':>{w}s}" for v, w in ((part, 5), (log, 4),
                                                                (last, 4), (bn, 4)))
                    + " " + " ".join(f"{row[m]:17.4f}" for m in METRICS), flush=True)
                done += 1


if __name__ == "__main__":
    _common.run(main)
