"""What perception costs the live decisions, measured on held-out conversations.

For each of k folds grouped by conversation: train a bundle (the default model,
addressee-first deterministic, preset ``ours``, as ``hibridge train`` makes it) and a tagger
on the training conversations, then replay the held-out conversations through the live
Session with gold labels, the rules and the tagger. Prints mean (SD) over folds of the gate's
balanced accuracy, Hit@1/3/5, end-to-end accuracy and the perception's accuracy on the human
turns.

    .venv/bin/python benchmarks/replay_cv.py spring.csv [--folds 5] [--seed 0]

Every fit and replay runs on one torch / BLAS thread. A dataset with fewer conversations than
``--folds`` gets one fold per conversation.
"""

from __future__ import annotations

import _common
import numpy as np

from hibridge.data.io import read_dataset
from hibridge.models.bundle import train_bundle
from hibridge.runtime.perception import RuleBasedPerception
from hibridge.runtime.replay import replay
from hibridge.runtime.tagger import train_tagger

METRICS = ("gate_balanced_accuracy", "hit@1", "hit@3", "hit@5", "end_to_end",
           "perception_fine_act", "perception_leaf_act", "perception_addressee")


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("data", type=_common.existing_file,
                    help="canonical dataset (CSV or JSONL, as hibridge import / simulate write)")
    ap.add_argument("--folds", type=_common.int_at_least(2), default=5, metavar="K",
                    help="folds grouped by conversation (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the assignment of conversations to folds (default: "
                         "%(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    ds = read_dataset(args.data)
    convs = list(ds)
    if len(convs) < 2:
        _common.fail(f"{args.data}: {len(convs)} conversation(s); folds grouped by "
                     "conversation need at least 2")
    order = np.random.default_rng(args.seed).permutation(len(convs))
    k = min(args.folds, len(convs))
    rows: dict[str, list[dict[str, float]]] = {"gold": [], "rules": [], "tagger": []}
    for f in range(k):
        test_idx = set(int(i) for i in order[f::k])
        train = [c for i, c in enumerate(convs) if i not in test_idx]
        test = [convs[i] for i in sorted(test_idx)]
        with progress.step(f"fold {f + 1}/{k}"):
            bundle = train_bundle(type(ds)(train), "addressee-first", "deterministic", {},
                                  seed=0, progress=progress)
            tagger = train_tagger(train)
            for name, perc in (("gold", None), ("rules", RuleBasedPerception()),
                               ("tagger", tagger)):
                rows[name].append(replay(bundle, test, perc, progress=progress).summary())
        progress.note(f"fold {f + 1}/{k} done")
    print(f"{args.data}: {k} folds grouped by conversation, mean (SD) over folds")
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
    _common.run(main)
