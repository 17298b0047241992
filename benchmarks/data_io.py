"""Speed of the canonical table IO: write and read a dataset of exactly ``--turns`` turns
(default 100,000) as CSV and JSONL, on one thread.

    .venv/bin/python benchmarks/data_io.py [--turns 100000]

The turns are random, in conversations of 40 turns (the last one shorter when ``--turns`` is
not a multiple of 40). Goal: reading 100k turns (with full validation) in a couple of seconds
on one core. CPU time is printed beside wall time because wall time is meaningless on a loaded
machine.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import _common
import numpy as np

from hibridge.data.io import read_dataset, write_dataset
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.taxonomy import FINE_ACTS


def make(n_turns: int, seed: int = 0, per_conv: int = 40) -> Dataset:
    """Exactly ``n_turns`` random turns in conversations of ``per_conv`` (the last shorter)."""
    rng = np.random.default_rng(seed)
    people = ["robot", "Ann", "Bob", "Cid"]
    convs = []
    for c in range(-(-n_turns // per_conv)):
        turns, clock = [], 0.0
        for t in range(min(per_conv, n_turns - c * per_conv)):
            s = int(rng.integers(4))
            a = int(rng.integers(5))
            addr = None if a == 4 else ("ALL" if a == s else people[a])
            start = clock + float(rng.exponential(0.5))
            end = start + float(rng.uniform(0.3, 5))
            clock = end
            turns.append(Turn(t + 1, people[s], addr, FINE_ACTS[int(rng.integers(11))],
                              round(start, 3), round(end, 3), "some words said here"))
        convs.append(Conversation(f"conv{c:05d}", turns))
    return Dataset(convs)


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--turns", type=_common.int_at_least(1), default=100_000, metavar="N",
                    help="turns in the dataset, exactly (default: %(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    with progress.step("making the dataset"):
        ds = make(args.turns)
    if ds.n_turns != args.turns:
        _common.fail(f"made {ds.n_turns} turns instead of {args.turns}")
    print(f"{ds.n_turns} turns in {len(ds)} conversations")
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".csv", ".jsonl"):
            p = Path(tmp) / f"bench{suffix}"
            t0 = time.perf_counter()
            with progress.step(f"writing {suffix[1:]}"):
                write_dataset(ds, p)
            t1, c1 = time.perf_counter(), time.process_time()
            with progress.step(f"reading {suffix[1:]}"):
                back = read_dataset(p)
            t2, c2 = time.perf_counter(), time.process_time()
            if back.n_turns != ds.n_turns:
                _common.fail(f"{suffix[1:]}: read {back.n_turns} turns back of {ds.n_turns}")
            print(f"{suffix[1:]:>5}: {ds.n_turns} turns  write {t1 - t0:.2f} s  "
                  f"read+validate {t2 - t1:.2f} s wall, {c2 - c1:.2f} s CPU  "
                  f"({ds.n_turns / max(c2 - c1, 1e-9):,.0f} turns per CPU second)  "
                  f"{p.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    _common.run(main)
