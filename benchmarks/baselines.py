"""Baselines on simulated data: Hit@1/3/5 of every offline baseline and its fit time.

    .venv/bin/python benchmarks/baselines.py [--conversations 150] [--scenario mall]
        [--baselines majority,prior,logreg,sparse-logreg,boosting,gillet] [--gillet-epochs 1000]
        [--seed 0]

Trains on ``--conversations`` simulated conversations (seed S) and tests on half as many fresh
ones (seed S+1); each baseline gets the inputs its estimator gives it (the 158 features
standardised; ``sparse-logreg``: the nets' own inputs), fitted on the training rows only.
Gillet gets the exact addressed participants (``addressee_slots``) unless
``--gillet-heuristic``.
"""

from __future__ import annotations

import time

import _common
import numpy as np

from hibridge.baselines import BASELINES, addressee_slots, make_baseline
from hibridge.estimators import make_estimator
from hibridge.features import decision_points
from hibridge.simulation import SCENARIOS, simulate


def _hits(p: np.ndarray, y: np.ndarray, k: int) -> float:
    top = np.argsort(-p, axis=1, kind="stable")[:, :k]
    return float((top == y[:, None]).any(axis=1).mean())


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--conversations", type=_common.int_at_least(2), default=150, metavar="N",
                    help="simulated training conversations; the test set has half as many, at "
                         "least 10 (default: %(default)s)")
    ap.add_argument("--scenario", default="mall", choices=SCENARIOS,
                    help="simulator scenario (default: %(default)s)")
    ap.add_argument("--baselines", type=_common.csv_of(BASELINES, what="baseline"),
                    default=list(BASELINES), metavar="A,B,...",
                    help=f"comma-separated baselines among {', '.join(BASELINES)} "
                         "(default: all)")
    ap.add_argument("--gillet-epochs", type=_common.int_at_least(1), default=1000, metavar="N",
                    help="Gillet's epoch cap (default: %(default)s)")
    ap.add_argument("--gillet-heuristic", action="store_true",
                    help="Gillet guesses the addressed participants instead of being given "
                         "the exact ones")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the training conversations and the baselines; the test "
                         "conversations use seed + 1 (default: %(default)s)")
    a = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()

    train_ds, _ = simulate(a.scenario, a.conversations, seed=a.seed, progress=progress)
    test_ds, _ = simulate(a.scenario, max(a.conversations // 2, 10), seed=a.seed + 1,
                          progress=progress)
    tr = decision_points(train_ds, progress=progress)
    tr = tr.subset(tr.behaviour_mask)
    te = decision_points(test_ds, progress=progress)
    te = te.subset(te.behaviour_mask)
    if not len(tr) or not len(te):
        _common.fail("no behaviour points to fit or test on; raise --conversations")
    print(f"{a.scenario}: {a.conversations} training conversations ({len(tr)} labelled points), "
          f"{len(te)} test points")
    print(f"{'baseline':<13} {'hit@1':>6} {'hit@3':>6} {'hit@5':>6} {'fit s':>8}  notes")
    for name in a.baselines:
        params = {"max_epochs": a.gillet_epochs} if name == "gillet" else None
        std = make_estimator(name)._standardizer().fit(tr.X)  # the estimator's own inputs
        X, Xt = std.transform(tr.X), std.transform(te.X)
        model = make_baseline(name, seed=a.seed, standardizer=std, params=params)
        kw = {}
        if name == "gillet" and not a.gillet_heuristic:
            kw["addressee"] = addressee_slots(train_ds, tr)
        t0 = time.perf_counter()
        with progress.step(f"fitting {name}"):
            model.fit(X, tr.behaviour, **kw)
        dt = time.perf_counter() - t0
        p = model.predict_proba(Xt)
        h = [_hits(p, te.behaviour, k) for k in (1, 3, 5)]
        notes = ""
        if name == "gillet":
            notes = "epochs " + ", ".join(f"{k} {len(v)}" for k, v in model.history_.items())
        print(f"{name:<13} {h[0]:6.3f} {h[1]:6.3f} {h[2]:6.3f} {dt:8.1f}  {notes}", flush=True)


if __name__ == "__main__":
    _common.run(main)
