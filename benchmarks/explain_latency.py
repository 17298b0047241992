"""Explanation speed: fitting surrogates, and the latency of one explanation (features ->
decision -> surrogate paths -> template narration -> contrast), as a live robot would need it.

    .venv/bin/python benchmarks/explain_latency.py [--conversations 30] [--explanations 100]

Trains a small deterministic bundle per structure on ``--conversations`` simulated mall
conversations (preset ``ours`` with 20 epochs and 25 hidden units: the trees' cost, not the
network's quality, is measured), then prints one line per structure: surrogate fit seconds
(distillation: synthetic points, network labels, all trees and the depth curve), save seconds
(no PNGs / with PNGs), median and p95 milliseconds per explanation (person text + contrast) over
``--explanations`` decision points drawn at random, and the surrogates' fidelity.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import _common
import numpy as np

from hibridge.explain import TemplateNarrator, contrast, explain_point, fit_bundle_surrogates
from hibridge.models.bundle import train_bundle
from hibridge.simulation import simulate

PARAMS = {"gate": {"max_epochs": 20, "hidden_units": 25, "aug_copies": 0},
          "behaviour": {"max_epochs": 20, "hidden_units": 25, "aug_copies": 0}}


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--conversations", type=_common.int_at_least(2), default=30, metavar="N",
                    help="simulated mall conversations to train and explain on (default: "
                         "%(default)s)")
    ap.add_argument("--explanations", type=_common.int_at_least(1), default=100, metavar="N",
                    help="explanations timed per structure (default: %(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    ds, _ = simulate("mall", args.conversations, seed=0, progress=progress)
    points = [(c.conversation_id, t) for c in ds for t in range(len(c) + 1)]
    rng = np.random.default_rng(0)
    pick = [points[i] for i in rng.choice(len(points), size=args.explanations)]
    narrator = TemplateNarrator()
    for structure in ("flat", "addressee-first", "dialogue-act-first"):
        progress.note(f"{structure}: training the bundle")
        b = train_bundle(ds, structure, "deterministic", PARAMS, seed=0, progress=progress)
        with tempfile.TemporaryDirectory() as tmp:
            b.save(Path(tmp) / "b")
            progress.note(f"{structure}: fitting the surrogates")
            t0 = time.perf_counter()
            ss = fit_bundle_surrogates(b, ds, progress=progress)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            ss.save(b.directory, plots=False)
            save_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            ss.save(b.directory, plots=True, progress=progress)
            png_s = time.perf_counter() - t0
            ms = []
            for k, (cid, t) in enumerate(pick):
                t0 = time.perf_counter()
                e = explain_point(b, ds, cid, t, surrogates=ss)
                narrator.narrate(e, contrast(e, ss))
                ms.append(1000 * (time.perf_counter() - t0))
                progress(f"{structure}: explanations", k + 1, len(pick))
        fid = np.mean([r.fidelity for n, r in ss.reports.items() if n != "GATE"])
        print(f"{structure:20s} trees={len(ss.trees):2d} synthetic={ss.n_synthetic} "
              f"fit={fit_s:6.2f}s "
              f"save={save_s:5.2f}s save+png={png_s:5.2f}s "
              f"explain median={np.median(ms):6.2f}ms p95={np.percentile(ms, 95):6.2f}ms "
              f"mean head fidelity={fid:.3f} joint={ss.joint_fidelity:.3f}", flush=True)


if __name__ == "__main__":
    _common.run(main)
