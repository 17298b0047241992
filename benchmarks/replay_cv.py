"""What perception costs the live decisions, measured on held-out conversations.

For each of k folds grouped by conversation: train a bundle (the default model,
addressee-first deterministic, preset ``ours``, as ``hibridge train`` makes it) and a tagger
on the training conversations, then replay the held-out conversations through the live
Session with gold labels, the rules and the tagger. Prints mean (SD) over folds of the gate's
balanced accuracy, Hit@1/3/5, end-to-end accuracy and the perception's accuracy on the human
turns.

    python benchmarks/replay_cv.py spring.csv [--folds 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hibridge.data.io import read_dataset
from hibridge.models.bundle import train_bundle
from hibridge.runtime.perception import RuleBasedPerception
from hibridge.runtime.replay import replay
from hibridge.runtime.tagger import train_tagger

METRICS = ("gate_balanced_accuracy", "hit@1", "hit@3", "hit@5", "end_to_end",
           "perception_fine_act", "perception_leaf_act", "perception_addressee")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ds = read_dataset(args.data)
    convs = list(ds)
    order = np.random.default_rng(args.seed).permutation(len(convs))
    k = min(args.folds, len(convs))
    rows: dict[str, list[dict[str, float]]] = {"gold": [], "rules": [], "tagger": []}
    t0 = time.perf_counter()
    for f in range(k):
        test_idx = set(int(i) for i in order[f::k])
        train = [c for i, c in enumerate(convs) if i not in test_idx]
        test = [convs[i] for i in sorted(test_idx)]
        bundle = train_bundle(type(ds)(train), "addressee-first", "deterministic", {}, seed=0)
        tagger = train_tagger(train)
        for name, perc in (("gold", None), ("rules", RuleBasedPerception()),
                           ("tagger", tagger)):
            rows[name].append(replay(bundle, test, perc).summary())
        print(f"fold {f + 1}/{k} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"\n{args.data}: {k} folds grouped by conversation, mean (SD) over folds")
    print("| perception | " + " | ".join(METRICS) + " |")
    print("|---" * (len(METRICS) + 1) + "|")
    for name, rs in rows.items():
        cells = []
        for m in METRICS:
            v = np.array([r.get(m, np.nan) for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            cells.append(f"{v.mean():.3f} ({v.std(ddof=1):.3f})" if v.size > 1 else "n/a")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
