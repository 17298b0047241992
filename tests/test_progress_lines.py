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


def _lines_ticking_a_second_a_call() -> tuple[io.StringIO, ProgressLines]:
    """ProgressLines on a clock that advances 1 s at every reading (a line each call)."""
    out = io.StringIO()
    t = [0.0]

    def clock() -> float:
        t[0] += 1.0
        return t[0]

    return out, ProgressLines(out, interval=0.5, clock=clock)


def test_training_loop_reports_the_validation_metric():
    out, p = _lines_ticking_a_second_a_call()
    losses = iter([3.0, 2.0, 2.5, 2.6])
    run_epochs(lambda e: 1.0, lambda: next(losses), lambda: {}, lambda s: None,
               max_epochs=4, patience=2, progress=p, task="train m")
    text = out.getvalue()
    assert "train m: 2/4 (50%)" in text and "validation 2.0000 (best 2.0000 at epoch 2)" in text
    assert "epoch 4, validation 2.6000 (best 2.0000 at epoch 2)" in text
    assert text.rstrip().endswith("- done")


def test_an_early_stop_says_why_its_count_jumps_to_the_end():
    """"train gate: 1000/1000 (100%) ... epoch 30": the last line of a fit stopped early now
    says that it stopped and after which epoch."""
    out, p = _lines_ticking_a_second_a_call()
    losses = iter([3.0, 2.0, 2.5, 2.6, 2.7])
    run_epochs(lambda e: 1.0, lambda: next(losses), lambda: {}, lambda s: None,
               max_epochs=1000, patience=2, progress=p, task="train gate")
    last = out.getvalue().rstrip().splitlines()[-1]
    assert last.startswith("train gate: 1000/1000 (100%)")
    assert last.endswith("stopped early after epoch 4 of at most 1000, validation best "
                         "2.0000 at epoch 2 - done")


def test_a_second_run_of_a_task_name_reports_again_from_its_own_start():
    # the library reuses task names (one "features" per fold, one "baseline X" per fit): a
    # finished task, or one whose count restarts, is a new run, not a finished one ignored
    t = [0.0]
    out = io.StringIO()
    p = ProgressLines(out, interval=2.0, clock=lambda: t[0])
    for offset in (0.0, 100.0):
        for i in range(1, 6):
            t[0] = offset + i
            p("fold", i, 5)
    t[0] = 300.0
    p("fold", 1, 8)     # a third run, of another length
    t[0] = 303.0
    p("fold", 2, 8)
    lines = out.getvalue().splitlines()
    # (a new run after a long silence is reported at once: "fold: 1/5 (20%), 0.0 s")
    assert lines == ["fold: 3/5 (60%), 2.0 s", "fold: 5/5 (100%), 4.0 s - done",
                     "fold: 1/5 (20%), 0.0 s", "fold: 3/5 (60%), 2.0 s",
                     "fold: 5/5 (100%), 4.0 s - done",
                     "fold: 1/8 (12%), 0.0 s", "fold: 2/8 (25%), 3.0 s"]


def test_many_short_tasks_still_give_a_line_every_few_seconds():
    """An ensemble of members of 3 s each: no member lives long enough for a line of its
    own, so `train` wrote nothing for its whole run. Now whatever task reports after a
    silence of the interval is a line."""
    t = [0.0]
    out = io.StringIO()
    p = ProgressLines(out, interval=5.0, clock=lambda: t[0])
    for member in range(1, 6):
        for epoch in range(1, 4):
            t[0] += 1.0
            p(f"train gate member {member}/5", epoch, 3)
    lines = out.getvalue().splitlines()
    assert lines == ["train gate member 2/5: 3/3 (100%), 2.0 s - done",   # 5 s in
                     "train gate member 4/5: 2/3 (67%), 1.0 s",          # 5 s later
                     "train gate member 4/5: 3/3 (100%), 2.0 s - done"]  # (its last line)
    q = ProgressLines(io.StringIO(), interval=5.0, clock=lambda: 1.0)
    q("quick", 1, 1)  # a command done within the interval still prints nothing
    assert q.stream.getvalue() == ""
