"""Progress for logs: plain lines, rate-limited, with the training detail."""

from __future__ import annotations

import io

from hibridge.commands._progress import ProgressLines
from hibridge.models.training import run_epochs


def test_lines_are_rate_limited_and_finish_once():
    t = [0.0]
    out = io.StringIO()
    p = ProgressLines(out, interval=5.0, clock=lambda: t[0])
    for i in range(1, 13):
        t[0] = float(i)          # one unit per second
        p("train gate", i, 12)
    p("train gate", 12, 12)      # repeated completion: not printed again
    p("quick", 1, 1)             # done before a line was due: silent
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("train gate: 6/12 (50%), 5.0 s")
    assert lines[1].startswith("train gate: 11/12 (92%), 10.0 s")
    assert lines[-1] == "train gate: 12/12 (100%), 11.0 s - done"
    assert len(lines) == 3


def test_training_loop_reports_the_validation_metric():
    out = io.StringIO()
    t = [0.0]

    def clock() -> float:
        t[0] += 1.0
        return t[0]

    p = ProgressLines(out, interval=0.5, clock=clock)
    losses = iter([3.0, 2.0, 2.5, 2.6])
    run_epochs(lambda e: 1.0, lambda: next(losses), lambda: {}, lambda s: None,
               max_epochs=4, patience=2, progress=p, task="train m")
    text = out.getvalue()
    assert "train m: 2/4 (50%)" in text and "validation 2.0000 (best 2.0000 at epoch 2)" in text
    assert "epoch 4, validation 2.6000 (best 2.0000 at epoch 2)" in text
    assert text.rstrip().endswith("- done")
