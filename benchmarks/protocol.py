"""Wall time of the full 10-fold protocol (gate + six models) on the SPRING dev data.

    .venv/bin/python benchmarks/protocol.py [--workers 2] [--folds 10] [--preset ours]
        [--baselines]

Imports ``../shared/datasets/spring-hospital`` afresh, runs the protocol (``hibridge evaluate``'s
``run_protocol``, one thread per worker) into a temporary directory (no resume) and prints the
total wall time, the training time per model and the mean Hit@1/3/5. Goal (issue 4): under 5
minutes on the 2-core machine.
"""

from __future__ import annotations

import os
import tempfile
import time

import _common

from hibridge.evaluation.names import OFFLINE_BASELINES
from hibridge.evaluation.protocol import ProtocolSettings, run_protocol
from hibridge.models.params import DEFAULT_PRESET, PRESETS


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--workers", type=_common.int_at_least(1), default=2, metavar="N",
                    help="worker processes (default: %(default)s)")
    ap.add_argument("--folds", type=_common.int_at_least(2), default=10, metavar="K",
                    help="folds grouped by conversation (default: %(default)s)")
    ap.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET,
                    help="hyperparameter defaults of the gate and the six models (default: "
                         "%(default)s)")
    ap.add_argument("--baselines", action="store_true",
                    help=f"also run the offline baselines ({', '.join(OFFLINE_BASELINES)})")
    args = ap.parse_args()
    _common.require_real(["spring"])
    _common.limit_threads()
    progress = _common.Progress()
    dataset = _common.spring_dataset()
    settings = ProtocolSettings(n_folds=args.folds, workers=args.workers, preset=args.preset,
                                baselines=OFFLINE_BASELINES if args.baselines else ())
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with progress.step("running the protocol"):
            results = run_protocol(dataset, settings, tmp, progress=progress)
        wall = time.perf_counter() - t0
    print(f"machine: {os.cpu_count()} cores; workers {args.workers}; {args.folds} folds; "
          f"preset {args.preset}")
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
    _common.run(main)
